"""The partition campaign (`uav-replan bench chaos --partition`): split, fault, heal, check.

Each run draws from its seed alone (`draw`, pure): a wall across the field
(the emulated radio holds every frame across it) between two of the
fleet's launch points, so that each side has at least two UAVs; when it goes
up and how long it stays (simulated seconds, longer than the peers' silence
timeout, so that each side takes the other for lost); and the scenario's
faults at times inside the partition. After the heal the run goes on for
`HEAL_BOUND_S` at least, and the check (`check`) wants, at the end:

- every task held by exactly one flying UAV (a living bridge, not exited nor
  crashed), or by several that one allocation gave it to (the method may give
  a subsystem's task to two members, as the reference does), or dropped by
  the last allocation that considered it, with its reason;
- the last change of a task (an allocation, a new mission, an exit) no later
  than `HEAL_BOUND_S` after the heal;
- the fault campaign's other invariants (`chaos.check`): no process left, no
  session open or longer than its bound, vehicles flying what their bridges say.
"""

from __future__ import annotations

import math
import random
import sys
import tempfile
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import yaml

from gcs_bridge.bench import chaos
from gcs_bridge.sitl.partition import HEAL_BOUND_S, PartitionPlan
from planners.model import Scenario
from planners.scenario import load_scenario, scenario_path

START_WINDOW_S = (5.0, 25.0)  # simulated: the fleet is flying
# Simulated seconds: 4-15 s of wall time at x10, past the 3 s silence after
# which the peers take each other for lost.
DURATION_S = (40.0, 150.0)
CHANGES = ("allocation", "mission_acked", "exit")  # the timeline's task changes


@dataclass(frozen=True)
class PartitionRun:
    """What one run injects; drawn from its seed alone."""

    seed: int
    partition: PartitionPlan
    faults_at_s: dict[int, float]  # uav -> when its fault strikes (simulated s)


def draw(sc: Scenario, seed: int) -> PartitionRun:
    rng = random.Random(seed)
    axis = rng.choice(["x", "y"])
    starts = sc.starts or {}
    launch = [starts.get(u.id) or u.position or (0.0, 0.0) for u in sc.uavs]
    coords = sorted(p[0] if axis == "x" else p[1] for p in launch)
    k = rng.randint(2, max(2, len(coords) - 2))  # at least two UAVs on each side
    at_m = round((coords[k - 1] + coords[k]) / 2, 1)
    start = round(rng.uniform(*START_WINDOW_S), 1)
    end = round(start + rng.uniform(*DURATION_S), 1)
    # faults strike while the wall stands, early enough to be replanned apart
    faults = {f.uav: round(rng.uniform(start, (start + end) / 2), 1) for f in sc.faults}
    return PartitionRun(seed, PartitionPlan(axis, at_m, start, end), faults)


def planned_scenario(path: Path, run: PartitionRun, out: Path) -> Path:
    """The scenario file with the run's fault times."""
    raw = yaml.safe_load(path.read_text(encoding="utf-8"))
    for f in raw.get("faults", []):
        f["at_s"] = run.faults_at_s[int(f["uav"])]
    dest = out / "partition_scenario.yaml"
    dest.write_text(yaml.safe_dump(raw, sort_keys=False), encoding="utf-8")
    return dest


def holders(report: dict[str, Any]) -> dict[int, list[int]]:
    """Task -> the flying UAVs that hold it at the end (a living bridge, the
    task of the vehicle's last accepted mission, not exited nor crashed)."""
    out: dict[int, list[int]] = {}
    for uid, u in sorted(report["uavs"].items(), key=lambda kv: int(kv[0])):
        if u["final_task"] is not None and not u["bridge_down"]:
            out.setdefault(u["final_task"], []).append(int(uid))
    return out


def source(report: dict[str, Any], uav: int) -> int | None:
    """The index of the last allocation that listed `uav` and gave it the
    task it ends with (None: none did, it flies its initial task)."""
    final = report["uavs"][str(uav)]["final_task"]
    for k in range(len(report["allocations"]) - 1, -1, -1):
        given = report["allocations"][k]["assignment"]
        if str(uav) in given:
            return k if given[str(uav)] == final else None
    return None


