"""The allocation rules of SPEC sections 6, 6.1 and 6.2 on cases worked by hand.

Each expected number is computed in the comments from the SPEC's formulas
with config/defaults.yaml's values (w1 = 1, w2 = 10, retention bonus 5,
b_max = 200, epsilon = 0.5, alpha_up urgent/important/general 0.6/0.45/0.3,
alpha_down 0.1/0.2/0.3), never taken from the code's output.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping

import pytest

from planners.allocation import (
    AllocationError,
    AllocationProblem,
    _adjust,
    benefit_auction,
    complete_assignment,
    consensus_auction,
    is_feasible,
    max_matching,
)
from planners.model import Priority
from planners.scenario import load_defaults

PARAMS = load_defaults()[1]
U, IM, G = Priority.URGENT, Priority.IMPORTANT, Priority.GENERAL


def test_the_defaults_these_cases_assume() -> None:
    pr = PARAMS
    assert (pr.w1, pr.w2, pr.retention_bonus, pr.b_max, pr.epsilon) == (1, 10, 5, 200, 0.5)
    assert dict(pr.alpha_up) == {U: 0.6, IM: 0.45, G: 0.3}
    assert dict(pr.alpha_down) == {U: 0.1, IM: 0.2, G: 0.3}


def make(
    uavs: tuple[int, ...],
    tasks: Mapping[int, tuple[Priority, float]],
    p: Mapping[int, float],
    cost: Mapping[tuple[int, int], float],
    *,
    level: Mapping[int, int] | None = None,
    original: Mapping[int, int | None] | None = None,
    **params: object,
) -> AllocationProblem:
    return AllocationProblem(
        uavs=uavs,
        tasks=tuple(sorted(tasks)),
        p=p,
        level=level or dict.fromkeys(uavs, 0),
        value={j: v for j, (_, v) in tasks.items()},
        priority={j: pr for j, (pr, _) in tasks.items()},
        cost=cost,
        original=original or dict.fromkeys(uavs),
        params=dataclasses.replace(PARAMS, **params),  # type: ignore[arg-type]
    )


# --- (12) benefit adjustment ---------------------------------------------------


def test_benefit_adjustment_12_by_hand() -> None:
    pb = make((1,), {10: (U, 100), 20: (G, 40), 30: (IM, 80), 40: (G, 1)}, {1: 1.0}, {})
    benefit = {10: 100.0, 20: 40.0, 30: 80.0, 40: 1.0, 50: 120.0}
    # N = 4 online; T10 unbid, T20 three bidders, T30 one, T40 four; T50 is
    # not in `counts` and does not move.
    _adjust(pb, benefit, {10: 0, 20: 3, 30: 1, 40: 4}, 4)
    assert benefit[10] == pytest.approx(100 + 0.6 * (1 / 4) * (200 - 100))  # 115
    assert benefit[20] == pytest.approx(40 - 0.3 * (2 / 4) * (200 - 40))  # 16
    assert benefit[30] == 80.0  # one bidder: unchanged
    assert benefit[40] == 0.0  # 1 - 0.3 * 3/4 * 199 < 0: floored at 0
    assert benefit[50] == 120.0
    benefit = {20: 40.0}
    _adjust(pb, benefit, {20: 2}, 4)
    assert benefit[20] == pytest.approx(40 - 0.3 * (1 / 4) * 160)  # 28: two bidders


# --- a_ij, feasibility, ranks ---------------------------------------------------------


def test_score_and_feasible_order() -> None:
    pb = make(
        (1, 2),
        {10: (G, 40), 20: (U, 90), 30: (G, 60), 40: (U, 90)},
        {1: 0.5, 2: 0.8},
        {(1, 10): 0.3, (1, 20): 0.5, (1, 30): 0.1, (1, 40): 0.2, (2, 30): 0.7},
        original={1: 30, 2: None},
    )
    # a_ij = w1 * b_j * p_i - w2 * C_ij (+ 5 on the original task)
    assert pb.score(1, 10, 40.0) == pytest.approx(20 - 3)
    assert pb.score(1, 30, 70.0) == pytest.approx(35 - 1 + 5)
    assert pb.score(2, 30, 60.0) == pytest.approx(48 - 7)
    # reachable tasks by priority desc, value desc, id asc
    assert pb.feasible == {1: (20, 40, 30, 10), 2: (30,)}


def test_is_feasible_by_hand() -> None:
    pb = make((1, 2), {10: (U, 100), 20: (G, 40)}, {1: 0.5, 2: 0.5},
              {(1, 10): 0.1, (1, 20): 0.1, (2, 20): 0.1})
    assert is_feasible(pb, {1: 10, 2: 20})
    assert not is_feasible(pb, {1: 10})  # U2 left out
    assert not is_feasible(pb, {1: 10, 2: 20, 3: 20})  # a UAV not in the problem
    assert not is_feasible(pb, {1: 20, 2: 10})  # U2 cannot reach T10
    assert not is_feasible(pb, {1: 20, 2: 20})  # T10 uncovered


def test_max_matching_augments_and_keeps_its_start() -> None:
    # U1 reaches 10 and 20, U2 only 10: U2 gets 10 only by moving U1 to 20.
    assert max_matching([1, 2], {1: [10, 20], 2: [10]}) == {10: 2, 20: 1}
    assert max_matching([1, 2, 3], {1: [10], 2: [10], 3: [10, 20]}, {20: 3}) == {20: 3, 10: 1}
    # A chain of three moves: 4 -> 10 displaces 1 -> 20 displaces 2 -> 30 displaces 3 -> 40.
    got = max_matching([1, 2, 3, 4], {1: [10, 20], 2: [20, 30], 3: [30, 40], 4: [10]},
                       {10: 1, 20: 2, 30: 3})
    assert got == {10: 4, 20: 1, 30: 2, 40: 3}


# --- repair -------------------------------------------------------------------


def test_repair_covers_then_gives_leftovers_their_best_marginal_gain() -> None:
    # U1 only reaches T10, U2 only T20: they cover the tasks. Leftovers U3
    # (p 0.72) then U4 (p 0.5), equal costs 0.1 (10 * 0.1 = 1):
    #   U3: T10 100 * 0.72 * (1 - 0.9) - 1 = 6.2, T20 40 * 0.72 * 0.8 - 1 = 22.04 -> T20
    #   T20's residual becomes 0.8 * 0.28 = 0.224
    #   U4: T10 100 * 0.5 * 0.1 - 1 = 4, T20 40 * 0.5 * 0.224 - 1 = 3.48 -> T10
    pb = make(
        (1, 2, 3, 4), {10: (U, 100), 20: (G, 40)}, {1: 0.9, 2: 0.2, 3: 0.72, 4: 0.5},
        {(1, 10): 0.1, (2, 20): 0.1, (3, 10): 0.1, (3, 20): 0.1, (4, 10): 0.1, (4, 20): 0.1},
    )
    assert complete_assignment(pb, {}) == {1: 10, 2: 20, 3: 20, 4: 10}
    # A leftover keeps the task the auction gave it when it can reach it.
    assert complete_assignment(pb, {4: 20}) == {1: 10, 2: 20, 3: 20, 4: 20}
    # U3, left over, keeps the auction's T10 although T20 would gain more; U4
    # then weighs T10 at 100 * 0.5 * (0.1 * 0.28) - 1 = 0.4 against T20 at 15.
    assert complete_assignment(pb, {1: 10, 2: 20, 3: 10}) == {1: 10, 2: 20, 3: 10, 4: 20}
    # An unreachable task in the partial assignment is not kept.
    assert complete_assignment(pb, {1: 20, 2: 10}) == {1: 10, 2: 20, 3: 20, 4: 10}


def test_repair_gain_weighs_cost_and_retention() -> None:
    # U3 alone left over: T10 gain 100 * 0.5 * 0.1 - 0 = 5, T20 40 * 0.5 * 0.8 - 12 = 4.
    base = dict(uavs=(1, 2, 3), tasks={10: (U, 100.0), 20: (G, 40.0)}, p={1: 0.9, 2: 0.2, 3: 0.5},
                cost={(1, 10): 0.0, (2, 20): 0.0, (3, 10): 0.0, (3, 20): 1.2})
    assert complete_assignment(make(**base), {}) == {1: 10, 2: 20, 3: 10}  # type: ignore[arg-type]
    # T20 as U3's original task: 4 + 5 = 9 > 5.
    kept = make(**base, original={1: None, 2: None, 3: 20})  # type: ignore[arg-type]
    assert complete_assignment(kept, {})[3] == 20


def test_repair_tie_goes_to_the_higher_ranked_task() -> None:
    # Equal values, chances and costs: U3's gains tie; urgent T20 ranks first.
    pb = make((1, 2, 3), {10: (G, 100), 20: (U, 100)}, {1: 0.5, 2: 0.5, 3: 0.5},
              {(1, 10): 0.1, (2, 20): 0.1, (3, 10): 0.1, (3, 20): 0.1})
    assert complete_assignment(pb, {})[3] == 20


def test_repair_without_a_cover_is_an_allocation_error() -> None:
    pb = make((1, 2), {10: (U, 100), 20: (G, 40)}, {1: 0.5, 2: 0.5}, {(1, 10): 0.1, (2, 10): 0.1})
    with pytest.raises(AllocationError, match=r"^no assignment covers every kept task$"):
        complete_assignment(pb, {})


# --- 6.1 auction, stepped by hand ------------------------------------------------


def two_round_problem(**params: object) -> AllocationProblem:
    # p = 0.5 both, no costs: a_ij = 0.5 * b_j.
    return make((1, 2), {10: (U, 100), 20: (G, 40)}, {1: 0.5, 2: 0.5},
                {(1, 10): 0.0, (1, 20): 0.0, (2, 10): 0.0, (2, 20): 0.0}, **params)


def test_dynamic_auction_two_rounds_by_hand() -> None:
    # Round 1: nets 50 / 20 for both; both bid T10 with 0 + 30 + 0.5; equal
    # offers go to the lower id: U1 holds T10 at 30.5. T20 has no bidder:
    # b20 = 40 + 0.3 * 1/2 * 160 = 64, b10 = 100 - 0.1 * 1/2 * 100 = 95.
    # Round 2: U1 stands; U2: T10 47.5 - 30.5 = 17, T20 32: bids T20. Done.
    res = benefit_auction(two_round_problem())
    assert dict(res.assignment) == {1: 10, 2: 20}
    assert (res.rounds, res.converged, res.method) == (2, True, "dynamic_benefit_auction")
    assert res.objective == pytest.approx(100 * 0.5 + 40 * 0.5)


def test_two_rounds_fit_a_cap_of_two() -> None:
    res = benefit_auction(two_round_problem(max_rounds=2))
    assert (dict(res.assignment), res.rounds, res.converged) == ({1: 10, 2: 20}, 2, True)


def test_traditional_auction_two_rounds_by_hand() -> None:
    # Round 2 without adjustment: U2's T10 net 50 - 30.5 = 19.5 < 20 for T20.
    res = benefit_auction(two_round_problem(), adjust=False)
    assert dict(res.assignment) == {1: 10, 2: 20}
    assert (res.rounds, res.converged, res.method) == (2, True, "traditional_auction")


def test_auction_hands_its_last_bids_to_the_repair_at_the_round_cap() -> None:
    res = benefit_auction(two_round_problem(max_rounds=1))
    # Round 1's bids {1: 10, 2: 10} leave T20 empty. Repair seeds T10 with U1;
    # U2 tries its best-ranked task T10 first and the augmenting path moves U1
    # to T20.
    assert dict(res.assignment) == {1: 20, 2: 10}
    assert (res.rounds, res.converged, res.method) == (1, False, "dynamic_benefit_auction")
    assert res.objective == pytest.approx(100 * 0.5 + 40 * 0.5)
    trad = benefit_auction(two_round_problem(max_rounds=1), adjust=False)
    assert (trad.rounds, trad.converged, trad.method) == (1, False, "traditional_auction")
    assert dict(trad.assignment) == {1: 20, 2: 10}


def test_auction_on_no_uavs() -> None:
    pb = make((), {}, {}, {})
    res = benefit_auction(pb)
    assert (dict(res.assignment), res.objective, res.rounds, res.converged, res.method) == (
        {}, 0.0, 0, True, "dynamic_benefit_auction")


def test_one_round_when_the_first_bids_cover_every_task() -> None:
    pb = make((1, 2), {10: (U, 100), 20: (G, 40)}, {1: 0.5, 2: 0.5},
              {(1, 10): 0.0, (2, 20): 0.0})
    res = benefit_auction(pb)
    assert (dict(res.assignment), res.rounds, res.converged) == ({1: 10, 2: 20}, 1, True)


# --- 6.2 consensus auction ----------------------------------------------------------


def test_consensus_two_rounds_by_hand() -> None:
    # Round 1: both bid T10 (a = 50 against 20); U2 has the higher level and
    # wins it. Round 2: U1 bids the only open task, T20.
    pb = two_round_problem(level={1: 0, 2: 2})
    res = consensus_auction(pb)
    assert dict(res.assignment) == {1: 20, 2: 10}
    assert (res.rounds, res.converged, res.method) == (2, True, "consensus_auction")
    assert res.objective == pytest.approx(100 * 0.5 + 40 * 0.5)


def test_consensus_winner_with_the_lower_id_leaves_the_others_bidding() -> None:
    # As above with the levels swapped: U1 wins T10, U2 still bids in round 2.
    res = consensus_auction(two_round_problem(level={1: 2, 2: 0}))
    assert dict(res.assignment) == {1: 10, 2: 20}
    assert (res.rounds, res.converged) == (2, True)


def test_consensus_repair_is_reported() -> None:
    # U1 wins T10 in round 1 (lower id on equal level and score); U2 reaches
    # only T10: stranded, the repair moves U1 to T20 and reports it.
    pb = make((1, 2), {10: (U, 100), 20: (G, 40)}, {1: 0.5, 2: 0.5},
              {(1, 10): 0.0, (1, 20): 0.0, (2, 10): 0.0})
    res = consensus_auction(pb)
    assert dict(res.assignment) == {1: 20, 2: 10}
    assert (res.rounds, res.converged) == (1, False)
