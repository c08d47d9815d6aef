"""Sans-IO MAVLink core of one mock vehicle.

`VehicleCore.receive(data, now)` takes the bytes of one datagram and
`handle_timer(now)` the passage of time; both return the frames to send (bytes,
already encoded, signed when a key is set). `next_timer()` is the simulated
time at which `handle_timer` wants to be called. `now` is simulated seconds
since boot; `time_boot_ms` in every message is that time. pymavlink is used
only as a codec (`MAVLink(None, ...)`), never for I/O.

Identity: system id = the UAV id, component 1 (MAV_COMP_ID_AUTOPILOT1),
MAV_TYPE_QUADROTOR, MAV_AUTOPILOT_PX4. PX4, not GENERIC, because the modes are
reported and commanded as PX4 custom modes (AUTO.MISSION = main 4, sub 4) and
ground stations (MAVSDK, QGroundControl) decode flight modes and choose their
mission-start sequence from the autopilot type; with GENERIC they could not
show or set the mode.

Personality: this module is PX4 (everything below). `VehicleConfig(...,
autopilot="ardupilot")` makes `VehicleCore(config)` an ArduPilot Copter
instead (`sitl_mock.ardupilot.CopterCore`, a subclass overriding the hooks
where the two differ: heartbeat, mission store and numbering, modes,
commands, parameters); streams, telemetry, faults and signing are shared.

Streams (intervals in simulated seconds, changeable by SET_MESSAGE_INTERVAL):
HEARTBEAT, SYS_STATUS, BATTERY_STATUS, EXTENDED_SYS_STATE and MISSION_CURRENT
at 1 Hz, GLOBAL_POSITION_INT and LOCAL_POSITION_NED at 5 Hz, HOME_POSITION
every 5 s; ATTITUDE and GPS_RAW_INT are off unless requested. All streams are
phase-aligned so one wake-up serves them all; `VehicleConfig.stream_phase_s`
shifts them (a real vehicle's phase comes from its boot time: faults of one
instant then show up to a heartbeat apart). MISSION_ITEM_REACHED is sent on
each arrival, MISSION_CURRENT also whenever the current item changes.

Missions: `sitl_mock.mission` accepts and stores what PX4 does (frames,
commands, capacity, fence and rally points) and answers a refused item with a
STATUSTEXT beside the error ACK. The model flies (`EXECUTED`) waypoints with
their hold time and acceptance radius, NAV_LOITER_TIME (hold param1 s),
NAV_LOITER_UNLIM (stays), take-off, land, RTL, DO_CHANGE_SPEED (param2 m/s
becomes the cruise speed for the rest of the mission; <= 0 restores
MPC_XY_CRUISE) and DO_JUMP (param1 target, taken param2 times, as PX4's
navigator/mission_base.cpp `getNonJumpItem`); every other accepted item is
stored, downloaded and passed over at once (MISSION_ITEM_REACHED sent), as
PX4 "reaches" its DO_* commands (navigator/mission_block.cpp). Items are
flown from what PX4 keeps of them (`px4_readback`).

Commands (COMMAND_LONG or COMMAND_INT), each answered by COMMAND_ACK:
ARM_DISARM 400, NAV_TAKEOFF 22, DO_SET_MODE 176 (PX4 custom AUTO.* modes, or
base mode with AUTO_ENABLED and no custom flag = mission), MISSION_START 300,
DO_SET_MISSION_CURRENT 224, NAV_RETURN_TO_LAUNCH 20, NAV_LAND 21,
DO_REPOSITION 192, DO_CHANGE_SPEED 178, DO_SET_HOME 179, INJECT_FAILURE 420,
REQUEST_MESSAGE 512, SET_MESSAGE_INTERVAL 511, GET_MESSAGE_INTERVAL 510,
REQUEST_AUTOPILOT_CAPABILITIES 520, REQUEST_PROTOCOL_VERSION 519 (PROTOCOL_VERSION,
encoded by `ProtocolVersionMessage`: pymavlink's `common` lacks it),
GET_HOME_POSITION 410; anything else MAV_RESULT_UNSUPPORTED. The SET_MODE
message, PING and TIMESYNC are answered too. Results, texts and the PX4 source
of each (Commander.cpp, mavlink_receiver.cpp, ...) are in the handlers'
docstrings and docs/mock.md ("PX4 vehicle behaviour").

PX4 commander behaviour (`Px4Params`): the vehicle idles in AUTO.LOITER (never
AUTO.READY, which no PX4 navigation state maps to), refuses to arm for
`preflight_s` after boot (0 by default, 3 s in `uav-replan mock`;
TEMPORARILY_REJECTED, "Preflight Fail: ekf2 missing data"), disarms
COM_DISARM_PRFLT after arming without a take-off and COM_DISARM_LAND after a
landing, and reports system_status ACTIVE whenever armed (streams/HEARTBEAT.hpp).

MAV_CMD_INJECT_FAILURE (param1 unit, param2 type, param3 instance, as PX4):

| unit (param1)       | type (param2) | effect                                                  |
|---------------------|---------------|---------------------------------------------------------|
| MOTOR 101           | OFF 1         | NF serious, motor cause, heartbeat kept                 |
| SYSTEM_BATTERY 100  | OFF 1         | NF serious, battery dead, heartbeat kept                |
| SYSTEM_BATTERY 100  | WRONG 4       | AF, battery cause (cells lost)                          |
| MOTOR 101           | SLOW 5        | AF, motor cause (damage: more energy per metre)         |
| MAVLINK_SIGNAL 105  | OFF 1         | link loss: the vehicle goes silent and ignores input    |
| MOTOR / BATTERY     | OK 0          | clears the fault flag (lost energy stays lost)          |

For AF, param4 = level 1..3 (default 2) and param5 = remaining range in metres
(default: the level's fraction of the current range, `AF_RANGE_FRACTION`) are
this project's documented extension (PX4 ignores params 4-7); so is param6 = 1
on an OFF (NF) failure: the heartbeat, and all telemetry, stop after the ACK. Other
unit/type pairs are UNSUPPORTED. `apply_fault()` applies a
`planners.model.Fault` directly (AF -> battery cause, NF -> motor cause unless
told otherwise), and `VehicleConfig.faults` are applied at their `at_s`.

Parameters: a handful of PX4 names (`PARAMS`) answer PARAM_REQUEST_LIST /
PARAM_REQUEST_READ / PARAM_SET (integers bytewise, as PX4), so ground stations
that read MIS_TAKEOFF_ALT and the like get answers; setting MPC_XY_CRUISE
changes the cruise speed, hence the time_remaining divisor.

Signing: with `signing_key` set, every outgoing frame is signed and incoming
frames must carry a valid signature, except HEARTBEAT and RADIO_STATUS (as PX4
and ArduPilot accept them unsigned); rejected frames are counted in
`stats.rejected`. Undecodable bytes are dropped and counted in
`stats.garbage`; nothing a peer sends raises out of `receive`.
"""

from __future__ import annotations

import functools
import hashlib
import logging
import math
import struct
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass, field, replace
from typing import Any, ClassVar, Literal, cast, get_args

from pymavlink.dialects.v20 import common as mavlink

from planners.geo import Origin, geodetic_to_local
from planners.model import Fault, FaultType, Level, Scenario
from sitl_mock import telemetry as tm
from sitl_mock import vehicle as vm
from sitl_mock.mission import MissionItem, MissionServer, MissionStore, Refusal, px4_readback

logger = logging.getLogger(__name__)

COMPONENT_ID = 1
AF_RANGE_FRACTION = {1: 0.6, 2: 0.35, 3: 0.1}  # default AF remaining range, share of current
UNSIGNED_OK = frozenset({mavlink.MAVLINK_MSG_ID_HEARTBEAT, mavlink.MAVLINK_MSG_ID_RADIO_STATUS})

FAILURE_UNIT_BATTERY = 100
FAILURE_UNIT_MOTOR = 101
FAILURE_UNIT_MAVLINK = 105
FAILURE_OK, FAILURE_OFF, FAILURE_WRONG, FAILURE_SLOW = 0, 1, 4, 5

