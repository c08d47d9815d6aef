"""Stream requests: what the bridge reads asked for, checked to come, floods stopped.

The autopilots' side (ArduCopter streams nothing until asked; PX4's API
link sends ~400 messages a second) is checked against the real binaries in
tests/gcs_bridge/agent/test_controller_autopilots.py; here the core alone.
"""

from __future__ import annotations

import pytest

from gcs_bridge.mavlink.codec import mavlink2, msg
from gcs_bridge.mavlink.streams import DEFAULT_RATES, StreamConfig, StreamMissing, Streams

M = mavlink2
SET_INTERVAL = M.MAV_CMD_SET_MESSAGE_INTERVAL


def _from(name: str, sysid: int = 1, **fields: object) -> object:
    m = msg(name, **fields)
    m._header.srcSystem, m._header.srcComponent = sysid, 1
    return m


def intervals(out: list[object]) -> dict[int, float]:
    """message id -> interval asked (us; -1 off), from the COMMAND_LONGs in `out`."""
    return {int(m.param1): m.param2 for m in out
            if not isinstance(m, StreamMissing) and m.get_type() == "COMMAND_LONG"
            and m.command == SET_INTERVAL}


def test_every_message_read_is_asked_for_at_its_rate_in_vehicle_time() -> None:
    s = Streams(1)
    s.start(ardupilot=False, now=0.0)
    asked = intervals(s.drain())
    assert asked == {k: pytest.approx(1e6 / r) for k, r in DEFAULT_RATES.items()}
    names = {M.MAVLINK_MSG_ID_SYS_STATUS, M.MAVLINK_MSG_ID_BATTERY_STATUS,
             M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT, M.MAVLINK_MSG_ID_MISSION_CURRENT,
             M.MAVLINK_MSG_ID_HOME_POSITION, M.MAVLINK_MSG_ID_EXTENDED_SYS_STATE,
             M.MAVLINK_MSG_ID_GPS_RAW_INT}
    assert set(asked) == names  # HEARTBEAT comes anyway, STATUSTEXT when there is one


def test_a_missing_stream_is_asked_again_then_told_once() -> None:
    """On ArduPilot the request goes again with REQUEST_DATA_STREAM for the
    group that carries it; HOME_POSITION, sent on request by some, with
    REQUEST_MESSAGE; after `warn_after` asks in vain, one StreamMissing."""
    cfg = StreamConfig(check_s=2.0, warn_after=3)
    s = Streams(1, config=cfg)
    s.start(ardupilot=True, now=0.0)
    s.drain()
    t = 0.0
    told: list[StreamMissing] = []
    for _ in range(8):
        t = s.get_timer() or t
        for name in ("SYS_STATUS", "GLOBAL_POSITION_INT", "GPS_RAW_INT", "MISSION_CURRENT",
                     "EXTENDED_SYS_STATE", "HOME_POSITION"):
            s.receive_message(_from(name), t)  # all but BATTERY_STATUS come
        s.handle_timer(t)
        out = s.drain()
        told += [o for o in out if isinstance(o, StreamMissing)]
        msgs = [o for o in out if not isinstance(o, StreamMissing)]
        if msgs:
            assert set(intervals(msgs)) == {M.MAVLINK_MSG_ID_BATTERY_STATUS}
            (group,) = [m for m in msgs if m.get_type() == "REQUEST_DATA_STREAM"]
            assert group.req_stream_id == M.MAV_DATA_STREAM_EXTRA3 and group.start_stop == 1
    assert [(o.message, o.asks) for o in told] == [("BATTERY_STATUS", 3)]
    assert s.heard == {"SYS_STATUS", "GLOBAL_POSITION_INT", "GPS_RAW_INT", "MISSION_CURRENT",
                       "EXTENDED_SYS_STATE", "HOME_POSITION"}


def test_home_position_is_requested_when_it_does_not_come() -> None:
    s = Streams(1, config=StreamConfig(rates_hz={M.MAVLINK_MSG_ID_HOME_POSITION: 0.5}))
    s.start(ardupilot=False, now=0.0)
    s.drain()
    s.receive_message(_from("HEARTBEAT"), 9.0)
    s.handle_timer(10.0)
    out = s.drain()
    assert [m.command for m in out if m.get_type() == "COMMAND_LONG"] == [
        SET_INTERVAL, M.MAV_CMD_REQUEST_MESSAGE]
    assert not [m for m in out if m.get_type() == "REQUEST_DATA_STREAM"]  # not on PX4


def test_floods_the_bridge_does_not_read_are_asked_off_once() -> None:
    """PX4's API link rates (tests/data/traces/px4/streams.jsonl, `idle`):
    ATTITUDE 100 Hz, HIGHRES_IMU 50, LOCAL_POSITION_NED 30. A slow unread
    message stays; STATUSTEXT and the mission protocol are never touched."""
    s = Streams(1, config=StreamConfig(check_s=1.0))
    s.start(ardupilot=False, now=0.0)
    s.drain()
    for k in range(100):
        t = k / 100
        s.receive_message(_from("ATTITUDE"), t)
        if k % 2 == 0:
            s.receive_message(_from("HIGHRES_IMU"), t)
        if k % 3 == 0:
            s.receive_message(_from("LOCAL_POSITION_NED"), t)
            s.receive_message(_from("STATUSTEXT", severity=6, text=b"x"), t)
        if k % 50 == 0:
            s.receive_message(_from("VIBRATION"), t)
        s.receive_message(_from("ATTITUDE", sysid=2), t)  # another system's: not ours
    s.handle_timer(1.0)
    off = {k for k, us in intervals(s.drain()).items() if us < 0}
    assert off == {M.MAVLINK_MSG_ID_ATTITUDE, M.MAVLINK_MSG_ID_HIGHRES_IMU,
                   M.MAVLINK_MSG_ID_LOCAL_POSITION_NED}
    for k in range(100):
        s.receive_message(_from("ATTITUDE"), 1.0 + k / 100)
    s.handle_timer(2.0)
    assert not [u for u in intervals(s.drain()).values() if u < 0]  # asked once


def test_a_restart_asks_everything_afresh() -> None:
    """A rebooted vehicle forgot what it was asked: `start` again asks it all."""
    s = Streams(1)
    s.start(ardupilot=False, now=0.0)
    first = intervals(s.drain())
    s.start(ardupilot=False, now=50.0)
    assert intervals(s.drain()) == first


def test_a_silent_vehicle_is_not_asked_for_its_streams() -> None:
    """A vehicle that sends nothing at all (its process killed, its link
    cut) has lost its link, which the watchdog tells: no stream is asked
    for again and none is reported missing (a real ArduCopter killed in the
    closed loop had four streams "missing"). Once it talks again, the
    missing ones are asked for."""
    cfg = StreamConfig(check_s=1.0, warn_after=2)
    s = Streams(1, config=cfg)
    s.start(ardupilot=True, now=0.0)
    s.drain()
    for t in (1.0, 2.0, 3.0, 4.0):
        s.handle_timer(t)
        assert s.drain() == []
    s.receive_message(_from("HEARTBEAT"), 4.5)
    s.handle_timer(5.0)
    asked = set(intervals(s.drain()))
    assert M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT in asked and asked <= set(DEFAULT_RATES)
