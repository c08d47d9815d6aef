"""The closed loop with one real ArduCopter or PX4 SITL process per UAV.

Marked `autopilot`: the binaries come from UAV_REPLAN_ARDUCOPTER /
UAV_REPLAN_PX4 (skipped, saying so, without them). Each run is checked
against references of its own: the paper's Table 11 for 4.2.2, `uav-replan
plan` on the run's snapshot, the scenario's faults as the bridges read them
from the real telemetry (level, and the range within the 1 % the battery's
whole percent allows), each fault made when its vehicle's own clock said so,
and no process or port left behind.

- A short run first (two UAVs: a weak battery leaves one without its task,
  the other is sent there in flight), then the paper's 4.2.2 case (seven
  vehicles, two crashes and two weak batteries).
- Speed-ups are what `uav-replan sitl` picks on two cores: ArduCopter x5,
  PX4 x1 for seven (x3 for two), so the PX4 4.2.2 run is the long one
  (about four minutes).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import pytest
import yaml

from gcs_bridge.sitl.real import ENV_ARDUCOPTER, ENV_PX4, binary_from_env
from gcs_bridge.sitl.runner import closed_loop
from gcs_bridge.sitl.vehicles import RealVehicles
from planners.scenario import config_path, load_scenario

pytestmark = pytest.mark.autopilot
AUTOPILOTS = ("ardupilot", "px4")

# Paper Table 11 (4.2.2): each UAV's task before and after (None: it exits)
TABLE_11 = {1: (1, 2), 2: (5, None), 3: (2, None), 4: (4, 4), 5: (3, 3), 6: (3, None),
            7: (5, 5)}

TWO = """name: two_real
comm_radius_m: 600
area_m: [1500, 1500]
sitl: {speedup: 10, time_limit_s: 300, altitude_m: 30, cruise_speed_mps: 10}
uavs:
  - {id: 1, position_m: [200, 230], start_m: [200, 200], task: 1}
  - {id: 2, position_m: [400, 230], start_m: [400, 200], task: 2}
tasks:
  - {id: 1, position_m: [200, 900], priority: urgent}
  - {id: 2, position_m: [700, 500], priority: general}
faults:
  - {uav: 1, type: AF, level: serious, range_m: 400, at_s: 15}
"""


def _real(autopilot: str) -> RealVehicles:
    binary = binary_from_env(autopilot)  # type: ignore[arg-type]
    if binary is None:
        var = ENV_ARDUCOPTER if autopilot == "ardupilot" else ENV_PX4
        pytest.skip(f"{var} does not name an executable {autopilot} SITL binary")
    return RealVehicles(autopilot, binary)  # type: ignore[arg-type]


def _fly(path: Path, autopilot: str, out: Path) -> dict[str, Any]:
    sc = load_scenario(path)
    return closed_loop(path, sc.sitl, out=out, progress=False, real=_real(autopilot))


def _snapshot_faults(out: Path) -> dict[int, tuple[str, str, float | None]]:
    snap = load_scenario(out / "snapshot.yaml")
    return {f.uav: (f.type.value, f.level.label, f.range_m) for f in snap.faults}


def _check_common(report: dict[str, Any], out: Path, autopilot: str) -> None:
    """What every real run must show: it completed as `plan` allocates on its
    snapshot, each fault when its vehicle's clock said, every AF fault read as
    the scenario has it, and its instance logs kept."""
    assert report["outcome"] == "completed", report["warnings"][-5:]
    ref = report["reference"]
    assert ref["match"] and ref["subsystems_equal"] == ref["subsystems_total"], ref
    v = report["vehicles"]
    assert v["autopilot"] == autopilot and v["version"] and v["git"]
    sc = load_scenario(out / "scenario.yaml")
    due = {f.uav: f.at_s for f in sc.faults}
    assert sorted(f["uav"] for f in v["faults"]) == sorted(due)
    for f in v["faults"]:
        # the vehicle's clock (4 positions a simulated second) past the fault's time
        assert due[f["uav"]] <= f["vehicle_s"] < due[f["uav"]] + 2.0, f
    seen = _snapshot_faults(out)
    for f in sc.faults:
        ftype, level, rng = seen[f.uav]
        assert (ftype, level) == (f.type.value, f.level.label), (f, seen[f.uav])
        if f.range_m is not None:
            assert rng is not None and abs(rng - f.range_m) <= 100.0, (f, rng)
    for folder in v["folders"].values():
        assert (Path(folder) / "out.log").is_file()


@pytest.mark.parametrize("autopilot", AUTOPILOTS)
def test_a_weak_battery_sends_the_other_uav_to_its_task(autopilot: str, tmp_path: Path,
                                                       no_leftovers: object) -> None:
    path = tmp_path / "two.yaml"
    path.write_text(TWO, encoding="utf-8")
    out = tmp_path / "out"
    report = _fly(path, autopilot, out)
    _check_common(report, out, autopilot)
    u1, u2 = report["uavs"]["1"], report["uavs"]["2"]
    assert u1["final_task"] is None and u1["exit_acked"], u1  # home, or down where it is
    assert (u2["initial_task"], u2["final_task"]) == (2, 1) and u2["reached"], u2
    assert u2["new_mission_acked"] and u2["new_mission_verified"]
    assert report["ok"]


# Simulated seconds from time 0 (every vehicle armable) to 4.2.2's faults, per
# autopilot. The scenario's 20 s suit PX4 and the mock, which are cruising by
# then; ArduCopter (x5) is then still by its launch point, where U3 and U6 are
# 596-598 m apart, inside R = 600 m: their subsystems merge and U1 is sent to
# T3 (as plan on that snapshot does). 30 s in, its vehicles are where the
# others are at 20 s (U3-U6 722 m), and Table 11 follows (docs/closed-loop.md).
FAULTS_4_2_2_AT_S = {"ardupilot": 30.0, "px4": 20.0}


@pytest.mark.parametrize("autopilot", AUTOPILOTS)
def test_paper_4_2_2_flies_table_11(autopilot: str, tmp_path: Path,
                                    no_leftovers: object) -> None:
    raw = yaml.safe_load(config_path("paper_4_2_2.yaml").read_text(encoding="utf-8"))
    for f in raw["faults"]:
        f["at_s"] = FAULTS_4_2_2_AT_S[autopilot]
    path = tmp_path / "paper_4_2_2.yaml"
    path.write_text(yaml.safe_dump(raw, sort_keys=False), encoding="utf-8")
    out = tmp_path / "out"
    report = _fly(path, autopilot, out)
    _check_common(report, out, autopilot)
    flown = {int(u): (r["initial_task"], r["final_task"]) for u, r in report["uavs"].items()}
    assert flown == TABLE_11, report["uavs"]
    assert all(r["reached"] for r in report["uavs"].values() if r["final_task"] is not None)
    assert report["ok"]
