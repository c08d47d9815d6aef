"""The objective of SPEC section 2, written again here, against the planner's.

    R_total = sum_j R_j                                      (5)
    R_j     = w1 * r_j - w2 * sum_i chi_ij C_ij               (6)
    r_j     = value_j * Re_j                                  (7)
    Re_j    = 1 - prod_i (1 - p_i) ** chi_ij,  p_i = 1 - exp(-lambda_sigma U_re,i)   (8)
    C_ij    = (1 / L_max(i)) * c1 * length_ij                 (9, no threats)
    plus the retention bonus once per UAV on its original task.

`spec_total` below is that text transcribed term by term, over the full
chi matrix (every UAV x every task, exponents 0 or 1), not the code's
per-task residual loop; the cases include uncovered tasks, stacked UAVs,
p = 0, non-default weights and a hand-computed number.
"""

from __future__ import annotations

import dataclasses
import itertools
import math
from collections.abc import Mapping

import pytest

from planners.allocation import AllocationProblem, benefit_auction, consensus_auction, objective
from planners.model import Level, PathEstimate, Priority, Task, Uav
from planners.pipeline import build_problem
from planners.scenario import load_defaults, parse_scenario

PARAMS = load_defaults()[1]


def spec_total(
    uavs: tuple[int, ...],
    tasks: tuple[int, ...],
    p: Mapping[int, float],
    value: Mapping[int, float],
    cost: Mapping[tuple[int, int], float],
    original: Mapping[int, int | None],
    chi: Mapping[int, int],
    w1: float,
    w2: float,
    bonus: float,
) -> float:
    x = {(i, j): 1 if chi.get(i) == j else 0 for i in uavs for j in tasks}
    total = 0.0
    for j in tasks:
        re_j = 1.0 - math.prod((1.0 - p[i]) ** x[(i, j)] for i in uavs)  # (8)
        r_j = value[j] * re_j  # (7)
        total += w1 * r_j - w2 * sum(x[(i, j)] * cost.get((i, j), 0.0) for i in uavs)  # (6), (5)
    kept = [i for i in uavs if original.get(i) is not None and chi.get(i) == original[i]]
    total += bonus * len(kept)
    return total


UAVS = (1, 2, 3)
TASKS = (10, 20)
P = {1: 0.6, 2: 0.3, 3: 0.0}
VALUE = {10: 100.0, 20: 40.0}
COST = {(1, 10): 0.4, (1, 20): 1.0, (2, 10): 0.9, (2, 20): 0.25, (3, 10): 0.5, (3, 20): 0.7}
ORIGINAL: dict[int, int | None] = {1: 20, 2: 20, 3: None}


def problem(params: object = PARAMS) -> AllocationProblem:
    return AllocationProblem(
        uavs=UAVS,
        tasks=TASKS,
        p=P,
        level={1: 0, 2: 1, 3: 3},
        value=VALUE,
        priority={10: Priority.URGENT, 20: Priority.GENERAL},
        cost=COST,
        original=ORIGINAL,
        params=params,  # type: ignore[arg-type]
    )


PARAM_SETS = [
    PARAMS,
    dataclasses.replace(PARAMS, w1=2.5, w2=3.0, retention_bonus=7.0),
    dataclasses.replace(PARAMS, w1=0.5, w2=0.0, retention_bonus=0.0),
]


@pytest.mark.parametrize("params", PARAM_SETS, ids=["defaults", "weights", "no_cost"])
def test_objective_equals_the_spec_on_every_assignment(params: object) -> None:
    pb = problem(params)
    pr = pb.params
    n = 0
    # Every map of UAVs to tasks, covering or not, and partial ones (a UAV left out).
    for choice in itertools.product((None, *TASKS), repeat=len(UAVS)):
        chi = {i: j for i, j in zip(UAVS, choice, strict=True) if j is not None}
        want = spec_total(UAVS, TASKS, P, VALUE, COST, ORIGINAL, chi, pr.w1, pr.w2,
                          pr.retention_bonus)
        assert objective(pb, chi) == pytest.approx(want, abs=1e-12), chi
        n += 1
    assert n == 27


