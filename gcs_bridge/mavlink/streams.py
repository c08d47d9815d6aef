"""The telemetry streams a bridge reads: asked for, checked to arrive, the unread ones stopped.

`Streams` is a core in the shape of `gcs_bridge.sansio`. Once the link is up
and the autopilot known (`start(ardupilot, now)`), it asks for every message
the bridge reads (`StreamConfig.rates_hz`) with SET_MESSAGE_INTERVAL, the
interval in the vehicle's own time (a sped-up SITL then streams faster on
the wall clock, as it simulates faster). It does not wait for the ACKs:
what counts is that the messages come. Every `check_s` it looks at each
one; a message not heard for `stale_periods` of its periods (at least
`check_s`) is asked for again, on ArduPilot also with REQUEST_DATA_STREAM
for the group that carries it (ArduPilot honours both; PX4 ignores the
latter), and HOME_POSITION with REQUEST_MESSAGE. After `warn_after` asks in
vain it says so once, naming the message (`StreamMissing`), and keeps
asking. HEARTBEAT comes anyway and STATUSTEXT whenever there is one.

Messages the bridge does not read that arrive faster than `unused_max_hz`
(on the wall clock, over one check period) are asked off once each
(SET_MESSAGE_INTERVAL -1): PX4's API link sends ATTITUDE at 100 Hz,
HIGHRES_IMU and ATTITUDE_QUATERNION at 50, LOCAL_POSITION_NED and ODOMETRY
at 30, about 400 messages a second, and pymavlink's parsing of each one is
most of a bridge's CPU. Both autopilots keep these settings per link, so
another ground station on another link keeps its own streams.

A vehicle that reboots forgets what it was asked; `start` again asks
everything afresh.
"""

from __future__ import annotations

import logging
import math
from collections import Counter
from collections.abc import Mapping
from dataclasses import dataclass, field
from types import MappingProxyType
from typing import TYPE_CHECKING

from gcs_bridge.mavlink.codec import MavMessage, mavlink2, msg

if TYPE_CHECKING:
    from gcs_bridge.sansio import Core

log = logging.getLogger(__name__)

M = mavlink2
# What the bridge reads, and how often it asks for it (Hz of the vehicle's
# time). MISSION_CURRENT at 2 Hz: a mission written by another ground
# station shows in its count within a second.
DEFAULT_RATES: Mapping[int, float] = MappingProxyType({
    M.MAVLINK_MSG_ID_SYS_STATUS: 2.0,
    M.MAVLINK_MSG_ID_BATTERY_STATUS: 2.0,
    M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: 5.0,
    M.MAVLINK_MSG_ID_GPS_RAW_INT: 1.0,
    M.MAVLINK_MSG_ID_MISSION_CURRENT: 2.0,
    M.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: 2.0,
    M.MAVLINK_MSG_ID_HOME_POSITION: 0.5,
})
# Read when they come, never streamed: events and the protocols' answers.
EVENTS: frozenset[int] = frozenset({
    M.MAVLINK_MSG_ID_HEARTBEAT, M.MAVLINK_MSG_ID_STATUSTEXT, M.MAVLINK_MSG_ID_COMMAND_ACK,
    M.MAVLINK_MSG_ID_MISSION_ITEM_REACHED, M.MAVLINK_MSG_ID_GPS_GLOBAL_ORIGIN,
    M.MAVLINK_MSG_ID_MISSION_COUNT, M.MAVLINK_MSG_ID_MISSION_ITEM_INT,
    M.MAVLINK_MSG_ID_MISSION_ITEM, M.MAVLINK_MSG_ID_MISSION_REQUEST_INT,
    M.MAVLINK_MSG_ID_MISSION_REQUEST, M.MAVLINK_MSG_ID_MISSION_ACK,
    M.MAVLINK_MSG_ID_PARAM_VALUE,  # another ground station's parameter reads, routed to us
})
# ArduPilot's stream groups (`GCS_MAVLink/GCS_Common.cpp`, `ap_message` lists
# per `MAV_DATA_STREAM` in each vehicle's `GCS_Mavlink.cpp`).
AP_GROUPS: Mapping[int, int] = MappingProxyType({
    M.MAVLINK_MSG_ID_SYS_STATUS: M.MAV_DATA_STREAM_EXTENDED_STATUS,
    M.MAVLINK_MSG_ID_GPS_RAW_INT: M.MAV_DATA_STREAM_EXTENDED_STATUS,
    M.MAVLINK_MSG_ID_MISSION_CURRENT: M.MAV_DATA_STREAM_EXTENDED_STATUS,
    M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: M.MAV_DATA_STREAM_POSITION,
    M.MAVLINK_MSG_ID_BATTERY_STATUS: M.MAV_DATA_STREAM_EXTRA3,
    M.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: M.MAV_DATA_STREAM_EXTRA3,
})
# Sent on request rather than streamed by some autopilots.
REQUESTED: frozenset[int] = frozenset({M.MAVLINK_MSG_ID_HOME_POSITION})
NAMES: Mapping[int, str] = MappingProxyType(
    {getattr(M, n): n[len("MAVLINK_MSG_ID_"):] for n in dir(M) if n.startswith("MAVLINK_MSG_ID_")}
)


def name_of(msg_id: int) -> str:
    return NAMES.get(msg_id, str(msg_id))


