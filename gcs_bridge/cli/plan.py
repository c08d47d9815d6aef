"""`uav-replan plan SCENARIO`: the offline pipeline on a scenario's fault snapshot."""

from __future__ import annotations

import argparse
import math
from typing import Any

import msgspec

from gcs_bridge.cli.common import fail, warn
from planners.checks import geometry_issues
from planners.estimation import path_estimator, refine
from planners.model import Scenario
from planners.paths import METHODS
from planners.pipeline import EstimateUnavailable, ReplanResult, replan, scenario_estimator
from planners.report import format_table, to_dict
from planners.scenario import ScenarioError, load_scenario


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.description = (
        "Apply every fault of the scenario, divide the fleet into subsystems, "
        "reallocate tasks with the exact optimum and with the paper's auctions, side by "
        "side (params.allocator says which one flies; default optimal). Prints a "
        "table like the paper's Table 8, or JSON. Path lengths "
        "come from the scenario's path_estimates_m where given, else from the "
        "estimator; UAVs whose task changed get a refined (PSO) path."
    )
    parser.add_argument("scenario", help="scenario YAML (e.g. config/paper_4_2_1.yaml)")
    parser.add_argument("--json", action="store_true", help="print one JSON object instead")
    parser.add_argument(
        "--estimator",
        choices=METHODS,
        default="rrtstar",
        help="path estimator for pairs the scenario does not give (default: %(default)s)",
    )
    parser.add_argument(
        "--own-estimates",
        action="store_true",
        help="ignore the scenario's path_estimates_m and estimate every pair",
    )


def plan_paths(
    scenario: Scenario, result: ReplanResult, method: str
) -> dict[int, list[list[float]]]:
    """Refined waypoints for every UAV whose task changed."""
    estimator = path_estimator(scenario, method)  # type: ignore[arg-type]
    tasks = {t.id: t for t in scenario.tasks}
    out = {}
    for u in result.uavs:
        new = result.final_task[u.id]
        if new is None or new == u.task:
            continue
        est = result.estimates[(u.id, new)]
        if len(est.waypoints) < 2:  # a given length only: plan the path to fly
            est = estimator(u, tasks[new])
        if len(est.waypoints) >= 2:
            path = refine(scenario, u, tasks[new], est)
            out[u.id] = [[round(x, 3), round(y, 3)] for x, y in path.waypoints]
    return out


def run(args: argparse.Namespace) -> int:
    try:
        scenario = load_scenario(args.scenario)
        for issue in geometry_issues(scenario):
            if issue.key.endswith("start_m"):
                continue  # launch points: only the closed loop flies from them
            warn(f"{scenario.source}: {issue}: {issue.consequence}")
        estimator = path_estimator(scenario, args.estimator)
        if not args.own_estimates:
            estimator = scenario_estimator(scenario, fallback=estimator)
        result = replan(scenario, estimator)
    except (ScenarioError, EstimateUnavailable) as exc:
        return fail(args, exc)
    data: dict[str, Any] = to_dict(scenario, result)
    estimates: dict[str, dict[str, float | None]] = {}
    for (u, t), est in sorted(result.estimates.items()):
        length = round(est.length_m, 3) if math.isfinite(est.length_m) else None
        estimates.setdefault(str(u), {})[str(t)] = length
    data["path_estimates_m"] = estimates
    for u, path in plan_paths(scenario, result, args.estimator).items():
        data["uavs"][str(u)]["waypoints_m"] = path
    if args.json:  # msgspec: the C encoder, with the same output as json.dumps(indent=2)
        print(msgspec.json.format(msgspec.json.encode(data), indent=2).decode())
    else:
        print(format_table(data))
    return 0