M = mavlink
DEFAULT_INTERVALS: dict[int, float] = {
    M.MAVLINK_MSG_ID_HEARTBEAT: 1.0,
    M.MAVLINK_MSG_ID_SYS_STATUS: 1.0,
    M.MAVLINK_MSG_ID_BATTERY_STATUS: 1.0,
    M.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: 1.0,
    M.MAVLINK_MSG_ID_MISSION_CURRENT: 1.0,
    M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: 0.2,
    M.MAVLINK_MSG_ID_LOCAL_POSITION_NED: 0.2,
    M.MAVLINK_MSG_ID_HOME_POSITION: 5.0,
    M.MAVLINK_MSG_ID_ATTITUDE: 0.0,  # 0 = off until requested
    M.MAVLINK_MSG_ID_GPS_RAW_INT: 0.0,
}
STEP_WHILE_FLYING_S = 0.1  # model steps between telemetry while airborne keep arrivals timely

# Mission commands the model executes; every other accepted item is stored and
# passed over (vm.Command.SKIP). VTOL take-off/landing fly as a multicopter's,
# LOITER_TO_ALT as a waypoint (a multicopter climbs there, no circling).
EXECUTED: dict[int, vm.Command] = {
    M.MAV_CMD_NAV_WAYPOINT: vm.Command.WAYPOINT,
    M.MAV_CMD_NAV_LOITER_UNLIM: vm.Command.LOITER_UNLIM,
    M.MAV_CMD_NAV_LOITER_TIME: vm.Command.LOITER_TIME,
    M.MAV_CMD_NAV_RETURN_TO_LAUNCH: vm.Command.RETURN_TO_LAUNCH,
    M.MAV_CMD_NAV_LAND: vm.Command.LAND,
    M.MAV_CMD_NAV_TAKEOFF: vm.Command.TAKEOFF,
    M.MAV_CMD_NAV_LOITER_TO_ALT: vm.Command.WAYPOINT,
    M.MAV_CMD_NAV_VTOL_TAKEOFF: vm.Command.TAKEOFF,
    M.MAV_CMD_NAV_VTOL_LAND: vm.Command.LAND,
    M.MAV_CMD_DO_JUMP: vm.Command.DO_JUMP,
    M.MAV_CMD_DO_CHANGE_SPEED: vm.Command.CHANGE_SPEED,
}


# PX4 answers these requests with the message first, then the COMMAND_ACK
# (MavlinkReceiver::handle_message_command_both sends before it acknowledges).
REPLY_FIRST = frozenset({
    M.MAV_CMD_REQUEST_MESSAGE, M.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES,
    M.MAV_CMD_REQUEST_PROTOCOL_VERSION, M.MAV_CMD_GET_HOME_POSITION,
    M.MAV_CMD_GET_MESSAGE_INTERVAL,
})
# What PX4 says while the estimator has no data (EstimatorChecks::checkEstimatorStatus,
# HealthAndArmingChecks/checks/estimatorCheck.cpp).
PREFLIGHT_FAIL_TEXT = "Preflight Fail: ekf2 missing data"
# PX4 modes that exist (px4_custom_mode.h) but are not modelled: UNSUPPORTED here.
# Main: MANUAL 1, ALTCTL 2, POSCTL 3, ACRO 5, OFFBOARD 6, STABILIZED 7. AUTO sub modes
# the commander switches to: FOLLOW_TARGET 8, PRECLAND 9, EXTERNAL1..8 11-18 (7 and
# VTOL_TAKEOFF 10 are not in its switch: "Unsupported auto mode").
PX4_MAIN_NOT_MODELLED = frozenset({1, 2, 3, 5, 6, 7})
PX4_SUB_NOT_MODELLED = frozenset({8, 9, *range(11, 19)})
PROTOCOL_VERSION_ID = 300  # MAVLINK_MSG_ID_PROTOCOL_VERSION (not in pymavlink's common)


# PX4 parameter name -> (VehicleParams field it sets, MAV_PARAM_TYPE). Enough for
# ground stations that read a few PX4 parameters; PARAM_SET of these takes effect.
PARAMS: dict[str, tuple[str | None, int]] = {
    "MAV_SYS_ID": (None, M.MAV_PARAM_TYPE_INT32),  # read-only here: it is the UAV id
    "MIS_TAKEOFF_ALT": ("takeoff_alt_m", M.MAV_PARAM_TYPE_REAL32),
    "MPC_XY_CRUISE": ("cruise_speed_mps", M.MAV_PARAM_TYPE_REAL32),
    "MPC_ACC_HOR": ("max_accel_mps2", M.MAV_PARAM_TYPE_REAL32),
    "NAV_ACC_RAD": ("accept_radius_m", M.MAV_PARAM_TYPE_REAL32),
    "RTL_RETURN_ALT": ("rtl_alt_m", M.MAV_PARAM_TYPE_REAL32),
}


# Which autopilot a mock vehicle behaves as (see the module docstring).
Autopilot = Literal["px4", "ardupilot"]
AUTOPILOTS: tuple[str, ...] = get_args(Autopilot)


@dataclass(frozen=True)
class CopterParams:
    """ArduPilot Copter settings of a vehicle with `autopilot="ardupilot"` (PX4 ignores them).

    `prearm_s` is not an ArduPilot parameter: ArduPilot refuses to arm until its
    pre-arm checks pass (EKF converged, GPS, ...), which in SITL takes a few
    seconds after boot; the mock refuses for this many simulated seconds.
    `disarm_delay_s` is DISARM_DELAY (default 10, 0 disables auto-disarm),
    `auto_options` AUTO_OPTIONS (bit 0: allow arming in AUTO, bit 1: take off
    in AUTO without raising the throttle; default 0), both settable by PARAM_SET.
    """

    prearm_s: float = 5.0
    disarm_delay_s: int = 10
    auto_options: int = 0

    def __post_init__(self) -> None:
        if not (math.isfinite(self.prearm_s) and self.prearm_s >= 0):
            raise ValueError(f"prearm_s must be >= 0, got {self.prearm_s}")
        if not 0 <= self.disarm_delay_s <= 127:  # constrain_int16(g.disarm_delay, 0, 127)
            raise ValueError(f"disarm_delay_s must be 0..127, got {self.disarm_delay_s}")


@dataclass(frozen=True)
class Px4Params:
    """PX4 commander timings of a vehicle with `autopilot="px4"` (ArduPilot ignores them).

    `preflight_s` is not a PX4 parameter: PX4 refuses to arm while its
    preflight checks fail, and in SITL they fail for the first seconds after
    boot ("Preflight Fail: ekf2 missing data" until the estimator has data,
    HealthAndArmingChecks/checks/estimatorCheck.cpp); the mock refuses for
    this many simulated seconds. The library default is 0 (checks pass at
    boot: in-process clients and tests that arm at once keep working);
    `uav-replan mock` uses 3 s (`--preflight-s`), as PX4 SITL behaves.
    `disarm_preflight_s` is COM_DISARM_PRFLT
    (default 10 s: armed but no take-off within it -> disarm; <= 0 disables)
    and `disarm_land_s` COM_DISARM_LAND (default 2 s on the ground after a
    landing -> disarm; <= 0 disables), both from
    src/modules/commander/commander_params.c, used by
    Commander::handleAutoDisarm.
    """

    preflight_s: float = 0.0
    disarm_preflight_s: float = 10.0
    disarm_land_s: float = 2.0

    def __post_init__(self) -> None:
        for name in ("preflight_s", "disarm_preflight_s", "disarm_land_s"):
            v = getattr(self, name)
            if not math.isfinite(v):
                raise ValueError(f"{name} must be finite, got {v}")
        if self.preflight_s < 0:
            raise ValueError(f"preflight_s must be >= 0, got {self.preflight_s}")


