"""Mission files: round trips, errors, and loading in independent readers."""

from __future__ import annotations

import json
import math
from pathlib import Path

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from gcs_bridge.mavlink.files import (
    INT_TO_FILE_FRAME,
    MissionFile,
    MissionFileError,
    items_to_waypoints,
    load,
    read_plan,
    read_wpl,
    save,
    waypoints_to_items,
    write_plan,
    write_wpl,
)
from gcs_bridge.mavlink.mission import MissionItem

ORIGIN = (47.397742, 8.545594, 488.0)

floats = st.floats(-1e6, 1e6, allow_nan=False, width=32) | st.just(math.nan)
item_st = st.builds(
    MissionItem,
    command=st.sampled_from([16, 17, 21, 22, 178, 20]),
    frame=st.sampled_from([5, 6, 11]),
    param1=floats,
    param2=floats,
    param3=floats,
    param4=floats,
    x=st.integers(-900_000_000, 900_000_000),
    y=st.integers(-1_800_000_000, 1_800_000_000),
    z=st.floats(-500, 10000, allow_nan=False, width=32),
    autocontinue=st.booleans(),
)
mission_item_frame2 = st.builds(  # a DO_ command in MAV_FRAME_MISSION: x/y are raw ints
    MissionItem,
    command=st.just(178),
    frame=st.just(2),
    param2=floats,
    x=st.integers(-1000, 1000),
    y=st.integers(-1000, 1000),
)


def sample() -> MissionFile:
    items = waypoints_to_items(
        [(0, 0), (120.5, 40.25), (300, -80)], ORIGIN, 30.0, acceptance_radius_m=2.0
    )
    speed = MissionItem(command=178, frame=2, param1=1, param2=12.5, param3=-1)
    return MissionFile((*items, speed), home=(47.397742, 8.545594, 488.0))


@settings(max_examples=80, deadline=None)
@given(st.lists(item_st | mission_item_frame2, max_size=12))
def test_plan_and_wpl_round_trip_losslessly(items: list[MissionItem]) -> None:
    m = MissionFile(tuple(items), home=(47.3977421, 8.5455938, 488.5))
    back = read_plan(write_plan(m))
    assert back == m
    assert write_plan(back) == write_plan(m)
    wback = read_wpl(write_wpl(m))
    assert wback == m
    assert write_wpl(wback) == write_wpl(m)


def test_local_waypoints_round_trip_within_a_centimetre() -> None:
    pts = [(0.0, 0.0), (1234.5, -987.6), (-2500.0, 2500.0)]
    back = items_to_waypoints(waypoints_to_items(pts, ORIGIN, 50.0), ORIGIN)
    for (x, y), (bx, by, bz) in zip(pts, back, strict=True):
        assert math.hypot(x - bx, y - by) < 0.01 and bz == 50.0


def test_plan_nan_params_are_null_and_frames_are_file_frames() -> None:
    doc = json.loads(write_plan(sample()))
    assert doc["fileType"] == "Plan" and doc["mission"]["version"] == 2
    first = doc["mission"]["items"][0]
    assert first["frame"] == 3 and first["params"][3] is None and first["command"] == 16


def test_save_load_by_extension(tmp_path: Path) -> None:
    m = sample()
    for name in ("m.plan", "m.waypoints"):
        save(m, tmp_path / name)
        assert load(tmp_path / name) == m


@pytest.mark.parametrize(
    ("text", "match"),
    [
        ("{", "not JSON"),
        ('{"fileType": "Fence"}', "fileType"),
        ('{"fileType": "Plan", "mission": {"version": 1, "items": []}}', "version must be 2"),
        (
            '{"fileType": "Plan", "mission": {"version": 2, "items": [{"type": "ComplexItem"}]}}',
            r"items\[0\].*ComplexItem",
        ),
        (
            '{"fileType": "Plan", "mission": {"version": 2, "items": [{"type": "SimpleItem", '
            '"command": 16, "frame": 3, "params": [0, 0, 0, 0, 47, 8]}]}}',
            "list of 7",
        ),
        (
            '{"fileType": "Plan", "mission": {"version": 2, "items": [{"type": "SimpleItem", '
            '"command": 16, "frame": 3, "params": [0, 0, 0, "x", 47, 8, 1]}]}}',
            r"params\[3\]",
        ),
    ],
)
def test_plan_errors_name_the_place(text: str, match: str) -> None:
    with pytest.raises(MissionFileError, match=match):
        read_plan(text, "f.plan")


