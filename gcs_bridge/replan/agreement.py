"""How every member of a subsystem reaches the same assignment: from INPUTS alone.

`allocate_inputs` is the centralized reference's code (`build_problem` +
`allocate`) run on the inputs the centre collected, so every member that
holds the same INPUTS computes the same assignment; `digest_of` is what the
members acknowledge with.
"""

from __future__ import annotations

import hashlib
import json
import math
from collections.abc import Mapping

from gcs_bridge.replan.messages import Inputs, from_estimate
from planners.allocation import AllocationResult
from planners.model import PathEstimate, Scenario
from planners.pipeline import allocate, build_problem


def digest_of(assignment: Mapping[int, int | None]) -> str:
    data = json.dumps([[k, v] for k, v in sorted(assignment.items())], separators=(",", ":"))
    return hashlib.sha256(data.encode()).hexdigest()[:16]


def allocate_inputs(
    inputs: Inputs, scenario: Scenario
) -> tuple[AllocationResult, dict[int, int | None]]:
    """The same allocation the centralized reference computes, from INPUTS."""
    members = [m.to_uav(scenario.params) for m in inputs.members]
    tasks_by_id = {t.id: t for t in scenario.tasks}
    tasks = [tasks_by_id[t] for t in inputs.tasks]
    estimates: dict[tuple[int, int], PathEstimate] = {
        (u, t): from_estimate(e) for u, row in inputs.est.items() for t, e in row.items()
    }
    for u in members:  # a task a flying member could not estimate is unreachable
        if u.can_fly:
            for t in tasks:
                estimates.setdefault((u.id, t.id), PathEstimate(math.inf, (), math.inf))
    _, _, mode, problem = build_problem(members, tasks, scenario, estimates)
    result = allocate(problem, mode).flown
    final: dict[int, int | None] = {u.id: result.assignment.get(u.id) for u in members}
    return result, final