@dataclass(frozen=True)
class StreamConfig:
    """Which messages to ask for and how the bridge checks them (see the module docstring)."""

    rates_hz: Mapping[int, float] = field(default_factory=lambda: DEFAULT_RATES)
    check_s: float = 2.0  # how often arrivals are checked (host time)
    stale_periods: float = 4.0  # a message missing this many of its periods is asked again
    warn_after: int = 3  # asks in vain before the one warning
    unused_max_hz: float = 2.0  # unread messages faster than this are turned off

    def __post_init__(self) -> None:
        if not self.check_s > 0 or not self.stale_periods > 0:
            raise ValueError("check_s and stale_periods must be > 0")
        if any(not r > 0 for r in self.rates_hz.values()):
            raise ValueError("every stream rate must be > 0 Hz")


@dataclass(frozen=True)
class StreamMissing:
    """`message` has not come although it was asked for `asks` times."""

    at: float
    message: str
    asks: int


def interval(msg_id: int, rate_hz: float, target: tuple[int, int]) -> MavMessage:
    """SET_MESSAGE_INTERVAL: `rate_hz` > 0 asks for it, anything else turns it off."""
    us = 1e6 / rate_hz if rate_hz > 0 else -1.0
    return msg("COMMAND_LONG", target_system=target[0], target_component=target[1],
               command=M.MAV_CMD_SET_MESSAGE_INTERVAL, param1=float(msg_id), param2=us)


class Streams:
    """Asks for the streams the bridge reads and stops the ones it does not."""

    def __init__(self, target_system: int, target_component: int = 1,
                 config: StreamConfig | None = None) -> None:
        self.target = (target_system, target_component)
        self.config = config or StreamConfig()
        self._ardupilot = False
        self._started: float | None = None
        self._next: float | None = None
        self._last: dict[int, float] = {}  # wanted message -> last heard (host time)
        self._asks: Counter[int] = Counter()  # asks since it was last heard
        self._warned: set[int] = set()
        self._counts: Counter[int] = Counter()  # arrivals since the last check
        self._stopped: set[int] = set()
        self._out: list[MavMessage | StreamMissing] = []

    @property
    def started(self) -> bool:
        return self._started is not None

    @property
    def heard(self) -> frozenset[str]:
        """The wanted messages heard since the streams were asked for."""
        return frozenset(name_of(k) for k in self._last)

    @property
    def stopped(self) -> frozenset[str]:
        """The unread messages asked off."""
        return frozenset(name_of(k) for k in self._stopped)

    def start(self, ardupilot: bool, now: float) -> None:
        """Ask for every wanted stream, now and afresh (after a reboot too)."""
        self._ardupilot = ardupilot
        self._started = now
        self._asks.clear()
        self._warned.clear()
        self._stopped.clear()
        self._counts.clear()
        self._last.clear()
        for msg_id, rate in self.config.rates_hz.items():
            self._ask(msg_id, rate, fallback=False)
        self._next = now + self.config.check_s

    def receive_message(self, m: MavMessage, now: float) -> None:
        if m.get_srcSystem() != self.target[0] or m.get_srcComponent() != self.target[1]:
            return
        msg_id = m.get_msgId()
        if msg_id in self.config.rates_hz:
            self._last[msg_id] = now
            self._asks.pop(msg_id, None)
        self._counts[msg_id] += 1

    def get_timer(self) -> float | None:
        return self._next

    def handle_timer(self, now: float) -> None:
        if self._next is None or now < self._next or self._started is None:
            return
        span = now - self._next + self.config.check_s
        self._next = now + self.config.check_s
        if not self._counts:
            # Nothing at all came from the vehicle: its link is down (the
            # watchdog tells it), not its streams; asking into it only
            # warns of every stream.
            return
        for msg_id, rate in self.config.rates_hz.items():
            heard = self._last.get(msg_id, self._started)
            if now - heard < max(self.config.check_s, self.config.stale_periods / rate):
                continue
            self._ask(msg_id, rate, fallback=True)
            if self._asks[msg_id] >= self.config.warn_after and msg_id not in self._warned:
                self._warned.add(msg_id)
                log.warning("sys %d: no %s although asked %d times", self.target[0],
                            name_of(msg_id), self._asks[msg_id])
                self._out.append(StreamMissing(at=now, message=name_of(msg_id),
                                               asks=self._asks[msg_id]))
        self._stop_unused(span)
        self._counts.clear()

    def drain(self) -> list[MavMessage | StreamMissing]:
        out, self._out = self._out, []
        return out

    def _ask(self, msg_id: int, rate: float, *, fallback: bool) -> None:
        self._asks[msg_id] += 1
        self._out.append(interval(msg_id, rate, self.target))
        if not fallback:
            return
        if self._ardupilot and msg_id in AP_GROUPS:
            self._out.append(msg(
                "REQUEST_DATA_STREAM", target_system=self.target[0],
                target_component=self.target[1], req_stream_id=AP_GROUPS[msg_id],
                req_message_rate=max(1, math.ceil(rate)), start_stop=1))
        if msg_id in REQUESTED:
            self._out.append(msg(
                "COMMAND_LONG", target_system=self.target[0], target_component=self.target[1],
                command=M.MAV_CMD_REQUEST_MESSAGE, param1=float(msg_id)))

    def _stop_unused(self, span_s: float) -> None:
        for msg_id, n in self._counts.items():
            if (msg_id in self.config.rates_hz or msg_id in EVENTS or msg_id in self._stopped
                    or n / span_s <= self.config.unused_max_hz):
                continue
            self._stopped.add(msg_id)
            log.info("sys %d: %s comes at %.0f Hz and is not read: asked off",
                     self.target[0], name_of(msg_id), n / span_s)
            self._out.append(interval(msg_id, 0.0, self.target))


if TYPE_CHECKING:
    _: type[Core[MavMessage | StreamMissing]] = Streams
