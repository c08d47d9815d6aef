"""Pure units: the fault table, the telemetry model, the watchdog, the command client."""

from __future__ import annotations

import math

import pytest
from hypothesis import given
from hypothesis import strategies as st

from gcs_bridge.mavlink import commands as cmd
from gcs_bridge.mavlink.codec import Codec, mavlink2, msg, parse_signing_key
from gcs_bridge.mavlink.dialect import ARM_PATIENCE_S, arm, set_custom_mode
from gcs_bridge.mavlink.faults import Cause, FaultTable, assess
from gcs_bridge.mavlink.telemetry import (
    Battery,
    HeartbeatWatchdog,
    Telemetry,
    TelemetryModel,
    WatchdogConfig,
)
from planners.model import FaultType, Level

AF, NF = FaultType.AF, FaultType.NF


def tel(
    status: int = 4, charge: int = 1, t_rem: int | None = 100, pct: int | None = 80
) -> Telemetry:
    battery = Battery(remaining_pct=pct, time_remaining_s=t_rem, charge_state=charge)
    return Telemetry(1, system_status=status, battery=battery)


@pytest.mark.parametrize(
    ("status", "charge", "link_lost", "expected"),
    [
        (3, 1, False, (None, Level.HEALTHY)),
        (4, 1, False, (None, Level.HEALTHY)),
        (5, 2, False, (AF, Level.MINOR)),
        (5, 3, False, (AF, Level.MODERATE)),
        (5, 4, False, (AF, Level.SERIOUS)),
        (5, 1, False, (AF, Level.MODERATE)),  # CRITICAL, no battery grade
        (6, 1, False, (NF, Level.SERIOUS)),
        (8, 1, False, (NF, Level.SERIOUS)),
        (6, 5, False, (NF, Level.SERIOUS)),
        (4, 6, False, (NF, Level.SERIOUS)),
        (4, 1, True, (NF, Level.SERIOUS)),
        (5, 2, True, (NF, Level.SERIOUS)),
    ],
)
def test_table(status: int, charge: int, link_lost: bool, expected: tuple[object, Level]) -> None:
    a = assess(tel(status, charge), link_lost)
    assert (a.fault_type, a.level) == expected
    if a.fault_type is NF:
        assert a.range_m == 0.0
    else:
        assert a.range_m == 1000.0  # 100 s × 10 m/s


def test_range_fallbacks() -> None:
    assert math.isinf(assess(tel(4, 1, None, None), False).range_m)
    assert assess(tel(5, 2, None, 50), False).range_m == 0.0  # faulty, no time: nothing left
    t = FaultTable(full_range_m=8000.0)
    assert assess(tel(5, 2, None, 50), False, t).range_m == 4000.0
    assert assess(tel(4, 1, 7), False, FaultTable(cruise_speed_mps=12.0)).range_m == 84.0
    with pytest.raises(ValueError):
        FaultTable(cruise_speed_mps=0)


@given(st.sampled_from([3, 4, 5, 6, 8]), st.integers(0, 6), st.booleans())
def test_worst_indication_wins(status: int, charge: int, lost: bool) -> None:
    a = assess(tel(status, charge), lost)
    if lost or status in (6, 8) or charge in (5, 6):
        assert a.fault_type is NF and a.level is Level.SERIOUS
    if lost:
        assert a.cause is Cause.LINK_LOST or a.fault_type is NF


def _from(m: object, sysid: int = 1, comp: int = 1) -> object:
    data = Codec(sysid, comp).encode(m)
    return Codec(255, 190).decode(data)[0]


def test_telemetry_model_folds_messages() -> None:
    origin = (47.397742, 8.545594, 488.0)
    model = TelemetryModel(1, origin)
    model.receive(
        _from(
            msg(
                "HEARTBEAT",
                type=2,
                autopilot=12,
                base_mode=128 | 1,
                custom_mode=4 << 16 | 4 << 24,
                system_status=4,
            )
        ),
        1.0,
    )
    model.receive(
        _from(
            msg(
                "GLOBAL_POSITION_INT",
                time_boot_ms=12345,
                lat=round(origin[0] * 1e7),
                lon=round(origin[1] * 1e7) + 1000,
                alt=508000,
                relative_alt=20000,
                vx=100,
                vy=-50,
                vz=0,
            )
        ),
        1.1,
    )
    model.receive(
        _from(
            msg(
                "BATTERY_STATUS",
                id=0,
                battery_remaining=77,
                time_remaining=42,
                charge_state=1,
                voltages=[0] * 10,
            )
        ),
        1.2,
    )
    model.receive(_from(msg("MISSION_CURRENT", seq=3, total=9)), 1.3)
    model.receive(_from(msg("HEARTBEAT", type=6, autopilot=8), sysid=2), 1.4)  # other system
    t = model.snapshot
    assert t.armed and t.autopilot == 12 and t.system_status == 4
    assert t.vehicle_time_s == 12.345 and t.velocity_mps == (1.0, -0.5, 0.0)
    assert t.position_m is not None  # 1e-4 deg east at 47.4 N is 7.549 m
    assert t.position_m[0] == pytest.approx(7.549, abs=0.005)
    assert t.battery.time_remaining_s == 42 and t.mission_seq == 3 and t.mission_total == 9
    assert t.received_at == 1.3


def test_heartbeat_period_is_the_median_interval() -> None:
    """A 1 Hz heartbeat with one lost (2 s gap) and one late (1.3 s): the
    period stays 1 s, so a lossy link does not stretch what it is taken for."""
    model = TelemetryModel(1)
    beat = _from(msg("HEARTBEAT", type=2, autopilot=12, system_status=4))
    model.receive(beat, 0.0)
    assert model.snapshot.heartbeat_period_s is None  # one heartbeat: no period yet
    for now in (1.0, 3.0, 4.3, 5.0, 6.0):
        model.receive(beat, now)
    assert model.snapshot.heartbeat_period_s == pytest.approx(1.0)


