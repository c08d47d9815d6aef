"""End to end on loopback: mock vehicles + bridge agents as separate processes.

Each run is the real product: MAVLink over UDP, Zenoh over loopback TCP,
spawned processes. Assertions check the report against independent facts:
the planner on the snapshot the agents replanned on, the paper's Table 11
for 4.2.2, and the vehicles' own read-back missions.
"""

from __future__ import annotations

import multiprocessing as mp
from pathlib import Path
from typing import Any

import pytest

from gcs_bridge.sitl.runner import closed_loop
from planners.scenario import config_path, load_scenario

pytestmark = [pytest.mark.network, pytest.mark.timeout(240)]


def fly(name: str, out: Path, **kw: Any) -> dict[str, Any]:
    sc = load_scenario(config_path(name))
    report = closed_loop(config_path(name), sc.sitl, out=out, progress=False, **kw)
    assert not mp.active_children(), "a process was left running"
    return report


def check_common(report: dict[str, Any]) -> None:
    assert report["outcome"] == "completed", report
    assert report["ok"]
    assert report["reference"]["match"], report["reference"]
    for uid, u in report["uavs"].items():
        changed = u["final_task"] is not None and u["final_task"] != u["initial_task"]
        if changed:
            assert u["new_mission_acked"] and u["new_mission_verified"], uid
        if u["final_task"] is not None:
            assert u["reached"], uid
        elif u["fault"] != "NF":
            assert u["exit_acked"], f"U{uid} exits but its RTL was not acknowledged"
    assert report["replan_latency_ms"] is None or report["replan_latency_ms"] > 0


def test_paper_4_2_2_flies_table_11(tmp_path: Path) -> None:
    report = fly("paper_4_2_2.yaml", tmp_path)
    check_common(report)
    # Table 11 (the paper's own result), reproduced with live estimates
    final = {int(k): v["final_task"] for k, v in report["uavs"].items()}
    assert final == {1: 2, 2: None, 3: None, 4: 4, 5: 3, 6: None, 7: 5}
    assert report["task_completion_rate"] == pytest.approx(0.8)
    # the default allocator flew: every subsystem's certified optimum
    assert report["allocator"] == "optimal"
    assert report["allocations"] and {a["method"] for a in report["allocations"]} == {"exact"}
    assert (tmp_path / "mission_uav1.plan").is_file()
    assert (tmp_path / "field.png").stat().st_size > 10_000


def test_paper_4_2_1_flies_to_completion(tmp_path: Path) -> None:
    report = fly("paper_4_2_1.yaml", tmp_path)
    check_common(report)
    assert report["uavs"]["1"]["final_task"] is None  # U1 (AF serious, 400 m) exits
    assert report["replans"] >= 1


@pytest.mark.slow
@pytest.mark.timeout(600)
def test_fleet_100_completes(tmp_path: Path) -> None:
    report = fly("fleet_100.yaml", tmp_path)
    assert report["outcome"] == "completed" and report["ok"], report["outcome"]
    for uid, u in report["uavs"].items():
        if u["final_task"] is not None and u["final_task"] != u["initial_task"]:
            assert u["new_mission_verified"], uid
    ref = report["reference"]
    # The planner on the snapshot the agents replanned on finds the same
    # subsystems, member for member, and the same assignment.
    assert "error" not in ref and ref["subsystems_total"] >= 5
    assert ref["plan_subsystems"] == ref["agent_subsystems"]
    assert ref["match"], ref
    assert report["replan_latency_ms"] is not None


def test_signed_closed_loop(tmp_path: Path) -> None:
    """With MAVLink 2 signing on every vehicle and bridge the loop still closes."""
    report = fly("paper_4_2_2.yaml", tmp_path, signing_key=bytes(range(100, 132)), tlog=True)
    check_common(report)
    # every frame on U1's link, both ways, carried a signature
    from pymavlink import mavutil

    log = mavutil.mavlink_connection(str(tmp_path / "tlogs" / "vehicle_1.tlog"))
    frames = 0
    kinds: list[str] = []
    while (m := log.recv_match()) is not None:
        if m.get_type() != "BAD_DATA":
            frames += 1
            kinds.append(m.get_type())
            assert m.get_msgbuf()[2] & 0x01, f"unsigned {m.get_type()}"  # incompat: signed
    log.close()
    assert frames > 100
    # the bridge turned off the stream it does not read, once the link was up
    assert "LOCAL_POSITION_NED" in kinds
    after = kinds[kinds.index("MISSION_COUNT") :]
    assert "LOCAL_POSITION_NED" not in after[20:] and "GLOBAL_POSITION_INT" in after
    final = {int(k): v["final_task"] for k, v in report["uavs"].items()}
    assert final == {1: 2, 2: None, 3: None, 4: 4, 5: 3, 6: None, 7: 5}


