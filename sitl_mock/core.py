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
phase-aligned so one wake-up serves them all. MISSION_ITEM_REACHED is sent on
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
INJECT_FAILURE 420, REQUEST_MESSAGE 512, SET_MESSAGE_INTERVAL 511,
REQUEST_AUTOPILOT_CAPABILITIES 520; anything else MAV_RESULT_UNSUPPORTED
(REQUEST_PROTOCOL_VERSION too: pymavlink's `common` lacks PROTOCOL_VERSION, and
a MAVLink 2 frame already tells the peer the version).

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
from typing import Any, Literal, cast, get_args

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
        self._received = 0
        self._sent = 0
        self._garbage = 0
        self._rejected = 0

    # -- public inputs --------------------------------------------------------------

    def receive(self, data: bytes, now: float) -> list[bytes]:
        if self.silent or self._dead:
            return []
        out: list[Any] = []
        self._advance(now, out)
        if self.silent or self._dead:  # a scheduled fault just struck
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
                self._due[msg_id] = (math.floor(now / iv + 1e-9) + 1) * iv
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

    # -- personality hooks (PX4 here; sitl_mock.ardupilot overrides them) --------------

    def _make_mission_server(self) -> MissionStore:
        return MissionServer(position_check=self._position_check)

    def _heartbeat(self) -> Any:
        return tm.heartbeat(self.state)

    def _mission_current(self) -> Any:
        return tm.mission_current(self.state, self._started)

    def _autopilot_version(self) -> Any:
        return _autopilot_version(self.sysid)

    def _on_other_message(self, msg: Any, now: float) -> list[Any]:
        """A message no handler took (HEARTBEAT of the GCS, ...): PX4 says nothing."""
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
            return self._on_command(msg, msg.command, params, now)
        if kind == "COMMAND_INT":
            params = (msg.param1, msg.param2, msg.param3, msg.param4, float(msg.x),
                      float(msg.y), msg.z)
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

    def _on_param(self, msg: Any) -> list[Any]:
        names = list(PARAMS)
        kind = msg.get_type()
        if kind == "PARAM_REQUEST_LIST":
            return [self._param_value(i) for i in range(len(names))]
        pid = _param_name(msg.param_id)
        if kind == "PARAM_REQUEST_READ":
            idx = msg.param_index if msg.param_index >= 0 else (
                names.index(pid) if pid in names else -1)
            return [self._param_value(idx)] if 0 <= idx < len(names) else []  # PX4: silence
        if pid not in names:
            return []
        attr = PARAMS[pid][0]
        if attr is None or not math.isfinite(msg.param_value) or msg.param_value <= 0:
            return [self._param_value(names.index(pid))]  # refused: echo the current value
        self.params = replace(self.params, **{attr: float(msg.param_value)})
        return [self._param_value(names.index(pid))]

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
        return [ack, *extra]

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
            M.MAV_CMD_NAV_RETURN_TO_LAUNCH: lambda p, e: self._mode(vm.Mode.RTL),
            M.MAV_CMD_NAV_LAND: lambda p, e: self._mode(vm.Mode.LAND),
            M.MAV_CMD_INJECT_FAILURE: self._cmd_inject,
            M.MAV_CMD_REQUEST_MESSAGE: self._cmd_request_message,
            M.MAV_CMD_SET_MESSAGE_INTERVAL: self._cmd_interval,
            M.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES: lambda p, e: self._request(148, e),
        }

    def _no_fly(self) -> bool:
        f = self.state.fault
        return f is not None and f.no_fly

    def _cmd_arm(self, p: tuple[float, ...], extra: list[Any]) -> int:
        if p[0] >= 0.5:
            if self._no_fly():
                return int(M.MAV_RESULT_DENIED)
            if not self.state.armed:
                self.state = vm.arm(self.state)
            return int(M.MAV_RESULT_ACCEPTED)
        if not self.state.landed and int(p[1]) != 21196:  # 21196: PX4's forced disarm
            return int(M.MAV_RESULT_DENIED)
        self.state = vm.disarm(self.state)
        return int(M.MAV_RESULT_ACCEPTED)

    def _cmd_takeoff(self, p: tuple[float, ...], extra: list[Any]) -> int:
        if not self.state.armed or self._no_fly():
            return int(M.MAV_RESULT_DENIED)
        alt = self.params.takeoff_alt_m
        if math.isfinite(p[6]) and p[6] - self.config.origin[2] >= 1.0:
            alt = p[6] - self.config.origin[2]  # PX4: param7 is AMSL
        self.state = vm.takeoff(self.state, alt)
        return int(M.MAV_RESULT_ACCEPTED)

    def _mode(self, mode: vm.Mode) -> int:
        if mode is vm.Mode.MISSION and not self.state.mission:
            return int(M.MAV_RESULT_DENIED)
        if self._no_fly() and mode is not vm.Mode.LAND:
            return int(M.MAV_RESULT_DENIED)
        if mode is vm.Mode.MISSION:
            self._started = True
        self.state = vm.set_mode(self.state, mode)
        return int(M.MAV_RESULT_ACCEPTED)

    def _cmd_set_mode(self, p: tuple[float, ...], extra: list[Any]) -> int:
        base = int(p[0])
        if base & M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
            main, sub = int(p[1]), int(p[2])
            if main != tm.PX4_MAIN_AUTO or sub not in tm.SUB_TO_MODE:
                return int(M.MAV_RESULT_UNSUPPORTED)  # manual/offboard modes are not modelled
            mode = tm.SUB_TO_MODE[sub]
            if mode is vm.Mode.READY:
                mode = vm.Mode.HOLD
            return self._mode(mode)
        if base & M.MAV_MODE_FLAG_AUTO_ENABLED:
            return self._mode(vm.Mode.MISSION)
        return int(M.MAV_RESULT_UNSUPPORTED)

    def _cmd_mission_start(self, p: tuple[float, ...], extra: list[Any]) -> int:
        if not self.state.mission:
            return int(M.MAV_RESULT_DENIED)
        first = int(p[0]) if math.isfinite(p[0]) else 0
        if 0 <= first < len(self.state.mission):
            self._set_current(first)
        return self._mode(vm.Mode.MISSION)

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
        m = self._stream_message(msg_id, self._last_step)
        if m is None:
            return int(M.MAV_RESULT_UNSUPPORTED)
        extra.append(m)
        return int(M.MAV_RESULT_ACCEPTED)

    def _cmd_request_message(self, p: tuple[float, ...], extra: list[Any]) -> int:
        return self._request(int(p[0]), extra)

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