def check(sc: Scenario, report: dict[str, Any], out: Path, before: set[int]) -> list[str]:
    """Every violation of the partition's invariants and the campaign's others."""
    problems = chaos.check(sc, report, out, before)
    held = holders(report)
    dropped = {d["task"]: d["reason"] for d in chaos.last_drops(report)}
    for t in sc.tasks:
        who = held.get(t.id, [])
        sources = {source(report, u) for u in who}
        if len(who) > 1 and (len(sources) > 1 or None in sources):
            problems.append(f"T{t.id} held by {len(who)} UAVs: "
                            + ", ".join(f"U{u}" for u in who))
        elif not who and t.id not in dropped:
            problems.append(f"T{t.id} held by nobody and not dropped")
    part = report.get("partition") or {}
    healed = part.get("healed_ms")
    if part.get("up_ms") is None or healed is None:
        problems.append("the partition was never raised and healed")
        return problems
    last = max((ms for ms, _, label in report["timeline_ms"]
                if label.split(":")[0] in CHANGES and ms <= (report["ended_ms"] or math.inf)),
               default=None)
    bound = part["heal_bound_ms"]
    if last is not None and last - healed > bound:
        problems.append(f"a task changed {last - healed:.0f} ms after the heal "
                        f"(bound {bound:.0f} ms)")
    return problems


def run_one(path: Path, seed: int, out: Path) -> dict[str, Any]:
    from gcs_bridge.sitl.runner import closed_loop

    sc = load_scenario(path)
    plan = draw(sc, seed)
    before = chaos.children()
    eff = planned_scenario(path, plan, out)
    planned = load_scenario(eff)
    report = closed_loop(eff, planned.sitl, out=out, tlog=True, progress=False, seed=seed,
                         partition=plan.partition)
    held = holders(report)
    return {
        "seed": seed,
        "plan": {**asdict(plan.partition), "faults_at_s": {str(u): t for u, t
                                                           in plan.faults_at_s.items()}},
        "sides": (report.get("partition") or {}).get("sides"),
        "outcome": report["outcome"],
        "violations": check(planned, report, out, before),
        "held": {str(t): u for t, u in held.items()},
        # dropped and held by nobody (one side may drop a task the other holds)
        "dropped": [d for d in chaos.last_drops(report) if d["task"] not in held],
        "verdict": report["reference"].get("verdict"),
        "wall_s": report["wall_s"],
    }


def run(quick: bool, seed: int, runs: int | None = None, scenario: str | None = None,
        replay: int | None = None, keep: Path | None = None) -> dict[str, Any]:
    """`runs` partitioned closed loops (default 2 quick, else 10), or the one
    seeded `replay`; with `keep`, each run's files stay under keep/<seed>/."""
    name = scenario or "paper_4_2_2.yaml"
    path = scenario_path(name)
    load_scenario(path)  # a bad name or file fails here, before any run
    seeds = [replay] if replay is not None else [
        chaos.run_seed(seed, k) for k in range(runs or (2 if quick else 10))]
    results = []
    for k, s in enumerate(seeds):
        with tempfile.TemporaryDirectory(prefix="uav-replan-partition-") as tmp:
            out = Path(tmp) if keep is None else keep / str(s)
            out.mkdir(parents=True, exist_ok=True)
            res = run_one(path, s, out)
        results.append(res)
        bad = f"{len(res['violations'])} violation(s)" if res["violations"] else "reconciled"
        print(f"partition run {k + 1}/{len(seeds)} (seed {s}): {res['outcome']}, {bad}",
              flush=True, file=sys.stderr)
    return {
        "scenario": name, "seed": seed, "partition": True, "runs": results,
        "reconciled": sum(1 for r in results if not r["violations"]),
        "violations": sum(len(r["violations"]) for r in results),
    }


def format_table(result: dict[str, Any]) -> str:
    lines = [
        f"chaos --partition: {len(result['runs'])} closed loops of {result['scenario']} "
        f"(campaign seed {result['seed']}), reconciled in {result['reconciled']} of "
        f"{len(result['runs'])}",
        f"{'seed':>10} {'wall':<12} {'sides':<24} {'up-heal s':>11} {'dropped':<8} "
        "outcome / violations",
    ]
    for r in result["runs"]:
        p = r["plan"]
        sides = " | ".join(",".join(str(u) for u in s) for s in (r["sides"] or {}).values())
        drops, tail = chaos.drops_and_outcome(r)
        lines.append(
            f"{r['seed']:>10} {p['axis'] + ' = ' + format(p['at_m'], 'g'):<12} {sides:<24} "
            f"{p['start_s']:>5.0f}-{p['end_s']:<5.0f} {drops:<8} {tail}"
        )
    lines += [
        "",
        f"violations: {result['violations']}; a run replays with `uav-replan bench chaos "
        f"{result['scenario']} --partition --replay SEED`.",
        "legend: wall = the line no frame crosses while it stands (metres); sides = the UAVs",
        "on each side when it went up; up-heal = simulated seconds; a run is reconciled when",
        "every task is held by exactly one flying UAV or dropped with its reason, settled within",
        f"{HEAL_BOUND_S:g} s (times the protocol's time scale) of the heal.",
    ]
    return "\n".join(lines)