@pytest.mark.slow
def test_closed_loop_over_lossy_mavlink(tmp_path: Path) -> None:
    """20 % of the datagrams dropped and up to 50 ms of jitter on every vehicle
    link, both ways: the fleet still replans and every changed mission arrives
    complete (read back item by item)."""
    report = fly("paper_4_2_2.yaml", tmp_path, mavlink_loss=0.2, mavlink_jitter_s=0.05)
    check_common(report)
    assert report["replans"] >= 1


def sessions_end_in_bounded_time(report: dict[str, Any], bound_ms: float) -> None:
    down = {int(u) for u, v in report["uavs"].items() if v["bridge_down"]}
    last: dict[int, float] = {}
    for t, uid, name in report["timeline_ms"]:
        if name.startswith("session_closed") and uid not in down:
            last[uid] = max(last.get(uid, -1e9), t)
    assert last and max(last.values()) <= bound_ms, last


@pytest.mark.slow
def test_member_killed_and_member_frozen_during_allocation(tmp_path: Path) -> None:
    """SIGKILL one bridge and SIGSTOP another right after they chose their
    subsystems: the survivors agree, nobody waits forever, the rest fly."""
    report = fly("paper_4_2_2.yaml", tmp_path,
                 disrupt={1: ("KILL", "subsystem_chosen"), 4: ("STOP", "subsystem_chosen")})
    assert report["outcome"] == "completed" and report["ok"]
    assert {d["uav"]: d["signal"] for d in report["disruptions"]} == {1: "KILL", 4: "STOP"}
    assert report["reference"]["match"]  # the survivors computed the planner's answer
    sessions_end_in_bounded_time(report, 8000)


@pytest.mark.slow
def test_centre_killed_right_after_its_request(tmp_path: Path) -> None:
    report = fly("paper_4_2_2.yaml", tmp_path, disrupt={2: ("KILL", "request_sent")})
    assert report["outcome"] == "completed" and report["ok"]
    sessions_end_in_bounded_time(report, 8000)
    assert not [n for _, _, n in report["timeline_ms"] if n.startswith("session_closed:timeout")]
    # U3's subsystem still replans without U2: U1 takes T2 and reaches it
    assert report["uavs"]["1"]["final_task"] == 2 and report["uavs"]["1"]["reached"]


@pytest.mark.slow
def test_closed_loop_over_a_lossy_radio(tmp_path: Path) -> None:
    """20 % of the receptions on the emulated radio lost: the fleet still agrees."""
    from dataclasses import replace

    sc = load_scenario(config_path("paper_4_2_2.yaml"))
    report = closed_loop(config_path("paper_4_2_2.yaml"), replace(sc.sitl, radio_loss=0.2),
                         out=tmp_path, progress=False)
    assert not mp.active_children()
    check_common(report)
    final = {int(k): v["final_task"] for k, v in report["uavs"].items()}
    assert final == {1: 2, 2: None, 3: None, 4: 4, 5: 3, 6: None, 7: 5}


@pytest.mark.slow
@pytest.mark.parametrize("autopilot", ["ardupilot", "mixed"])
def test_4_2_2_with_ardupilot_vehicles_flies_table_11(
    tmp_path: Path, autopilot: str, monkeypatch: pytest.MonkeyPatch
) -> None:
    """All ArduPilot Copter mocks, and a mixed fleet (odd ids PX4): every
    bridge recognises its vehicle's dialect from the HEARTBEAT, Table 11
    comes out, and every UAV that keeps or gets a task reaches it."""
    from dataclasses import replace

    sc = load_scenario(config_path("paper_4_2_2.yaml"))
    report = closed_loop(config_path("paper_4_2_2.yaml"), replace(sc.sitl, autopilot=autopilot),
                         out=tmp_path, progress=False, all_autopilots=True)
    assert not mp.active_children(), "a process was left running"
    check_common(report)
    final = {int(k): v["final_task"] for k, v in report["uavs"].items()}
    assert final == {1: 2, 2: None, 3: None, 4: 4, 5: 3, 6: None, 7: 5}
    want = {u: "ardupilot-copter" if autopilot == "ardupilot" or u % 2 == 0 else "px4"
            for u in final}
    assert {int(k): v["autopilot"] for k, v in report["uavs"].items()} == want