def test_wpl_errors() -> None:
    with pytest.raises(MissionFileError, match="first line"):
        read_wpl("hello\n")
    with pytest.raises(MissionFileError, match=":2: expected 12 columns"):
        read_wpl("QGC WPL 110\n0\t1\t0\n")
    with pytest.raises(MissionFileError, match=":3: index 5"):
        row = "\t16\t0\t0\t0\t0\t1\t2\t3\t1\n"
        read_wpl(f"QGC WPL 110\n0\t1\t0{row}5\t0\t3{row}")


def test_wpl_loads_in_pymavlink_mavwp(tmp_path: Path) -> None:
    from pymavlink import mavwp

    m = sample()
    path = tmp_path / "m.waypoints"
    save(m, path)
    loader = mavwp.MAVWPLoader()
    assert loader.load(str(path)) == len(m.items) + 1  # home row + items
    for i, it in enumerate(m.items):
        w = loader.wp(i + 1)
        assert (w.command, w.frame) == (it.command, {5: 0, 6: 3, 11: 10}.get(it.frame, it.frame))
        if it.is_global:
            assert round(w.x * 1e7) == it.x and round(w.y * 1e7) == it.y
        assert w.z == pytest.approx(it.z)
    home = loader.wp(0)
    assert (home.x, home.y) == pytest.approx(m.home[:2])  # type: ignore[index]


@pytest.mark.network
@pytest.mark.timeout(60)
def test_files_load_in_mavsdk_importers() -> None:
    """MAVSDK's own .plan and Mission Planner (WPL) importers read our files identically."""
    from mavsdk import ComponentType, Configuration, Mavsdk
    from mavsdk.plugins.mission_raw import MissionRaw
    from mavsdk_peer import start

    gcs = Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION))
    import socket

    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()
    gcs.add_any_connection(f"udpin://127.0.0.1:{port}")
    proc, _ = start(port, 20)
    try:
        system = gcs.first_autopilot(timeout_s=20)
        assert system is not None
        raw = MissionRaw(system)
        m = sample()
        plan = raw.import_qgroundcontrol_mission_from_string(write_plan(m))
        got = [(i.command, i.frame, i.x, i.y, i.z) for i in plan.mission_items]
        # MAVSDK keeps the file's float frame (3) where we upload its _INT twin (6)
        assert got == [
            (it.command, INT_TO_FILE_FRAME.get(it.frame, it.frame), it.x, it.y, it.z)
            for it in m.items
        ]
        wpl = raw.import_mission_planner_mission_from_string(write_wpl(m))
        wgot = [(i.command, i.x, i.y, i.z) for i in wpl.mission_items]
        # MAVSDK keeps Mission Planner's home row as item 0 (ArduPilot convention)
        assert wgot[1:] == [(it.command, it.x, it.y, it.z) for it in m.items]
    finally:
        proc.kill()
        proc.join(5)
        gcs.destroy()


def test_ardupilot_home_convention() -> None:
    from gcs_bridge.mavlink.files import from_vehicle, to_vehicle

    m = sample()
    assert to_vehicle(m, 12) == m.items  # PX4: items as they are
    ap = to_vehicle(m, 3)  # ArduPilot: home first
    assert len(ap) == len(m.items) + 1 and ap[0].frame == 5
    assert (ap[0].lat, ap[0].lon) == pytest.approx(m.home[:2])  # type: ignore[index]
    assert from_vehicle(ap, 3) == m
    assert from_vehicle(m.items, 12) == MissionFile(m.items)