@dataclass(frozen=True)
class VehicleConfig:
    """One vehicle. Positions are metres on the scenario's local plane."""

    uav_id: int
    position: tuple[float, float] = (0.0, 0.0)
    origin: Origin = (47.397742, 8.545594, 488.0)
    params: vm.VehicleParams = field(default_factory=vm.VehicleParams)
    signing_key: bytes | None = None
    signing_timestamp: int = 0  # 10 us units since 2015; 0: the Fleet adapter uses wall time
    faults: tuple[Fault, ...] = ()  # applied at their at_s (simulated)
    nf_heartbeat: bool = True  # NF faults from the schedule keep (True) or stop the heartbeat
    max_mission_distance_m: float = 50_000.0  # farther items are INVALID_PARAM5_X
    autopilot: Autopilot = "px4"  # "ardupilot": an ArduPilot Copter (sitl_mock.ardupilot)
    copter: CopterParams = field(default_factory=CopterParams)  # used when "ardupilot"
    px4: Px4Params = field(default_factory=Px4Params)  # used when "px4"
    # Where in each interval its streams fall, in simulated seconds: a real
    # vehicle's boot time sets it. 0 puts every mock vehicle's on one grid.
    stream_phase_s: float = 0.0

    def __post_init__(self) -> None:
        if not 1 <= self.uav_id <= 255:
            raise ValueError(f"uav id must be 1..255 (the MAVLink system id), got {self.uav_id}")
        if self.autopilot not in AUTOPILOTS:
            raise ValueError(f"uav {self.uav_id}: autopilot must be one of "
                             f"{', '.join(AUTOPILOTS)}, got {self.autopilot!r}")
        if self.signing_key is not None and len(self.signing_key) != 32:
            raise ValueError(f"signing key must be 32 bytes, got {len(self.signing_key)}")
        for f in self.faults:
            # Checked here, not when the fault fires inside a timer callback.
            if f.type is FaultType.AF and f.level is Level.HEALTHY:
                raise ValueError(f"uav {self.uav_id}: an AF fault needs a level")


def scenario_vehicles(
    scenario: Scenario,
    *,
    cruise_speed_mps: float | None = None,
    autopilot: str | Mapping[int, str] = "px4",
    **common: Any,
) -> list[VehicleConfig]:
    """The vehicles `uav-replan sitl` flies for a scenario: from its launch
    points (`start_m`, else `position_m`), at its `sitl` speed and altitude,
    with its faults on their schedule. `autopilot` is one personality for all
    ("px4" or "ardupilot") or a mapping UAV id -> personality (UAVs not in it
    are "px4"). `common` holds the VehicleConfig fields every vehicle shares
    (signing key, ...). ValueError for an unknown personality or UAV id."""
    params = vm.VehicleParams(
        cruise_speed_mps=cruise_speed_mps or scenario.sitl.cruise_speed_mps,
        takeoff_alt_m=scenario.sitl.altitude_m,
    )
    ids = [u.id for u in scenario.uavs]
    if isinstance(autopilot, str):
        chosen = dict.fromkeys(ids, autopilot)
    else:
        unknown = sorted(set(autopilot) - set(ids))
        if unknown:
            raise ValueError(f"{scenario.source}: autopilot given for UAV "
                             f"{', '.join(map(str, unknown))}, which the scenario does not have")
        chosen = {i: autopilot.get(i, "px4") for i in ids}
    bad = sorted({a for a in chosen.values() if a not in AUTOPILOTS})
    if bad:
        raise ValueError(f"autopilot must be one of {', '.join(AUTOPILOTS)}, got "
                         f"{', '.join(map(repr, bad))}")
    starts = scenario.starts or {}
    out = []
    for u in scenario.uavs:
        pos = starts.get(u.id, u.position)
        if pos is None:
            raise ValueError(f"{scenario.source}: uav {u.id} has no position; a vehicle needs one")
        faults = tuple(f for f in scenario.faults if f.uav == u.id)
        out.append(
            VehicleConfig(
                u.id, position=pos, origin=scenario.origin, params=params, faults=faults,
                autopilot=cast(Autopilot, chosen[u.id]), **common,  # checked above
            )
        )
    return out


@dataclass(frozen=True)
class CoreStats:
    received: int
    sent: int
    garbage: int
    rejected: int  # unsigned or badly signed frames refused under signing
    uploads_ok: int
    uploads_failed: int


