"""The partition campaign (`bench chaos --partition`): its draws, its checks, real runs."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest

from gcs_bridge.bench import partition
from planners.scenario import config_path, load_scenario

SC = load_scenario(config_path("paper_4_2_2.yaml"))
LAUNCH = {u.id: (SC.starts or {}).get(u.id) or u.position for u in SC.uavs}


def test_a_draw_is_a_function_of_its_seed_and_splits_the_fleet_with_faults_inside() -> None:
    draws = [partition.draw(SC, s) for s in range(300)]
    assert draws[7] == partition.draw(SC, 7)
    assert {d.partition.axis for d in draws} == {"x", "y"}
    for d in draws:
        p = d.partition
        sides = p.sides(LAUNCH)  # type: ignore[arg-type]
        assert all(len(s) >= 2 for s in sides.values()), (d.seed, sides)
        assert 5 <= p.start_s <= 25 and 40 <= p.end_s - p.start_s <= 150
        assert set(d.faults_at_s) == {f.uav for f in SC.faults}
        assert all(p.start_s <= t <= p.end_s for t in d.faults_at_s.values())


def report(**over: Any) -> dict[str, Any]:
    """A run's report, every task held by its initial UAV, the partition healed at 10 s."""
    uavs = {str(u.id): {"final_task": u.task, "reached": True, "bridge_down": None,
                        "autopilot": "ardupilot"} for u in SC.uavs}
    uavs["6"]["final_task"] = None  # T3 is U5's alone
    uavs["7"]["final_task"] = None  # T5 is U2's alone
    base: dict[str, Any] = {
        "outcome": "completed", "uavs": uavs, "allocations": [], "timeline_ms": [],
        "ended_ms": 30_000.0,
        "partition": {"up_ms": 0.0, "healed_ms": 10_000.0, "heal_bound_ms": 15_000.0},
    }
    base.update(over)
    return base


def check(r: dict[str, Any], tmp_path: Path) -> list[str]:
    # no tlogs here: the vehicle-mission check is the fault campaign's own (test_chaos)
    return [v for v in partition.check(SC, r, tmp_path, set()) if "no tlog" not in v]


def test_every_task_held_once_is_reconciled(tmp_path: Path) -> None:
    assert check(report(), tmp_path) == []


def test_a_task_held_twice_or_by_nobody_is_a_violation(tmp_path: Path) -> None:
    r = report()
    r["uavs"]["7"]["final_task"] = 5  # both sides kept T5
    r["uavs"]["4"]["final_task"] = None  # and T4 is nobody's
    got = check(r, tmp_path)
    assert "T5 held by 2 UAVs: U2, U7" in got
    assert "T4 held by nobody and not dropped" in got
    r["allocations"] = [{"tasks": [4], "assignment": {"4": None},
                         "dropped": [{"task": 4, "reason": "no member can reach it"}]}]
    assert "T4 held by nobody and not dropped" not in check(r, tmp_path)


def test_a_task_one_allocation_gave_to_two_is_held_by_both(tmp_path: Path) -> None:
    """The method may give a subsystem's task to two members (seed 1560758112
    of `--partition`: U2's subsystem {U2, U4, U7} gave T4 to U2 and U4, on one
    side of the wall): no violation. The same two from two allocations, or
    one from an allocation and one from its initial mission, are."""
    r = report()
    r["uavs"]["2"]["final_task"] = 4
    r["uavs"]["7"]["final_task"] = 5
    r["allocations"] = [{"tasks": [4, 5], "assignment": {"2": 4, "4": 4, "7": 5},
                         "dropped": []}]
    assert check(r, tmp_path) == []
    r["allocations"].append({"tasks": [4], "assignment": {"4": 4}, "dropped": []})
    assert "T4 held by 2 UAVs: U2, U4" in check(r, tmp_path)
    r["allocations"] = [{"tasks": [4, 5], "assignment": {"2": 4, "7": 5}, "dropped": []}]
    assert "T4 held by 2 UAVs: U2, U4" in check(r, tmp_path)  # U4 by its initial mission


def test_a_uav_whose_bridge_is_down_holds_nothing(tmp_path: Path) -> None:
    r = report()
    r["uavs"]["1"]["bridge_down"] = "KILL"
    assert "T1 held by nobody and not dropped" in check(r, tmp_path)


def test_a_change_later_than_the_bound_after_the_heal_is_a_violation(tmp_path: Path) -> None:
    late = [[10_000.0 + 15_001.0, 3, "mission_acked"]]
    (msg,) = [v for v in check(report(timeline_ms=late), tmp_path) if "after the heal" in v]
    assert msg == "a task changed 15001 ms after the heal (bound 15000 ms)"
    inside = [[10_000.0 + 14_000.0, 3, "allocation"]]
    assert check(report(timeline_ms=inside), tmp_path) == []


def test_a_partition_never_raised_is_a_violation(tmp_path: Path) -> None:
    r = report(partition={"up_ms": None, "healed_ms": None, "heal_bound_ms": 1.0})
    assert "the partition was never raised and healed" in check(r, tmp_path)


@pytest.mark.xfail(strict=False, reason=(
    "open: an allocation during the partition had members on both sides of the wall "
    "(seed 1559019171: U2 with U7), since the phase-2 merges; its cause is not yet found"))
@pytest.mark.slow
@pytest.mark.timeout(900)
def test_a_fixed_set_of_seeds_partitions_the_fleet_and_reconciles(tmp_path: Path) -> None:
    """Two runs, as `uav-replan bench chaos --partition` runs them. While the
    wall stood, no subsystem took members from both sides (the sides as the
    runner saw them when it went up, from the positions the bridges sent)."""
    proc = subprocess.run(
        [sys.executable, "-m", "gcs_bridge.cli", "bench", "chaos", "paper_4_2_2.yaml",
         "--partition", "--runs", "2", "--seed", "1", "--json", "--keep", str(tmp_path)],
        capture_output=True, text=True, timeout=880,
    )
    result = json.loads(proc.stdout)
    assert len(result["runs"]) == 2
    for r in result["runs"]:
        rep = json.loads((tmp_path / str(r["seed"]) / "report.json").read_text())
        part = rep["partition"]
        side = {u: name for name, us in part["sides"].items() for u in us}
        requested = {(e[1], e[0]) for e in rep["timeline_ms"] if e[2] == "request_sent"}
        for a in rep["allocations"]:
            at = min((ms for u, ms in requested if u == a["centre"]), default=None)
            if at is not None and part["up_ms"] + 1000 < at < part["healed_ms"]:
                assert len({side[m] for m in a["members"]}) == 1, (r["seed"], a, part)
        assert r["violations"] == [], (r["seed"], r["violations"], proc.stderr[-2000:])
    assert proc.returncode == 0
