"""Scale: subsystem division and allocation for growing fleets (15 % faults).

Fleets keep the paper's 4.1 density (100 UAVs on 4 km x 4 km, R = 500 m), on
an obstacle-free field with straight-line costs, so each subsystem costs the
same and the whole pipeline should grow linearly. Reports the time of each
stage, the fitted exponent of time against fleet size, and the time per
subsystem; the pipeline allocates as configured (the exact optimum).

Then `uav-replan plan FLEET --json` end to end, in a fresh process per
fleet: read the file (JSON, which is YAML), divide, allocate exactly (and
run the paper's auctions beside it), refine changed paths, write the JSON;
its wall time and peak memory (the child's maximum resident set).
"""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

from planners.division import build_topology, divide
from planners.instances import random_fleet, scenario_mapping
from planners.pipeline import apply_faults, replan, requesting, scenario_estimator


def _fit_exponent(ns: list[Any], ts: list[Any]) -> float:
    xs = np.log(np.array(ns, dtype=float))
    ys = np.log(np.maximum(np.array(ts), 1e-9))
    return float(np.polyfit(xs, ys, 1)[0])


def _plan_end_to_end(sizes: list[int], seed: int) -> list[dict[str, Any]]:
    rows = []
    with tempfile.TemporaryDirectory(prefix="uavr-scale-") as tmp:
        for n in sizes:
            sc = random_fleet(np.random.default_rng(seed), n)
            fleet = Path(tmp) / f"fleet_{n}.json"
            fleet.write_text(json.dumps(scenario_mapping(sc)), encoding="utf-8")
            out = Path(tmp) / f"plan_{n}.json"
            cmd = [sys.executable, "-m", "gcs_bridge.cli", "plan", str(fleet), "--json"]
            with out.open("wb") as sink:
                t0 = time.perf_counter()
                proc = subprocess.Popen(cmd, stdout=sink, stderr=subprocess.PIPE)
                _, status, usage = os.wait4(proc.pid, 0)
                wall = time.perf_counter() - t0
            err = proc.stderr.read().decode(errors="replace") if proc.stderr else ""
            if proc.stderr:
                proc.stderr.close()
            if os.waitstatus_to_exitcode(status) != 0:
                raise RuntimeError(f"uav-replan plan on {n} UAVs failed: {err.strip()[-500:]}")
            data = json.loads(out.read_text(encoding="utf-8"))
            certs = [a["optimal"]["certificate"]["status"] for a in data["allocations"]]
            rows.append(
                {
                    "uavs": n,
                    "faulty": len(sc.faults),
                    "file_mb": round(fleet.stat().st_size / 1e6, 2),
                    "wall_s": round(wall, 3),
                    "peak_rss_mb": round(usage.ru_maxrss / 1024, 1),  # Linux: KiB
                    "allocations": len(certs),
                    "certified_share": round(certs.count("optimal") / max(len(certs), 1), 5),
                }
            )
    return rows


def run(quick: bool, seed: int) -> dict[str, Any]:
    sizes = [100, 1000, 3000] if quick else [100, 1000, 10000]
    rows = []
    for n in sizes:
        sc = random_fleet(np.random.default_rng(seed), n)
        best: dict[str, float] = {}
        repeats = 3 if n <= 1000 else 1
        for _ in range(repeats):
            t0 = time.perf_counter()
            uavs = apply_faults(sc.uavs, sc.faults, sc.params)
            estimate = scenario_estimator(sc)
            tasks = {t.id: t for t in sc.tasks}
            own = {
                (u.id, u.task): estimate(u, tasks[u.task])
                for u in uavs
                if u.faulty and u.task is not None
            }
            t1 = time.perf_counter()
            topo = build_topology(uavs, sc.comm_radius_m)
            t2 = time.perf_counter()
            subs = divide(topo, requesting(uavs, own), {u.id: int(u.level) for u in uavs})
            t3 = time.perf_counter()
            result = replan(sc, both=False)
            t4 = time.perf_counter()
            for k, v in (
                ("faults", t1 - t0),
                ("topology", t2 - t1),
                ("division", t3 - t2),
                ("pipeline", t4 - t3),
            ):
                best[k] = min(best.get(k, math.inf), v)
        assert len(subs) == len(result.plans)
        rows.append(
            {
                "uavs": n,
                "faulty": len(sc.faults),
                "subsystems": len(result.plans),
                "max_members": max(len(p.subsystem.members) for p in result.plans),
                **{f"{k}_s": round(v, 5) for k, v in best.items()},
                "per_subsystem_ms": round(1000 * best["pipeline"] / max(len(result.plans), 1), 4),
            }
        )
    ns = [r["uavs"] for r in rows]
    return {
        "plan": _plan_end_to_end([10_000] if quick else [10_000, 100_000], seed),
        "seed": seed,
        "rows": rows,
        "exponent_pipeline": round(_fit_exponent(ns, [r["pipeline_s"] for r in rows]), 3),
        "exponent_topology": round(_fit_exponent(ns, [r["topology_s"] for r in rows]), 3),
        "exponent_division": round(_fit_exponent(ns, [r["division_s"] for r in rows]), 3),
    }


def format_table(result: dict[str, Any]) -> str:
    lines = [
        "scale: whole centralized pipeline, straight-line costs, 15 % faults, "
        f"seed {result['seed']} (best of repeats)",
        f"{'UAVs':>6} {'faulty':>6} {'subsys':>6} {'max':>4} {'topology s':>10} "
        f"{'division s':>10} {'pipeline s':>10} {'ms/subsys':>9}",
    ]
    for r in result["rows"]:
        lines.append(
            f"{r['uavs']:>6} {r['faulty']:>6} {r['subsystems']:>6} {r['max_members']:>4} "
            f"{r['topology_s']:>10.4f} {r['division_s']:>10.4f} {r['pipeline_s']:>10.4f} "
            f"{r['per_subsystem_ms']:>9.3f}"
        )
    lines.append(
        f"fitted exponent (time ~ N^k): pipeline {result['exponent_pipeline']}, topology "
        f"{result['exponent_topology']}, division {result['exponent_division']}"
    )
    lines.append("uav-replan plan FLEET --json end to end (a fresh process each):")
    lines.append(
        f"  {'UAVs':>7} {'faulty':>6} {'file MB':>7} {'wall s':>7} {'peak MB':>8} "
        f"{'allocations':>11} {'certified':>9}"
    )
    for r in result["plan"]:
        lines.append(
            f"  {r['uavs']:>7} {r['faulty']:>6} {r['file_mb']:>7.2f} {r['wall_s']:>7.2f} "
            f"{r['peak_rss_mb']:>8.1f} {r['allocations']:>11} "
            f"{100 * r['certified_share']:>8.1f}%"
        )
    lines += [
        "",
        'legend: faulty = UAVs with a fault; subsys = subsystems, max = members of the largest;',
        'topology / division / pipeline = seconds for the neighbour grid, the division, and the',
        'whole replan; ms/subsys = pipeline time per subsystem; k near 1 means linear growth.',
        'plan: wall s = the process from start to exit (Python start-up and imports included);',
        'peak MB = its maximum resident set; certified = allocations proven optimal.',
    ]
    return "\n".join(lines)