class VehicleCore:
    """A vehicle on the wire: model + mission server + streams + commands.

    `VehicleCore(config)` is PX4, or the ArduPilot Copter subclass when
    `config.autopilot == "ardupilot"`: callers never choose the class.
    """

    def __new__(cls, config: VehicleConfig, now: float = 0.0) -> VehicleCore:
        if cls is VehicleCore and config.autopilot == "ardupilot":
            # Imported here: sitl_mock.ardupilot builds on this module.
            from sitl_mock.ardupilot import CopterCore
            return super().__new__(CopterCore)
        return super().__new__(cls)

    def __init__(self, config: VehicleConfig, now: float = 0.0) -> None:
        self.config = config
        self.sysid = config.uav_id
        self.params = config.params
        self.state = vm.initial_state(config.position[0], config.position[1], config.params)
        self.mav = _Codec(None, srcSystem=self.sysid, srcComponent=COMPONENT_ID)
        self.mav.robust_parsing = True
        if config.signing_key is not None:
            sg = self.mav.signing
            sg.secret_key = config.signing_key
            sg.sign_outgoing = True
            sg.link_id = 0
            sg.timestamp = config.signing_timestamp
            sg.allow_unsigned_callback = _allow_unsigned
        self.mission: MissionStore = self._make_mission_server()
        self.intervals = dict(DEFAULT_INTERVALS)
        self._due: dict[int, float] = {k: now for k, v in self.intervals.items() if v > 0}
        self._last_step = now
        self._pending_faults = sorted(config.faults, key=lambda f: f.at_s)
        self.silent = False  # link loss: nothing in, nothing out
        self._started = False
        # PX4 commander state (Commander.cpp; unused by the ArduPilot subclass).
        self.px4 = config.px4
        self._boot = now
        self._armed_at: float | None = None
        self._taken_off = False  # Commander::_have_taken_off_since_arming
        self._landed_at: float | None = None  # landed after a take-off, still armed
        self._shown_mode: vm.Mode | None = None  # reported while armed on the ground after landing
        self._after_disarm = vm.Mode.HOLD  # UserModeIntention::_nav_state_after_disarming
        self._cmd_int = False  # the command being handled came as COMMAND_INT
        self._command_frame: int | None = None  # and its frame
        if config.autopilot == "px4":
            self.state = vm.set_mode(self.state, vm.Mode.HOLD)  # PX4 boots in AUTO.LOITER
        self._received = 0
        self._sent = 0
        self._garbage = 0
        self._rejected = 0
        # The target system of each frame last returned (0: none): a vehicle on several
        # links routes by it (sitl_mock.adapter).
        self.last_targets: list[int] = []

    # -- public inputs --------------------------------------------------------------

    def receive(self, data: bytes, now: float) -> list[bytes]:
        if self.silent or self._dead:
            self.last_targets = []
            return []
        out: list[Any] = []
        self._advance(now, out)
        if self.silent or self._dead:  # a scheduled fault just struck
            self.last_targets = []
            return []
        try:
            msgs = self.mav.parse_buffer(data) or []
        except Exception:  # a codec bug must not take the fleet down
            logger.warning("uav %d: undecodable datagram dropped", self.sysid, exc_info=True)
            self._garbage += 1
            msgs = []
        if self.mav.buf_len() > 0:
            # A datagram holds whole frames: a partial one left over is garbage, and
            # keeping it would misalign the parse of the next datagram.
            self._garbage += 1
            self._reset_parser()
        for msg in msgs:
            if msg.get_type() == "BAD_DATA":
                if "signature" in str(getattr(msg, "reason", "")):
                    self._rejected += 1
                    logger.warning("uav %d: refused a frame: %s (%d refused so far)",
                                   self.sysid, getattr(msg, "reason", "bad signature"),
                                   self._rejected)
                else:
                    self._garbage += 1
                continue
            self._received += 1
            try:
                out.extend(self._on_message(msg, now))
            except Exception:
                logger.warning("uav %d: malformed %s dropped", self.sysid, msg.get_type(),
                               exc_info=True)
                self._garbage += 1
        # Not quiet when this datagram arrived: replies go out up to a _GoSilent marker,
        # even if a command just made the vehicle silent (its ACK must still leave).
        return self._encode(out, now, check_quiet=False)

    def handle_timer(self, now: float) -> list[bytes]:
        out: list[Any] = []
        self._advance(now, out)
        out.extend(self.mission.handle_timer(now).send)
        quiet = self.silent or self._dead
        for msg_id, due in list(self._due.items()):
            if due <= now + 1e-9:
                # Silent vehicles keep their schedule (so the timer moves on) but send nothing.
                m = None if quiet else self._stream_message(msg_id, now)
                if m is not None:
                    out.append(m)
                iv = self.intervals[msg_id]
                ph = self.config.stream_phase_s
                self._due[msg_id] = (math.floor((now - ph) / iv + 1e-9) + 1) * iv + ph
        return self._encode(out, now)

    def next_timer(self) -> float:
        t = min(self._due.values(), default=math.inf)
        mt = self.mission.next_timer()
        if mt is not None:
            t = min(t, mt)
        if self._pending_faults:
            t = min(t, self._pending_faults[0].at_s)
        if self.state.armed or not self.state.landed:
            t = min(t, self._last_step + STEP_WHILE_FLYING_S)
        return t

    def apply_fault(
        self, fault: Fault, *, cause: vm.FaultCause | None = None, heartbeat: bool | None = None
    ) -> None:
        """Apply a `planners.model.Fault` now (the schedule and the tests use this)."""
        no_fly = fault.type is FaultType.NF
        level = int(fault.level) if fault.level is not Level.HEALTHY else 3
        if cause is None:
            cause = vm.FaultCause.MOTOR if no_fly else vm.FaultCause.BATTERY
        hb = self.config.nf_heartbeat if heartbeat is None else heartbeat
        logger.info("uav %d: fault %s level %d cause %s range %s", self.sysid, fault.type.value,
                    level, cause.value, fault.range_m)
        self.state = vm.apply_fault(self.state, no_fly=no_fly, level=level, cause=cause,
                                    range_m=fault.range_m, heartbeat=hb)

    @property
    def stats(self) -> CoreStats:
        ms = self.mission.stats
        return CoreStats(self._received, self._sent, self._garbage, self._rejected,
                         ms.uploads_ok, ms.uploads_failed)

    @property
    def time_boot_ms(self) -> int:
        return int(self._last_step * 1000)

    # -- internals ------------------------------------------------------------------

    @property
    def _dead(self) -> bool:
        f = self.state.fault
        return f is not None and f.no_fly and not f.heartbeat

    def _reset_parser(self) -> None:
        self.mav.buf = bytearray()
        self.mav.buf_index = 0
        self.mav.expected_length = mavlink.HEADER_LEN_V1 + 2
        self.mav.have_prefix_error = False

    def _encode(self, msgs: Iterable[Any], now: float, check_quiet: bool = True) -> list[bytes]:
        self.last_targets = []
        if check_quiet and (self.silent or self._dead):
            return []
        if self.config.signing_key is not None:
            # pymavlink only adds 1 per signed frame, so its clock would fall behind real
            # time and a ground station connecting later would refuse the stream as a
            # replay (> 1 min old). Keep it moving with (simulated) time.
            sg = self.mav.signing
            sg.timestamp = max(sg.timestamp, self.config.signing_timestamp + int(now * 100_000))
        frames = []
        for m in msgs:
            if isinstance(m, _GoSilent):
                self.silent = True
                break
            frames.append(bytes(m.pack(self.mav)))
            self.last_targets.append(getattr(m, "target_system", 0))
            self.mav.seq = (self.mav.seq + 1) % 256
        self._sent += len(frames)
        return frames

    def _advance(self, now: float, out: list[Any]) -> None:
        """Step the model to `now`, apply due faults, turn events into messages."""
        while self._pending_faults and self._pending_faults[0].at_s <= now:
            f = self._pending_faults.pop(0)
            self._step_to(max(self._last_step, f.at_s), out)
            self.apply_fault(f)
        self._step_to(now, out)

    def _step_to(self, now: float, out: list[Any]) -> None:
        dt = now - self._last_step
        if dt <= 0:
            return
        before = self.state
        self.state, events = vm.step(self.state, self.params, dt)
        self._last_step = now
        self._after_step(before, events, now, out)

    def _after_step(
        self, before: vm.VehicleState, events: list[vm.Event], now: float, out: list[Any]
    ) -> None:
        """Turn the model's events into messages (PX4: item seq = mission seq)."""
        for ev in events:
            if isinstance(ev, vm.ItemReached):
                out.append(M.MAVLink_mission_item_reached_message(ev.seq))
            elif isinstance(ev, vm.BatteryExhausted):
                logger.info("uav %d: battery exhausted in flight", self.sysid)
        if self.state.current != before.current:
            self.mission.current = self.state.current
            out.append(self._mission_current())
        self._px4_after_step(before, events, now, out)

    def _px4_after_step(
        self, before: vm.VehicleState, events: list[vm.Event], now: float, out: list[Any]
    ) -> None:
        """Landing and auto-disarm as PX4's commander (Commander.cpp).

        The model disarms at touchdown; PX4 detects the landing ("Landing
        detected", `landDetectorUpdate`), stays armed in its mode and disarms
        COM_DISARM_LAND seconds later ("Disarmed by landing"); armed without a
        take-off it disarms after COM_DISARM_PRFLT ("Disarmed by auto preflight
        disarming", `handleAutoDisarm`). A disarm returns to the last armable
        mode the user chose (`UserModeIntention::onDisarm`)."""
        s = self.state
        touched = any(isinstance(ev, vm.Landed) for ev in events)
        if touched and before.armed and not s.armed and not self._no_fly():
            out.append(_statustext(M.MAV_SEVERITY_INFO, "Landing detected"))
            # Keep it armed and still on the ground (HOLD at its point) while PX4 waits.
            self.state = s = replace(vm.set_mode(s, vm.Mode.HOLD), armed=True,
                                     hold_point=(s.x, s.y, 0.0))
            self._shown_mode = before.mode if before.mode is not vm.Mode.READY else vm.Mode.LAND
            self._landed_at = now
        if not s.armed:
            if before.armed:  # disarmed by the model (NF fault on the ground)
                self._armed_state_reset()
            return
        if not s.landed:
            self._taken_off = True
            self._landed_at = None
            return
        if self._no_fly():
            return
        p = self.px4
        if self._taken_off:
            if (self._landed_at is not None and p.disarm_land_s > 0
                    and now - self._landed_at >= p.disarm_land_s - 1e-9):
                self._px4_disarm("landing", out)
        elif (p.disarm_preflight_s > 0 and self._armed_at is not None
              and now - self._armed_at >= p.disarm_preflight_s - 1e-9):
            self._px4_disarm("auto preflight disarming", out)

    def _armed_state_reset(self) -> None:
        self._armed_at = None
        self._taken_off = False
        self._landed_at = None
        self._shown_mode = None

    def _px4_disarm(self, reason: str, out: list[Any]) -> None:
        """Commander::disarm: "Disarmed by <reason>", back to the after-disarm mode."""
        self.state = vm.set_mode(vm.disarm(self.state), self._after_disarm)
        self._armed_state_reset()
        out.append(_statustext(M.MAV_SEVERITY_INFO, f"Disarmed by {reason}"))

    # -- personality hooks (PX4 here; sitl_mock.ardupilot overrides them) --------------

    def _make_mission_server(self) -> MissionStore:
        return MissionServer(position_check=self._position_check)

    def _heartbeat(self) -> Any:
        return tm.heartbeat(self.state, self._shown_mode, tm.px4_system_status(self.state))

    def _mission_current(self) -> Any:
        return tm.mission_current(self.state, self._started)

    def _autopilot_version(self) -> Any:
        return _autopilot_version(self.sysid)

    def _on_other_message(self, msg: Any, now: float) -> list[Any]:
        """PING, TIMESYNC and SET_MODE as PX4 (mavlink_receiver.cpp); anything
        else no handler took (HEARTBEAT of the GCS, ...): PX4 says nothing."""
        kind = msg.get_type()
        if kind == "PING":
            # handle_message_ping: a request (target 0/0) goes back to its sender with
            # the same time_usec and seq; a ping addressed to us is a reply: no answer.
            if msg.target_system == 0 and msg.target_component == 0:
                return [M.MAVLink_ping_message(msg.time_usec, msg.seq, msg.get_srcSystem(),
                                               msg.get_srcComponent())]
            return []
        if kind == "TIMESYNC":
            # MavlinkTimesync::handle_message: tc1 == 0 is a request: tc1 = our time (ns
            # since boot), ts1 echoed; tc1 > 0 is the answer to one of ours (none sent).
            if msg.tc1 == 0:
                return [M.MAVLink_timesync_message(int(now * 1e9), msg.ts1)]
            return []
        if kind == "SET_MODE":
            # handle_message_set_mode: published as DO_SET_MODE (base mode, main, sub);
            # the commander's answer goes out as a COMMAND_ACK for 176 like any other
            # (mavlink_main.cpp sends every vehicle_command_ack not from external).
            if msg.target_system not in (0, self.sysid):
                return []
            main, sub = (msg.custom_mode >> 16) & 0xFF, (msg.custom_mode >> 24) & 0xFF
            extra: list[Any] = []
            result = self._cmd_set_mode((float(msg.base_mode), float(main), float(sub)), extra)
            ack = M.MAVLink_command_ack_message(M.MAV_CMD_DO_SET_MODE, result, 0, 0,
                                                msg.get_srcSystem(), msg.get_srcComponent())
            return [*extra, ack]
        return []

    def _stream_message(self, msg_id: int, now: float) -> Any | None:
        s, p, o = self.state, self.params, self.config.origin
        if msg_id == M.MAVLINK_MSG_ID_HEARTBEAT:
            return self._heartbeat()
        if msg_id == M.MAVLINK_MSG_ID_SYS_STATUS:
            return tm.sys_status(s, p, 0, self._garbage)
        if msg_id == M.MAVLINK_MSG_ID_BATTERY_STATUS:
            return tm.battery_status(s, p)
        if msg_id == M.MAVLINK_MSG_ID_EXTENDED_SYS_STATE:
            return tm.extended_sys_state(s)
        if msg_id == M.MAVLINK_MSG_ID_MISSION_CURRENT:
            return self._mission_current()
        if msg_id == M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT:
            return tm.global_position_int(s, o, now)
        if msg_id == M.MAVLINK_MSG_ID_LOCAL_POSITION_NED:
            return tm.local_position_ned(s, now)
        if msg_id == M.MAVLINK_MSG_ID_HOME_POSITION:
            return tm.home_position(s, o, now)
        if msg_id == M.MAVLINK_MSG_ID_ATTITUDE:
            return tm.attitude(s, now)
        if msg_id == M.MAVLINK_MSG_ID_GPS_RAW_INT:
            return tm.gps_raw_int(s, o, now)
        if msg_id == M.MAVLINK_MSG_ID_AUTOPILOT_VERSION:
            return self._autopilot_version()
        if msg_id == PROTOCOL_VERSION_ID:
            # Mavlink::send_protocol_version: version 200 on a MAVLink 2 link, min 100,
            # max 200; the mock has no git hashes (zeros).
            return ProtocolVersionMessage(200, 100, 200, bytes(8), bytes(8))
        return None

    def _on_message(self, msg: Any, now: float) -> list[Any]:
        kind = msg.get_type()
        target = getattr(msg, "target_system", None)
        if target is not None and target not in (0, self.sysid):
            return []  # addressed to another vehicle
        comp = getattr(msg, "target_component", None)
        if comp is not None and comp not in (0, COMPONENT_ID):
            return []  # addressed to a camera, gimbal, ... we do not have
        if kind.startswith("MISSION_"):
            return self._on_mission_message(msg, now)
        if kind in ("PARAM_REQUEST_LIST", "PARAM_REQUEST_READ", "PARAM_SET"):
            return self._on_param(msg)
        if kind == "COMMAND_LONG":
            params = (msg.param1, msg.param2, msg.param3, msg.param4, msg.param5, msg.param6,
                      msg.param7)
            self._cmd_int = False
            self._command_frame = None
            return self._on_command(msg, msg.command, params, now)
        if kind == "COMMAND_INT":
            params = (msg.param1, msg.param2, msg.param3, msg.param4, float(msg.x),
                      float(msg.y), msg.z)
            self._cmd_int = True
            self._command_frame = int(msg.frame)
            return self._on_command(msg, msg.command, params, now)
        return self._on_other_message(msg, now)

    def _on_mission_message(self, msg: Any, now: float) -> list[Any]:
        if msg.get_type() == "MISSION_SET_CURRENT":
            if 0 <= msg.seq < len(self.state.mission):
                self._set_current(msg.seq)
            return [self._mission_current()]
        res = self.mission.handle(msg, now)
        if res.committed is not None:
            self._commit_mission(res.committed)
            return [*res.send, self._mission_current()]
        return list(res.send)

    # -- parameters -------------------------------------------------------------------

    def _param_table(self) -> list[tuple[str, float, int]]:
        p = self.params
        return [(name, float(getattr(p, attr)) if attr else float(self.sysid), ptype)
                for name, (attr, ptype) in PARAMS.items()]

    def _param_value(self, index: int) -> Any:
        table = self._param_table()
        name, value, ptype = table[index]
        if ptype == M.MAV_PARAM_TYPE_INT32:  # PX4 encodes integers bytewise in the float
            value = struct.unpack("<f", struct.pack("<i", int(value)))[0]
        return M.MAVLink_param_value_message(name.encode(), value, ptype, len(table), index)

    def _param_names(self) -> list[str]:
        return list(PARAMS)

    def _set_param(self, name: str, value: float) -> None:
        """PARAM_SET of a known name; a refused value leaves it (the echo says so)."""
        attr = PARAMS[name][0]
        if attr is not None and math.isfinite(value) and value > 0:
            self.params = replace(self.params, **{attr: value})

    def _on_param(self, msg: Any) -> list[Any]:
        names = self._param_names()
        kind = msg.get_type()
        if kind == "PARAM_REQUEST_LIST":
            return [self._param_value(i) for i in range(len(names))]
        pid = _param_name(msg.param_id)
        if kind == "PARAM_REQUEST_READ":
            idx = msg.param_index if msg.param_index >= 0 else (
                names.index(pid) if pid in names else -1)
            return [self._param_value(idx)] if 0 <= idx < len(names) else []  # silence
        if pid not in names:
            return []
        self._set_param(pid, float(msg.param_value))
        return [self._param_value(names.index(pid))]  # the value now held

    # -- mission --------------------------------------------------------------------

    def _position_check(self, item: MissionItem) -> Refusal | None:
        if item.x == 0 and item.y == 0 and item.command in (21, 22, 84, 85):
            return None  # take-off or land "here"
        x, y = geodetic_to_local(item.x / 1e7, item.y / 1e7, self.config.origin)
        if math.hypot(x - self.state.home[0], y - self.state.home[1]) > \
                self.config.max_mission_distance_m:
            return Refusal(int(M.MAV_MISSION_INVALID_PARAM5_X), "too far from home")
        return None

    def _commit_mission(self, items: tuple[MissionItem, ...]) -> None:
        wps = tuple(self._to_waypoint(it) for it in items)
        self.state = vm.set_mission(self.state, wps)
        self._started = False
        self.mission.current = self.state.current
        logger.info("uav %d: mission of %d items in force", self.sysid, len(wps))

    def _to_waypoint(self, item: MissionItem) -> vm.Waypoint:
        # Flown from what PX4 keeps of the item (its navigator sees only that):
        # the int16 jump target, the hold time, the frame's altitude reference.
        it = px4_readback(item)
        cmd = EXECUTED.get(it.command, vm.Command.SKIP)
        if cmd is vm.Command.DO_JUMP:
            return vm.Waypoint(cmd, None, None, 0.0, jump_to=int(it.param1),
                               repeat=int(it.param2))
        if cmd is vm.Command.CHANGE_SPEED:
            speed = it.param2 if math.isfinite(it.param2) and it.param2 > 0 else None
            return vm.Waypoint(cmd, None, None, 0.0, speed_mps=speed)
        if cmd is vm.Command.SKIP:
            return vm.Waypoint(cmd, None, None, 0.0)
        if it.frame == M.MAV_FRAME_MISSION or (it.x == 0 and it.y == 0 and it.command != 16):
            x = y = None
        else:
            x, y = geodetic_to_local(it.x / 1e7, it.y / 1e7, self.config.origin)
        alt = it.z - self.config.origin[2] if it.frame == M.MAV_FRAME_GLOBAL_INT else it.z
        # MissionBlock::get_time_inside: waypoints (multicopter) and loiter-time hold.
        timed = it.command in (M.MAV_CMD_NAV_WAYPOINT, M.MAV_CMD_NAV_LOITER_TIME)
        hold = it.param1 if timed and math.isfinite(it.param1) else 0.0
        acc = it.param2 if it.command == M.MAV_CMD_NAV_WAYPOINT and math.isfinite(it.param2) \
            else 0.0
        return vm.Waypoint(cmd, x, y, alt, max(0.0, hold), max(0.0, acc))

    def _set_current(self, seq: int, *, reset_jumps: bool = False) -> None:
        self.state = vm.set_current(self.state, seq, reset_jumps=reset_jumps)
        self.mission.current = seq

    # -- commands -------------------------------------------------------------------

    def _on_command(
        self, msg: Any, command: int, p: tuple[float, ...], now: float
    ) -> list[Any]:
        handler = self._handlers.get(command)
        extra: list[Any] = []
        if handler is None:
            result = int(M.MAV_RESULT_UNSUPPORTED)
        else:
            try:
                result = handler(p, extra)
            except (ValueError, OverflowError):
                result = int(M.MAV_RESULT_DENIED)
        ack = M.MAVLink_command_ack_message(command, result, 0, 0, msg.get_srcSystem(),
                                            msg.get_srcComponent())
        if command in self._reply_first:
            return [*extra, ack]
        return [ack, *extra]

    _reply_first: frozenset[int] = frozenset()  # PX4 sets it below the class

    @functools.cached_property
    def _handlers(self) -> dict[int, Callable[[tuple[float, ...], list[Any]], int]]:
        return self._command_handlers()

    def _command_handlers(self) -> dict[int, Callable[[tuple[float, ...], list[Any]], int]]:
        return {
            M.MAV_CMD_COMPONENT_ARM_DISARM: self._cmd_arm,
            M.MAV_CMD_NAV_TAKEOFF: self._cmd_takeoff,
            M.MAV_CMD_DO_SET_MODE: self._cmd_set_mode,
            M.MAV_CMD_MISSION_START: self._cmd_mission_start,
            M.MAV_CMD_DO_SET_MISSION_CURRENT: self._cmd_set_current,
            M.MAV_CMD_NAV_RETURN_TO_LAUNCH: lambda p, e: self._mode(vm.Mode.RTL, e),
            M.MAV_CMD_NAV_LAND: lambda p, e: self._mode(vm.Mode.LAND, e),
            M.MAV_CMD_INJECT_FAILURE: self._cmd_inject,
            M.MAV_CMD_REQUEST_MESSAGE: self._cmd_request_message,
            M.MAV_CMD_SET_MESSAGE_INTERVAL: self._cmd_px4_interval,
            M.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES: lambda p, e: self._px4_request(148, e),
            M.MAV_CMD_DO_REPOSITION: self._cmd_reposition,
            M.MAV_CMD_DO_CHANGE_SPEED: self._cmd_change_speed,
            M.MAV_CMD_DO_SET_HOME: self._cmd_set_home,
            M.MAV_CMD_REQUEST_PROTOCOL_VERSION: lambda p, e: self._px4_request(
                PROTOCOL_VERSION_ID, e),
            M.MAV_CMD_GET_MESSAGE_INTERVAL: self._cmd_get_interval,
            M.MAV_CMD_GET_HOME_POSITION: lambda p, e: self._px4_request(
                M.MAVLINK_MSG_ID_HOME_POSITION, e),
        }

    def _no_fly(self) -> bool:
        f = self.state.fault
        return f is not None and f.no_fly

    def _cmd_arm(self, p: tuple[float, ...], extra: list[Any]) -> int:
        """Commander::handle_command (COMPONENT_ARM_DISARM), `arm`, `disarm`.

        lroundf(param1) must be 1 or 0, else "Unsupported ARM_DISARM param"
        and UNSUPPORTED. A refused transition is TEMPORARILY_REJECTED: arming
        while the preflight checks fail (the first `Px4Params.preflight_s`
        seconds: "Preflight Fail: ekf2 missing data"; a GCS arm runs the checks
        even with param2 = 21196, `arm(reason, from_external || !forced)`),
        disarming in the air without 21196 ("Disarming denied: not landed").
        Already armed / disarmed: ACCEPTED (TRANSITION_NOT_CHANGED).
        """
        action = _lround(p[0])
        if action not in (0, 1):
            extra.append(_statustext(M.MAV_SEVERITY_CRITICAL,
                                     f"Unsupported ARM_DISARM param: {p[0]:.3f}"))
            return int(M.MAV_RESULT_UNSUPPORTED)
        forced = _lround(p[1]) == 21196
        if action == 1:
            return self._px4_arm(extra)
        if not self.state.armed:
            return int(M.MAV_RESULT_ACCEPTED)
        if not self.state.landed and not forced:
            extra.append(_statustext(M.MAV_SEVERITY_CRITICAL, "Disarming denied: not landed"))
            return int(M.MAV_RESULT_TEMPORARILY_REJECTED)
        self._px4_disarm("external command", extra)
        return int(M.MAV_RESULT_ACCEPTED)

    def _px4_arm(self, extra: list[Any], reason: str = "external command") -> int:
        if self.state.armed:
            return int(M.MAV_RESULT_ACCEPTED)
        if self._last_step - self._boot < self.px4.preflight_s - 1e-9:
            extra.append(_statustext(M.MAV_SEVERITY_CRITICAL, PREFLIGHT_FAIL_TEXT))
            return int(M.MAV_RESULT_TEMPORARILY_REJECTED)
        if self._no_fly():
            extra.append(_statustext(M.MAV_SEVERITY_CRITICAL,
                                     "Preflight Fail: vehicle fault (mock)"))
            return int(M.MAV_RESULT_TEMPORARILY_REJECTED)
        self.state = vm.arm(self.state)
        self._armed_at = self._last_step
        self._taken_off = not self.state.landed
        self._landed_at = None
        extra.append(_statustext(M.MAV_SEVERITY_INFO, f"Armed by {reason}"))
        return int(M.MAV_RESULT_ACCEPTED)

    def _cmd_takeoff(self, p: tuple[float, ...], extra: list[Any]) -> int:
        if not self.state.armed or self._no_fly():
            return int(M.MAV_RESULT_DENIED)
        alt = self.params.takeoff_alt_m
        if math.isfinite(p[6]) and p[6] - self.config.origin[2] >= 1.0:
            alt = p[6] - self.config.origin[2]  # PX4: param7 is AMSL
        self._shown_mode = None
        self.state = vm.takeoff(self.state, alt)
        return int(M.MAV_RESULT_ACCEPTED)

    def _mode(self, mode: vm.Mode, extra: list[Any] | None = None) -> int:
        """UserModeIntention::change: always allowed while disarmed; armed, the mode
        must be able to run (a mission needs one; a vehicle with an NF fault can
        only land), else TEMPORARILY_REJECTED (Commander.cpp). HOLD and MISSION
        are remembered as the mode to return to after disarming
        (`_nav_state_after_disarming`; RTL and LAND prevent arming, take-off is
        not kept)."""
        if self.state.armed:
            if mode is vm.Mode.MISSION and not self.state.mission:
                return int(M.MAV_RESULT_TEMPORARILY_REJECTED)
            if self._no_fly() and mode is not vm.Mode.LAND:
                return int(M.MAV_RESULT_TEMPORARILY_REJECTED)
        if mode is vm.Mode.MISSION and self.state.mission:
            self._started = True
        if mode in (vm.Mode.HOLD, vm.Mode.MISSION):
            self._after_disarm = mode
        if mode is vm.Mode.RTL and extra is not None:
            extra.append(_statustext(M.MAV_SEVERITY_INFO, "Returning to launch"))
        if mode is vm.Mode.LAND and extra is not None:
            extra.append(_statustext(M.MAV_SEVERITY_INFO, "Landing at current position"))
        self._shown_mode = None
        self.state = vm.set_mode(self.state, mode)
        return int(M.MAV_RESULT_ACCEPTED)

    def _cmd_set_mode(self, p: tuple[float, ...], extra: list[Any]) -> int:
        """Commander::handle_command (DO_SET_MODE), also for the SET_MODE message.

        With CUSTOM_MODE_ENABLED: main AUTO with sub LOITER 3, MISSION 4, RTL 5,
        TAKEOFF 2, LAND 6 (0 = MISSION); any other AUTO sub mode (READY 1
        included) is "Unsupported auto mode", TEMPORARILY_REJECTED; an unknown
        main mode changes nothing and is ACCEPTED. Without it, AUTO_ENABLED
        selects the mission. Manual, position, offboard, follow-target and
        precision-land modes are not modelled: UNSUPPORTED (PX4 would switch).
        """
        if not all(math.isfinite(v) for v in p[:3]):
            return int(M.MAV_RESULT_DENIED)
        base, main, sub = int(p[0]) & 0xFF, int(p[1]) & 0xFF, int(p[2]) & 0xFF
        if base & M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
            if main == tm.PX4_MAIN_AUTO:
                if sub == 0:
                    return self._mode(vm.Mode.MISSION, extra)
                if sub in tm.SUB_TO_MODE and tm.SUB_TO_MODE[sub] is not vm.Mode.READY:
                    return self._mode(tm.SUB_TO_MODE[sub], extra)
                if sub in PX4_SUB_NOT_MODELLED:
                    return int(M.MAV_RESULT_UNSUPPORTED)
                extra.append(_statustext(M.MAV_SEVERITY_CRITICAL, "Unsupported auto mode"))
                return int(M.MAV_RESULT_TEMPORARILY_REJECTED)
            if main in PX4_MAIN_NOT_MODELLED:
                return int(M.MAV_RESULT_UNSUPPORTED)
            return int(M.MAV_RESULT_ACCEPTED)  # desired_nav_state stays MAX: nothing changes
        if base & M.MAV_MODE_FLAG_AUTO_ENABLED:
            return self._mode(vm.Mode.MISSION, extra)
        if base & M.MAV_MODE_FLAG_MANUAL_INPUT_ENABLED:
            return int(M.MAV_RESULT_UNSUPPORTED)  # POSCTL / STAB / MANUAL: not modelled
        return int(M.MAV_RESULT_ACCEPTED)

    def _cmd_mission_start(self, p: tuple[float, ...], extra: list[Any]) -> int:
        """Commander::handle_command (MISSION_START): no valid mission DENIED with
        "Mission start denied! No valid mission"; param1 not in -1 .. count-1
        DENIED; then AUTO.MISSION and arm, TEMPORARILY_REJECTED if either is
        refused (the arm runs the preflight checks)."""
        if not self.state.mission:
            extra.append(_statustext(M.MAV_SEVERITY_CRITICAL,
                                     "Mission start denied! No valid mission"))
            return int(M.MAV_RESULT_DENIED)
        if not (math.isfinite(p[0]) and -1 <= p[0] < len(self.state.mission)):
            return int(M.MAV_RESULT_DENIED)
        first = int(p[0])
        if 0 <= first < len(self.state.mission):
            self._set_current(first)
        if self._mode(vm.Mode.MISSION, extra) != M.MAV_RESULT_ACCEPTED:
            return int(M.MAV_RESULT_TEMPORARILY_REJECTED)
        if self._px4_arm(extra, "mission start") != M.MAV_RESULT_ACCEPTED:
            return int(M.MAV_RESULT_TEMPORARILY_REJECTED)
        return int(M.MAV_RESULT_ACCEPTED)

    def _latlon(self, p: tuple[float, ...]) -> tuple[float, float]:
        """params 5/6 in degrees: COMMAND_INT's x/y are degrees x 1e7
        (MavlinkReceiver::handle_message_command_int divides by 1e7)."""
        if self._cmd_int:
            return p[4] / 1e7, p[5] / 1e7
        return p[4], p[5]

    def _altitude_amsl(self, p: tuple[float, ...], frame: int | None) -> float:
        """param7 as metres AMSL: COMMAND_LONG and COMMAND_INT frames 0/5 are AMSL;
        COMMAND_INT frames 3/6 are above home (the mock's home is at the origin's
        altitude)."""
        if frame in (M.MAV_FRAME_GLOBAL_RELATIVE_ALT, M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT):
            return p[6] + self.config.origin[2]
        return p[6]

    def _cmd_reposition(self, p: tuple[float, ...], extra: list[Any]) -> int:
        """DO_REPOSITION (192). Commander::handle_command: param2 must be exactly
        MAV_DO_REPOSITION_FLAGS_CHANGE_MODE (1), else UNSUPPORTED; then
        AUTO.LOITER, TEMPORARILY_REJECTED if that is refused. Navigator
        (navigator_main.cpp): armed, it flies to param5/6/7 (lat, lon, alt
        AMSL; NaN keeps the current value) and holds there; disarmed, only the
        mode changes. Accepted as COMMAND_LONG and COMMAND_INT (frames 0, 3, 5,
        6; others UNSUPPORTED)."""
        flags = int(p[1]) if math.isfinite(p[1]) else 0
        if flags & 1 == 0 or flags & ~1:
            return int(M.MAV_RESULT_UNSUPPORTED)
        frame = self._command_frame
        if frame is not None and frame not in (0, 3, 5, 6):
            return int(M.MAV_RESULT_UNSUPPORTED)
        result = self._mode(vm.Mode.HOLD, extra)
        if result != M.MAV_RESULT_ACCEPTED:
            return int(M.MAV_RESULT_TEMPORARILY_REJECTED)
        s = self.state
        if not s.armed or s.landed:
            return result
        lat, lon = self._latlon(p)
        x, y = s.x, s.y
        if math.isfinite(lat) and math.isfinite(lon):
            x, y = geodetic_to_local(lat, lon, self.config.origin)
        alt = s.alt
        if math.isfinite(p[6]):
            alt = max(1.0, self._altitude_amsl(p, frame) - self.config.origin[2])
        self.state = replace(s, hold_point=(x, y, alt))
        return result

    def _cmd_change_speed(self, p: tuple[float, ...], extra: list[Any]) -> int:
        """DO_CHANGE_SPEED (178) as a command: the commander leaves it to the
        navigator (Commander.cpp), which sets the cruise speed to param2 when it
        is > 0 and resets it otherwise (navigator_main.cpp), ACCEPTED."""
        speed = p[1] if math.isfinite(p[1]) and p[1] > 0 else None
        self.state = replace(self.state, speed_mps=speed)
        return int(M.MAV_RESULT_ACCEPTED)

    def _cmd_set_home(self, p: tuple[float, ...], extra: list[Any]) -> int:
        """DO_SET_HOME (179), Commander::handle_command: param1 > 0.5 uses the
        current position; otherwise param5/6/7 (lat, lon, alt) must be finite,
        else DENIED. ACCEPTED; a HOME_POSITION follows."""
        if math.isfinite(p[0]) and p[0] > 0.5:
            home = (self.state.x, self.state.y)
        else:
            lat, lon = self._latlon(p)
            if not (math.isfinite(lat) and math.isfinite(lon) and math.isfinite(p[6])):
                return int(M.MAV_RESULT_DENIED)
            home = geodetic_to_local(lat, lon, self.config.origin)
        self.state = replace(self.state, home=home)
        return int(M.MAV_RESULT_ACCEPTED)

    def _cmd_get_interval(self, p: tuple[float, ...], extra: list[Any]) -> int:
        """GET_MESSAGE_INTERVAL (510), MavlinkReceiver::get_message_interval:
        ACCEPTED and MESSAGE_INTERVAL(id, interval in us of the running stream,
        0 when it does not stream)."""
        msg_id = _lround(p[0]) or 0
        iv = self.intervals.get(msg_id, 0.0)
        extra.append(M.MAVLink_message_interval_message(msg_id, round(iv * 1e6)))
        return int(M.MAV_RESULT_ACCEPTED)

    def _cmd_set_current(self, p: tuple[float, ...], extra: list[Any]) -> int:
        seq = int(p[0]) if math.isfinite(p[0]) else -1
        if seq == -1:
            seq = self.state.current  # -1: keep the item (param2 may reset)
        if not 0 <= seq < len(self.state.mission):
            return int(M.MAV_RESULT_DENIED)
        self._set_current(seq, reset_jumps=math.isfinite(p[1]) and p[1] > 0.5)  # PX4's param2
        extra.append(self._mission_current())
        return int(M.MAV_RESULT_ACCEPTED)

    def _cmd_inject(self, p: tuple[float, ...], extra: list[Any]) -> int:
        unit, ftype = int(p[0]), int(p[1])
        if unit == FAILURE_UNIT_MAVLINK and ftype == FAILURE_OFF:
            # The ACK still goes out (encoded before the link drops) so the sender knows.
            extra.append(_GoSilent())
            return int(M.MAV_RESULT_ACCEPTED)
        if unit not in (FAILURE_UNIT_BATTERY, FAILURE_UNIT_MOTOR):
            return int(M.MAV_RESULT_UNSUPPORTED)
        cause = vm.FaultCause.BATTERY if unit == FAILURE_UNIT_BATTERY else vm.FaultCause.MOTOR
        if ftype == FAILURE_OK:
            self.state = vm.clear_fault(self.state)
            return int(M.MAV_RESULT_ACCEPTED)
        if ftype == FAILURE_OFF:
            hb = not (math.isfinite(p[5]) and p[5] == 1)  # param6 = 1: dead, heartbeat stops
            if not hb:
                extra.append(_GoSilent())  # after the ACK, as for link loss
            self.state = vm.apply_fault(self.state, no_fly=True, level=3, cause=cause,
                                        heartbeat=hb)
            return int(M.MAV_RESULT_ACCEPTED)
        af = (unit, ftype) in ((FAILURE_UNIT_BATTERY, FAILURE_WRONG),
                               (FAILURE_UNIT_MOTOR, FAILURE_SLOW))
        if not af:
            return int(M.MAV_RESULT_UNSUPPORTED)
        level = int(p[3]) if math.isfinite(p[3]) and p[3] >= 1 else 2
        if not 1 <= level <= 3:
            return int(M.MAV_RESULT_DENIED)
        if math.isfinite(p[4]) and p[4] > 0:
            rng = float(p[4])
        else:
            rng = AF_RANGE_FRACTION[level] * self.state.remaining_range_m
        self.state = vm.apply_fault(self.state, no_fly=False, level=level, cause=cause, range_m=rng)
        return int(M.MAV_RESULT_ACCEPTED)

    def _request(self, msg_id: int, extra: list[Any]) -> int:
        """The message and ACCEPTED; UNSUPPORTED for one the vehicle cannot send
        (each personality maps that to its own result)."""
        m = self._stream_message(msg_id, self._last_step)
        if m is None:
            return int(M.MAV_RESULT_UNSUPPORTED)
        extra.append(m)
        return int(M.MAV_RESULT_ACCEPTED)

    def _px4_request(self, msg_id: int, extra: list[Any]) -> int:
        """MavlinkReceiver::handle_request_message_command (REQUEST_MESSAGE and the
        legacy requests 410, 519, 520): the message, ACCEPTED; one the vehicle
        cannot send: DENIED."""
        r = self._request(msg_id, extra)
        return int(M.MAV_RESULT_DENIED) if r == M.MAV_RESULT_UNSUPPORTED else r

    def _cmd_request_message(self, p: tuple[float, ...], extra: list[Any]) -> int:
        return self._px4_request(_lround(p[0]) or 0, extra)

    def _cmd_px4_interval(self, p: tuple[float, ...], extra: list[Any]) -> int:
        """SET_MESSAGE_INTERVAL (511), MavlinkReceiver::set_message_interval:
        HEARTBEAT or a message with no stream FAILED; -1 stops, 0 restores the
        default."""
        if int(p[0]) == M.MAVLINK_MSG_ID_HEARTBEAT:
            return int(M.MAV_RESULT_FAILED)
        r = self._cmd_interval(p, extra)
        return int(M.MAV_RESULT_FAILED) if r == M.MAV_RESULT_UNSUPPORTED else r

    def _cmd_interval(self, p: tuple[float, ...], extra: list[Any]) -> int:
        msg_id, us = int(p[0]), p[1]
        if msg_id not in self.intervals:
            return int(M.MAV_RESULT_UNSUPPORTED)
        if us < 0:
            iv = 0.0
        elif us == 0:
            iv = DEFAULT_INTERVALS[msg_id]
        else:
            iv = max(us / 1e6, 0.01)
        self.intervals[msg_id] = iv
        if iv > 0:
            self._due[msg_id] = self._last_step
        else:
            self._due.pop(msg_id, None)
        return int(M.MAV_RESULT_ACCEPTED)