def test_watchdog() -> None:
    w = HeartbeatWatchdog(WatchdogConfig(0.5, 4), start=0.0)
    assert w.get_timer() == 2.0 and not w.handle_timer(1.99)
    w.heartbeat(1.0)
    assert w.get_timer() == 3.0
    assert w.handle_timer(3.0) and w.lost and w.get_timer() is None
    assert w.heartbeat(3.5) and not w.lost


def test_command_client_retries_and_in_progress() -> None:
    c = cmd.CommandClient(1, config=cmd.CommandConfig(timeout_s=1.0, retries=2))
    c.submit((set_custom_mode(3), cmd.Command.of(mavlink2.MAV_CMD_MISSION_START, 0, 0)), 0.0)
    first = c.messages_to_send()
    assert [(m.command, m.confirmation) for m in first] == [(176, 0)]
    c.handle_timer(1.0)
    assert [(m.command, m.confirmation) for m in c.messages_to_send()] == [(176, 1)]
    ack = msg("COMMAND_ACK", command=176, result=0, target_system=255)
    ack._header.srcSystem = 1
    c.receive(ack, 1.1)
    assert [m.command for m in c.messages_to_send()] == [300]  # then MISSION_START
    prog = msg("COMMAND_ACK", command=300, result=5, target_system=255)
    prog._header.srcSystem = 1
    c.receive(prog, 1.2)
    assert c.get_timer() == pytest.approx(11.2)  # IN_PROGRESS extends the wait
    for t in (11.2, 12.2, 13.2):
        c.handle_timer(t)
    out = c.poll()
    assert out is not None and isinstance(out.error, cmd.CommandTimeoutError)
    assert [m.confirmation for m in c.messages_to_send()] == [1, 2]


def test_a_refused_arm_is_retried_while_the_autopilot_settles() -> None:
    """PX4 answers TEMPORARILY_REJECTED, ArduPilot FAILED, until their checks
    pass: arming tries again every second for ARM_PATIENCE_S, then gives up."""
    c = cmd.CommandClient(1)
    c.submit(arm(), 0.0)

    def answer(result: int, now: float) -> None:
        (m,) = c.messages_to_send()
        assert m.command == 400 and m.confirmation == 0  # a new command each time
        ack = msg("COMMAND_ACK", command=400, result=result, target_system=255)
        ack._header.srcSystem = 1
        c.receive(ack, now)

    answer(mavlink2.MAV_RESULT_TEMPORARILY_REJECTED, 0.1)
    assert c.poll() is None and c.get_timer() == pytest.approx(1.1)
    c.handle_timer(1.1)
    answer(mavlink2.MAV_RESULT_FAILED, 1.2)
    c.handle_timer(2.2)
    answer(mavlink2.MAV_RESULT_ACCEPTED, 2.3)
    out = c.poll()
    assert out is not None and out.ok
    # past the patience, the refusal is final
    c.submit(arm(), 10.0)
    t = 10.0
    while (out := c.poll()) is None:
        answer(mavlink2.MAV_RESULT_FAILED, t + 0.1)
        t = c.get_timer() or t
        c.handle_timer(t)
        assert t < 10.0 + ARM_PATIENCE_S + 2
    assert isinstance(out.error, cmd.CommandRejectedError) and out.error.result == 4
    # a command without patience is refused at once
    c.submit(cmd.set_current(1), 50.0)
    assert [m.command for m in c.messages_to_send()] == [224]
    ack = msg("COMMAND_ACK", command=224, result=mavlink2.MAV_RESULT_FAILED, target_system=255)
    ack._header.srcSystem = 1
    c.receive(ack, 50.1)
    out = c.poll()
    assert out is not None and not out.ok


def test_signing_key_parsing(tmp_path: object) -> None:
    from pathlib import Path

    key = bytes(range(32))
    assert parse_signing_key(key.hex()) == key
    p = Path(str(tmp_path)) / "k"
    p.write_bytes(key)
    assert parse_signing_key(f"@{p}") == key
    p.write_text(key.hex() + "\n")
    assert parse_signing_key(f"@{p}") == key
    with pytest.raises(ValueError):
        parse_signing_key("abcd")


def test_signed_codec_rejects_wrong_key() -> None:
    k1, k2 = b"a" * 32, b"b" * 32
    m = msg("MISSION_ACK", target_system=1, type=0)
    assert Codec(signing_key=k1).decode(Codec(1, 1, signing_key=k1).encode(m))
    assert not Codec(signing_key=k2).decode(Codec(1, 1, signing_key=k1).encode(m))
    assert not Codec(signing_key=k1).decode(Codec(1, 1).encode(m))  # unsigned refused


def test_mavlink1_frames_are_dropped() -> None:
    from pymavlink.dialects.v10 import common as v10

    frame = bytes(v10.MAVLink_heartbeat_message(2, 12, 0, 0, 4, 3).pack(v10.MAVLink(None, 1, 1)))
    assert frame[0] == 0xFE  # really a MAVLink 1 frame
    raw = Codec().mav.parse_buffer(frame)
    assert raw and raw[0].get_type() == "HEARTBEAT"  # pymavlink alone would accept it
    assert Codec().decode(frame) == []
    hb = msg("HEARTBEAT", type=2, autopilot=12)
    assert len(Codec().decode(Codec(1, 1).encode(hb))) == 1