def test_objective_by_hand_with_three_uavs_on_one_task() -> None:
    # w1 = 1, w2 = 10, bonus = 5 (config/defaults.yaml).
    # All three on T10: Re = 1 - 0.4 * 0.7 * 1.0 = 0.72, r = 72;
    # cost 10 * (0.4 + 0.9 + 0.5) = 18; T20 uncovered gives 0; no UAV keeps.
    assert (PARAMS.w1, PARAMS.w2, PARAMS.retention_bonus) == (1.0, 10.0, 5.0)
    assert objective(problem(), {1: 10, 2: 10, 3: 10}) == pytest.approx(72.0 - 18.0)
    # U1, U2 on T20 (both keep: 2 bonuses), U3 on T10 with p = 0:
    # T20: Re = 1 - 0.4 * 0.7 = 0.72 -> 28.8, cost 10 * 1.25; T10: Re = 0, cost 5.
    assert objective(problem(), {1: 20, 2: 20, 3: 10}) == pytest.approx(
        28.8 - 12.5 - 5.0 + 10.0
    )


def test_auction_results_carry_the_spec_objective() -> None:
    pb = problem()
    for res in (benefit_auction(pb), benefit_auction(pb, adjust=False), consensus_auction(pb)):
        want = spec_total(UAVS, TASKS, P, VALUE, COST, ORIGINAL, res.assignment, 1.0, 10.0, 5.0)
        assert res.objective == pytest.approx(want)


@pytest.mark.parametrize(
    ("lambda_sigma", "u_re", "expected"),
    [
        (1.0, 1.0, 1.0 - 1.0 / math.e),
        (1.0, 0.5, 0.3934693402873666),
        (2.0, 0.5, 1.0 - 1.0 / math.e),
        (1.0, 0.0, 0.0),
        (3.0, 0.2, 0.4511883639059736),
    ],
)
def test_completion_probability_is_corrected_8(
    lambda_sigma: float, u_re: float, expected: float
) -> None:
    pr = dataclasses.replace(PARAMS, lambda_sigma=lambda_sigma)
    assert pr.completion_probability(Uav(1, (0.0, 0.0), None, reliability=u_re)) == pytest.approx(
        expected, rel=1e-12
    )


def test_build_problem_costs_and_chances_follow_9_10_and_8() -> None:
    """C_ij = c1 * l_ij / L_max(i), L_max over every task U_i evaluated (10), even
    one out of its range; p_i from U_re; unreachable pairs carry no cost."""
    sc = parse_scenario(
        {
            "comm_radius_m": 600,
            "uavs": [
                {"id": 1, "position_m": [0, 0], "task": 1, "reliability": 0.8},
                {"id": 2, "position_m": [10, 0], "task": 2},
            ],
            "tasks": [
                {"id": 1, "position_m": [0, 100], "priority": "urgent"},
                {"id": 2, "position_m": [0, 200], "priority": "general"},
            ],
            "params": {"c1": 2.0, "lambda_sigma": 0.7},
        }
    )
    u1 = Uav(1, (0.0, 0.0), 1, reliability=0.8)
    u2 = Uav(2, (10.0, 0.0), 2, level=Level.MINOR, range_m=500.0, reliability=0.5)
    tasks = [Task(1, (0.0, 100.0), Priority.URGENT, 100.0), Task(2, (0.0, 200.0),
                                                                 Priority.GENERAL, 40.0)]
    est = {
        (1, 1): PathEstimate(300.0),
        (1, 2): PathEstimate(1200.0),
        (2, 1): PathEstimate(800.0),  # beyond U2's 500 m: evaluated, not reachable
        (2, 2): PathEstimate(400.0),
    }
    online, kept, _, pb = build_problem([u1, u2], tasks, sc, est)
    assert online == (1, 2) and kept == (1, 2)
    assert dict(pb.cost) == pytest.approx(
        {(1, 1): 2.0 * 300 / 1200, (1, 2): 2.0 * 1200 / 1200, (2, 2): 2.0 * 400 / 800}
    )
    assert dict(pb.p) == pytest.approx({1: 1 - math.exp(-0.7 * 0.8), 2: 1 - math.exp(-0.7 * 0.5)})
    assert dict(pb.value) == {1: 100.0, 2: 40.0}
    assert dict(pb.level) == {1: 0, 2: 1}
    assert dict(pb.original) == {1: 1, 2: 2}
    chi = {1: 1, 2: 2}
    want = spec_total((1, 2), (1, 2), pb.p, {1: 100.0, 2: 40.0}, pb.cost, {1: 1, 2: 2}, chi,
                      PARAMS.w1, PARAMS.w2, PARAMS.retention_bonus)
    assert objective(pb, chi) == pytest.approx(want)