def _param_name(raw: Any) -> str:
    text = raw.decode("ascii", "replace") if isinstance(raw, bytes) else str(raw)
    return text.split("\x00", 1)[0]


class _Codec(mavlink.MAVLink):  # type: ignore[misc]
    """pymavlink's codec with the signature checked before the replay timestamp.

    pymavlink records a stream's timestamp before it compares the signature, so
    one forged frame with a far-future timestamp would make every genuine frame
    of that stream look like a replay. Checking the signature first closes that.
    """

    def check_signature(self, msgbuf: bytearray, srcSystem: int, srcComponent: int) -> bool:
        key = self.signing.secret_key
        h = hashlib.sha256()
        h.update(key)
        h.update(msgbuf[:-6])
        if h.digest()[:6] != bytes(msgbuf[-6:]):
            return False
        return bool(super().check_signature(msgbuf, srcSystem, srcComponent))


def _lround(v: float) -> int | None:
    """C's lroundf (half away from zero); None for NaN or infinity."""
    if not math.isfinite(v):
        return None
    return int(math.copysign(math.floor(abs(v) + 0.5), v))


def _statustext(severity: int, text: str) -> Any:
    return M.MAVLink_statustext_message(severity, text.encode()[:50])


class ProtocolVersionMessage(mavlink.MAVLink_message):  # type: ignore[misc]
    """PROTOCOL_VERSION (#300), missing from pymavlink's `common`: version,
    min_version, max_version (uint16), spec_version_hash, library_version_hash
    (uint8[8]); CRC extra 217. Register it in a decoder with
    `mavlink.mavlink_map[300] = ProtocolVersionMessage` to read it."""

    id = PROTOCOL_VERSION_ID
    msgname = "PROTOCOL_VERSION"
    fieldnames: ClassVar[list[str]] = ["version", "min_version", "max_version",
                                       "spec_version_hash", "library_version_hash"]
    ordered_fieldnames: ClassVar[list[str]] = fieldnames
    fieldtypes: ClassVar[list[str]] = ["uint16_t", "uint16_t", "uint16_t", "uint8_t", "uint8_t"]
    fielddisplays_by_name: ClassVar[dict[str, str]] = {}
    fieldenums_by_name: ClassVar[dict[str, str]] = {}
    fieldunits_by_name: ClassVar[dict[str, str]] = {}
    native_format = bytearray(b"<HHHBB")
    orders: ClassVar[list[int]] = [0, 1, 2, 3, 4]
    lengths: ClassVar[list[int]] = [1, 1, 1, 8, 8]
    array_lengths: ClassVar[list[int]] = [0, 0, 0, 8, 8]
    crc_extra = 217
    unpacker = struct.Struct("<HHH8B8B")
    instance_field = None
    instance_offset = -1

    def __init__(self, version: int, min_version: int, max_version: int,
                 spec_version_hash: bytes, library_version_hash: bytes) -> None:
        mavlink.MAVLink_message.__init__(self, PROTOCOL_VERSION_ID, "PROTOCOL_VERSION")
        self._fieldnames = self.fieldnames
        self._instance_field = None
        self._instance_offset = -1
        self.version = version
        self.min_version = min_version
        self.max_version = max_version
        self.spec_version_hash = spec_version_hash
        self.library_version_hash = library_version_hash

    def pack(self, mav: Any, force_mavlink1: bool = False) -> bytes:
        payload = self.unpacker.pack(
            self.version, self.min_version, self.max_version, *bytes(self.spec_version_hash),
            *bytes(self.library_version_hash))
        return bytes(self._pack(mav, self.crc_extra, payload, force_mavlink1=force_mavlink1))


class _GoSilent:
    """Marker in an output list: encode what precedes, then drop the link."""


def _allow_unsigned(mav: Any, msg_id: int) -> bool:
    return msg_id in UNSIGNED_OK


def _autopilot_version(sysid: int) -> Any:
    caps = (M.MAV_PROTOCOL_CAPABILITY_MISSION_INT | M.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
            | M.MAV_PROTOCOL_CAPABILITY_MAVLINK2 | M.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE)
    return M.MAVLink_autopilot_version_message(
        caps, 0x010E0000, 0, 0, 0, [0] * 8, [0] * 8, [0] * 8, 0, 0, 1000 + sysid, [0] * 18,
    )



VehicleCore._reply_first = REPLY_FIRST
