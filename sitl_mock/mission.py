"""Vehicle side of the MAVLink mission protocol, sans-IO.

`MissionServer.handle(msg, now)` takes a decoded pymavlink message and returns
a `MissionOutput` (messages to send, and the new mission when one has just been
committed); `handle_timer(now)` drives the per-item retry of an upload;
`next_timer()` says when to call it. No sockets, no clocks.

Behaviour (MAVLink mission protocol, with PX4's timeouts):

- Upload: MISSION_COUNT -> MISSION_REQUEST_INT(0..n-1), each answered by
  MISSION_ITEM_INT, then MISSION_ACK(ACCEPTED). A request is re-sent after
  `item_timeout_s` (250 ms, as PX4), at most `retries` times; then the upload is
  cancelled (MISSION_ACK OPERATION_CANCELLED). The committed mission is kept
  until the new one is complete; any error ACK leaves it unchanged.
- Duplicated items (seq below the expected one) are ignored and the expected
  item re-requested; items ahead of the expected one (a lost item) are dropped
  and the expected one re-requested; an item with seq >= count is
  INVALID_SEQUENCE and cancels. A repeat of the last item after the ACK (the
  ACK was lost) is answered with the ACK again.
- A MISSION_COUNT from the uploading partner restarts the upload; one from any
  other partner during an upload gets DENIED (one transfer at a time).
- Item checks: frame GLOBAL_INT (5) or GLOBAL_RELATIVE_ALT_INT (6), and
  MISSION (2) for NAV_RETURN_TO_LAUNCH, else UNSUPPORTED_FRAME; commands
  NAV_WAYPOINT 16, NAV_RETURN_TO_LAUNCH 20, NAV_LAND 21, NAV_TAKEOFF 22, else
  UNSUPPORTED; latitude outside +-90 deg is INVALID_PARAM5_X, longitude outside
  +-180 deg INVALID_PARAM6_Y, a non-finite altitude INVALID_PARAM7; an optional
  `position_check` hook (distance from home) may reject more. More than
  `max_items` is NO_SPACE.
- mission_type: MISSION (0) is stored. FENCE (1) and RALLY (2) are not
  supported: clearing them or uploading 0 items is ACCEPTED, downloading them
  gives 0 items, uploading items is UNSUPPORTED. Other types are UNSUPPORTED.
- Download: MISSION_REQUEST_LIST -> MISSION_COUNT; MISSION_REQUEST_INT and the
  legacy MISSION_REQUEST are both answered with MISSION_ITEM_INT (the spec's
  rule; PX4 answers MISSION_ITEM to the latter). Download is stateless, so a
  lost request is simply asked again by the ground station; a seq beyond the
  mission is answered with MISSION_ACK INVALID_SEQUENCE.
- MISSION_CLEAR_ALL (type MISSION or ALL) commits an empty mission.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Callable
from dataclasses import dataclass
from enum import Enum
from typing import Any

from pymavlink.dialects.v20 import common as mavlink

logger = logging.getLogger(__name__)

MAV_MISSION_TYPE_MISSION = 0
MAV_MISSION_TYPE_FENCE = 1
MAV_MISSION_TYPE_RALLY = 2
MAV_MISSION_TYPE_ALL = 255

SUPPORTED_COMMANDS = frozenset({16, 20, 21, 22})
POSITIONAL_COMMANDS = frozenset({16, 21, 22})
GLOBAL_INT_FRAMES = frozenset(
    {mavlink.MAV_FRAME_GLOBAL_INT, mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT}
)
# Legacy float frames of MISSION_ITEM mapped to their _INT twins.
_FLOAT_TO_INT_FRAME = {
    mavlink.MAV_FRAME_GLOBAL: mavlink.MAV_FRAME_GLOBAL_INT,
    mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT: mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
}


@dataclass(frozen=True)
class MissionItem:
    """One stored item, exactly the fields of MISSION_ITEM_INT."""

    seq: int
    frame: int
    command: int
    param1: float = 0.0
    param2: float = 0.0
    param3: float = 0.0
    param4: float = 0.0
    x: int = 0  # latitude * 1e7
    y: int = 0  # longitude * 1e7
    z: float = 0.0
    autocontinue: int = 1
    mission_type: int = MAV_MISSION_TYPE_MISSION

    @classmethod
    def from_msg(cls, msg: Any) -> MissionItem:
        if msg.get_type() == "MISSION_ITEM":
            frame = _FLOAT_TO_INT_FRAME.get(msg.frame, msg.frame)
            x, y = round(msg.x * 1e7), round(msg.y * 1e7)
        else:
            frame, x, y = msg.frame, msg.x, msg.y
        return cls(
            seq=msg.seq, frame=frame, command=msg.command, param1=msg.param1,
            param2=msg.param2, param3=msg.param3, param4=msg.param4, x=x, y=y, z=msg.z,
            autocontinue=msg.autocontinue, mission_type=msg.mission_type,
        )

    def to_msg(self, target_system: int, target_component: int, current: bool) -> Any:
        return mavlink.MAVLink_mission_item_int_message(
            target_system, target_component, self.seq, self.frame, self.command,
            1 if current else 0, self.autocontinue, self.param1, self.param2, self.param3,
            self.param4, self.x, self.y, self.z, self.mission_type,
        )


PositionCheck = Callable[[MissionItem], int | None]  # returns a MAV_MISSION_RESULT or None


def check_item(item: MissionItem) -> int | None:
    """The MAV_MISSION_RESULT that rejects `item`, or None when it is acceptable."""
    if item.command not in SUPPORTED_COMMANDS:
        return int(mavlink.MAV_MISSION_UNSUPPORTED)
    if item.command == 20:
        ok_frames = GLOBAL_INT_FRAMES | {mavlink.MAV_FRAME_MISSION}
        return None if item.frame in ok_frames else int(mavlink.MAV_MISSION_UNSUPPORTED_FRAME)
    if item.frame not in GLOBAL_INT_FRAMES:
        return int(mavlink.MAV_MISSION_UNSUPPORTED_FRAME)
    if not -900_000_000 <= item.x <= 900_000_000:
        return int(mavlink.MAV_MISSION_INVALID_PARAM5_X)
    if not -1_800_000_000 <= item.y <= 1_800_000_000:
        return int(mavlink.MAV_MISSION_INVALID_PARAM6_Y)
    if not math.isfinite(item.z):
        return int(mavlink.MAV_MISSION_INVALID_PARAM7)
    return None


class _State(Enum):
    IDLE = "idle"
    RECEIVING = "receiving"


@dataclass(frozen=True)
class MissionOutput:
    send: tuple[Any, ...] = ()
    committed: tuple[MissionItem, ...] | None = None  # set when a new mission is now in force


@dataclass(frozen=True)
class MissionStats:
    uploads_ok: int
    uploads_failed: int
    requests_resent: int


class MissionServer:
    """The vehicle's mission store and its transfer state machine."""

    def __init__(
        self,
        *,
        max_items: int = 500,
        item_timeout_s: float = 0.25,
        retries: int = 5,
        position_check: PositionCheck | None = None,
    ) -> None:
        self.max_items = max_items
        self.item_timeout_s = item_timeout_s
        self.retries = retries
        self.position_check = position_check
        self.items: tuple[MissionItem, ...] = ()
        self.current = 0  # reported in downloaded items' `current` flag
        self._state = _State.IDLE
        self._partner = (0, 0)
        self._count = 0
        self._expected = 0
        self._received: list[MissionItem] = []
        self._deadline: float | None = None
        self._tries = 0
        self._last_done: tuple[tuple[int, int], int] | None = None  # partner, count
        self._ok = 0
        self._failed = 0
        self._resent = 0

    # -- queries ---------------------------------------------------------

    @property
    def receiving(self) -> bool:
        return self._state is _State.RECEIVING

    @property
    def stats(self) -> MissionStats:
        return MissionStats(self._ok, self._failed, self._resent)

    def next_timer(self) -> float | None:
        return self._deadline

    # -- inputs -----------------------------------------------------------

    def handle(self, msg: Any, now: float) -> MissionOutput:
        kind = msg.get_type()
        src = (msg.get_srcSystem(), msg.get_srcComponent())
        if kind == "MISSION_COUNT":
            return self._on_count(msg, src, now)
        if kind in ("MISSION_ITEM_INT", "MISSION_ITEM"):
            return self._on_item(msg, src, now)
        if kind == "MISSION_REQUEST_LIST":
            n = len(self.items) if msg.mission_type == MAV_MISSION_TYPE_MISSION else 0
            if msg.mission_type not in (0, 1, 2):
                return self._ack(src, int(mavlink.MAV_MISSION_UNSUPPORTED), msg.mission_type)
            return MissionOutput(send=(
                mavlink.MAVLink_mission_count_message(src[0], src[1], n, msg.mission_type),
            ))
        if kind in ("MISSION_REQUEST_INT", "MISSION_REQUEST"):
            return self._on_request(msg, src)
        if kind == "MISSION_CLEAR_ALL":
            return self._on_clear(msg, src)
        return MissionOutput()  # MISSION_ACK after a download, or not ours

    def handle_timer(self, now: float) -> MissionOutput:
        if self._deadline is None or now < self._deadline:
            return MissionOutput()
        if self._tries >= self.retries:
            logger.info("upload from %s timed out at item %d", self._partner, self._expected)
            return self._fail(int(mavlink.MAV_MISSION_OPERATION_CANCELLED))
        self._tries += 1
        self._resent += 1
        return self._request(now)

    # -- upload -------------------------------------------------------------

    def _on_count(self, msg: Any, src: tuple[int, int], now: float) -> MissionOutput:
        mtype = msg.mission_type
        if self.receiving and src != self._partner:
            return self._ack(src, int(mavlink.MAV_MISSION_DENIED), mtype)
        if mtype in (MAV_MISSION_TYPE_FENCE, MAV_MISSION_TYPE_RALLY) and msg.count == 0:
            return self._ack(src, int(mavlink.MAV_MISSION_ACCEPTED), mtype)
        if mtype != MAV_MISSION_TYPE_MISSION:
            return self._ack(src, int(mavlink.MAV_MISSION_UNSUPPORTED), mtype)
        self._state = _State.IDLE
        self._deadline = None
        if msg.count > self.max_items:
            self._failed += 1
            return self._ack(src, int(mavlink.MAV_MISSION_NO_SPACE), mtype)
        if msg.count == 0:
            return self._commit((), src)
        self._state = _State.RECEIVING
        self._partner = src
        self._count = msg.count
        self._expected = 0
        self._received = []
        self._tries = 0
        self._last_done = None
        return self._request(now)

    def _on_item(self, msg: Any, src: tuple[int, int], now: float) -> MissionOutput:
        if msg.mission_type != MAV_MISSION_TYPE_MISSION:
            return MissionOutput()
        if not self.receiving:
            done = self._last_done
            if done is not None and done[0] == src and msg.seq == done[1] - 1:
                return self._ack(src, int(mavlink.MAV_MISSION_ACCEPTED), 0)  # our ACK was lost
            return MissionOutput()
        if src != self._partner:
            return MissionOutput()
        if msg.seq >= self._count:
            logger.info("item %d beyond count %d", msg.seq, self._count)
            return self._fail(int(mavlink.MAV_MISSION_INVALID_SEQUENCE))
        if msg.seq != self._expected:
            # Duplicate or ahead of a lost item: ask for the one we need now.
            self._tries = 0
            return self._request(now)
        item = MissionItem.from_msg(msg)
        err = check_item(item)
        if err is None and self.position_check is not None and item.command in POSITIONAL_COMMANDS:
            err = self.position_check(item)
        if err is not None:
            logger.info("item %d rejected with MAV_MISSION_RESULT %d", msg.seq, err)
            return self._fail(err)
        self._received.append(item)
        self._expected += 1
        self._tries = 0
        if self._expected < self._count:
            return self._request(now)
        self._state = _State.IDLE
        self._deadline = None
        self._last_done = (src, self._count)
        return self._commit(tuple(self._received), src)

    def _request(self, now: float) -> MissionOutput:
        self._deadline = now + self.item_timeout_s
        p = self._partner
        return MissionOutput(send=(
            mavlink.MAVLink_mission_request_int_message(p[0], p[1], self._expected, 0),
        ))

    def _fail(self, result: int) -> MissionOutput:
        self._state = _State.IDLE
        self._deadline = None
        self._received = []
        self._failed += 1
        return self._ack(self._partner, result, 0)

    def _commit(self, items: tuple[MissionItem, ...], src: tuple[int, int]) -> MissionOutput:
        self.items = items
        self.current = 0
        self._ok += 1
        out = self._ack(src, int(mavlink.MAV_MISSION_ACCEPTED), 0)
        return MissionOutput(send=out.send, committed=items)

    @staticmethod
    def _ack(dst: tuple[int, int], result: int, mission_type: int) -> MissionOutput:
        return MissionOutput(send=(
            mavlink.MAVLink_mission_ack_message(dst[0], dst[1], result, mission_type),
        ))

    # -- download and clear -----------------------------------------------------

    def _on_request(self, msg: Any, src: tuple[int, int]) -> MissionOutput:
        if msg.mission_type != MAV_MISSION_TYPE_MISSION or msg.seq >= len(self.items):
            return self._ack(src, int(mavlink.MAV_MISSION_INVALID_SEQUENCE), msg.mission_type)
        item = self.items[msg.seq]
        return MissionOutput(send=(item.to_msg(src[0], src[1], msg.seq == self.current),))

    def _on_clear(self, msg: Any, src: tuple[int, int]) -> MissionOutput:
        mtype = msg.mission_type
        if mtype in (MAV_MISSION_TYPE_FENCE, MAV_MISSION_TYPE_RALLY):
            return self._ack(src, int(mavlink.MAV_MISSION_ACCEPTED), mtype)
        if mtype not in (MAV_MISSION_TYPE_MISSION, MAV_MISSION_TYPE_ALL):
            return self._ack(src, int(mavlink.MAV_MISSION_UNSUPPORTED), mtype)
        if self.receiving:
            self._state = _State.IDLE
            self._deadline = None
        self.items = ()
        self.current = 0
        out = self._ack(src, int(mavlink.MAV_MISSION_ACCEPTED), mtype)
        return MissionOutput(send=out.send, committed=())
