"""Task reallocation inside one subsystem (SPEC sections 2 and 6).

An `AllocationProblem` holds everything the allocation needs (online UAVs,
kept tasks, completion chances, normalised costs C_ij, original tasks); it is
a plain value, so every agent that holds the same problem computes the same
result. The paper's allocators work on it:

- `benefit_auction`: the many-to-one auction with dynamic benefit adjustment
  (6.1); with `adjust=False` it is the traditional auction baseline;
- `consensus_auction`: the one-to-one auction with consensus coordination and
  repair (6.2).

The exact optimum of the same objective and constraints is `planners.exact`.

Feasible assignment (both modes): every UAV of the problem gets exactly one of
its reachable kept tasks and every kept task gets at least one UAV. The
problem only holds UAVs that reach some kept task; `select_tasks` guarantees a
covering assignment exists.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from enum import Enum

from planners.model import Params, Priority


class AllocationError(RuntimeError):
    """The problem has no feasible assignment (a caller bug: select_tasks prevents it)."""


class Mode(Enum):
    MANY_TO_ONE = "many_to_one"  # online >= tasks: dynamic-benefit auction (6.1)
    ONE_TO_ONE = "one_to_one"  # online < tasks: consensus-coordination auction (6.2)


@dataclass(frozen=True)
class AllocationProblem:
    uavs: tuple[int, ...]  # sorted ids of the UAVs to assign
    tasks: tuple[int, ...]  # kept tasks, sorted by id
    p: Mapping[int, float]  # completion chance p_i of (8)
    level: Mapping[int, int]  # fault level 0..3 (6.2 tie-break)
    value: Mapping[int, float]  # value_j
    priority: Mapping[int, Priority]
    cost: Mapping[tuple[int, int], float]  # C_ij for reachable pairs only
    original: Mapping[int, int | None]
    params: Params
    feasible: Mapping[int, tuple[int, ...]] = field(init=False)

    def __post_init__(self) -> None:
        kept = set(self.tasks)
        feas = {
            i: tuple(sorted((j for j in kept if (i, j) in self.cost), key=self.task_rank))
            for i in self.uavs
        }
        object.__setattr__(self, "feasible", feas)

    def task_rank(self, j: int) -> tuple[int, float, int]:
        return (-int(self.priority[j]), -self.value[j], j)

    def bonus(self, i: int, j: int) -> float:
        return self.params.retention_bonus if self.original.get(i) == j else 0.0

    def score(self, i: int, j: int, benefit: float) -> float:
        """a_ij of the auctions: w1 * b_j * p_i - w2 * C_ij (+ retention bonus)."""
        pr = self.params
        return pr.w1 * benefit * self.p[i] - pr.w2 * self.cost[(i, j)] + self.bonus(i, j)


def objective(problem: AllocationProblem, assignment: Mapping[int, int]) -> float:
    """R_total of (5)-(8) plus the retention bonus, over the kept tasks."""
    pr = problem.params
    residual = {j: 1.0 for j in problem.tasks}
    total = 0.0
    for i, j in assignment.items():
        residual[j] *= 1.0 - problem.p[i]
        total += -pr.w2 * problem.cost[(i, j)] + problem.bonus(i, j)
    for j in problem.tasks:
        total += pr.w1 * problem.value[j] * (1.0 - residual[j])
    return total


def is_feasible(problem: AllocationProblem, assignment: Mapping[int, int]) -> bool:
    if set(assignment) != set(problem.uavs):
        return False
    if any(j not in problem.feasible[i] for i, j in assignment.items()):
        return False
    return set(assignment.values()) == set(problem.tasks)


# --- matching (task selection and repair) ---------------------------------


def max_matching(
    uavs: Sequence[int], reach: Mapping[int, Sequence[int]], start: Mapping[int, int] | None = None
) -> dict[int, int]:
    """Maximum bipartite matching task -> uav by augmenting paths (Kuhn).

    Starting from `start` (task -> uav) keeps those pairs matched unless an
    augmenting path must move them; deterministic in the order of `uavs` and
    of each `reach` list.
    """
    match: dict[int, int] = dict(start or {})
    by_uav = {u: t for t, u in match.items()}

    def augment(u: int, seen: set[int]) -> bool:
        for t in reach[u]:
            if t in seen:
                continue
            seen.add(t)
            if t not in match or augment(match[t], seen):
                old = by_uav.get(u)
                if old is not None and match.get(old) == u:
                    del match[old]
                match[t] = u
                by_uav[u] = t
                return True
        return False

    for u in uavs:
        if u not in by_uav:
            augment(u, set())
    return match


def select_tasks(
    uavs: Sequence[int],
    reach: Mapping[int, Sequence[int]],
    tasks: Sequence[int],
    rank: Mapping[int, tuple[int, float, int]],
) -> list[int]:
    """Kept tasks: in priority order, keep a task if the kept set stays matchable.

    Matchable task sets are the independent sets of a transversal matroid, so
    this greedy yields a maximum set and, among those, the best by priority,
    then value, then id (SPEC section 6). Tasks nobody reaches never enter.
    """
    kept: list[int] = []
    for t in sorted(tasks, key=lambda t: rank[t]):
        trial = set(kept) | {t}
        sub = {u: [x for x in reach[u] if x in trial] for u in uavs}
        if len(max_matching(uavs, sub)) == len(trial):
            kept.append(t)
    return sorted(kept)


def complete_assignment(problem: AllocationProblem, partial: Mapping[int, int]) -> dict[int, int]:
    """Repair: cover every kept task, then give each UAV left over its best task.

    Augmenting paths from the partial assignment move as few UAVs as needed;
    leftover UAVs join the task that raises the objective most (marginal gain
    of the parallel-reliability model), a deterministic greedy.
    """
    # Seed the matching with one UAV per task from the partial assignment.
    seed: dict[int, int] = {}
    for i in problem.uavs:
        j = partial.get(i)
        if j is not None and j in problem.feasible[i] and j not in seed:
            seed[j] = i
    match = max_matching(problem.uavs, problem.feasible, seed)
    if len(match) < len(problem.tasks):
        raise AllocationError("no assignment covers every kept task")
    out = {i: j for j, i in match.items()}
    residual = {j: 1.0 for j in problem.tasks}
    for i, j in out.items():
        residual[j] *= 1.0 - problem.p[i]
    pr = problem.params
    for i in problem.uavs:
        if i in out:
            continue
        prefer = partial.get(i)

        def gain(j: int, i: int = i) -> float:
            return (
                pr.w1 * problem.value[j] * problem.p[i] * residual[j]
                - pr.w2 * problem.cost[(i, j)]
                + problem.bonus(i, j)
            )

        choices = problem.feasible[i]
        j = (
            prefer
            if prefer in choices
            else max(choices, key=lambda j: (gain(j), -choices.index(j)))
        )
        out[i] = j
        residual[j] *= 1.0 - problem.p[i]
    return out


# --- auctions ---------------------------------------------------------------


@dataclass(frozen=True)
class AllocationResult:
    assignment: Mapping[int, int]  # uav -> task
    objective: float
    rounds: int
    converged: bool  # False when the round cap was hit and repair finished the job
    method: str


def _adjust(
    problem: AllocationProblem, benefit: dict[int, float], counts: Mapping[int, int], n_online: int
) -> None:
    """Benefit adjustment (12) of the tasks in `counts`; benefits stay in [0, b_max]."""
    pr = problem.params
    for j in counts:
        nk = counts.get(j, 0)
        prio = problem.priority[j]
        if nk == 0:
            benefit[j] += pr.alpha_up[prio] * (1.0 / n_online) * (pr.b_max - benefit[j])
        elif nk > 1:
            benefit[j] -= pr.alpha_down[prio] * ((nk - 1) / n_online) * (pr.b_max - benefit[j])
            benefit[j] = max(benefit[j], 0.0)


def benefit_auction(problem: AllocationProblem, *, adjust: bool = True) -> AllocationResult:
    """Many-to-one auction (6.1); `adjust=False` is the traditional auction.

    Every UAV bids every round. A UAV whose bid set a task's current price
    (its holder) stands by that bid; every other UAV bids on its best-net
    task, raising the price by (best net - second net) + epsilon; bidders of
    one task settle on the highest bid, whose UAV becomes the holder. The
    round in which every kept task has a bidder gives the assignment.

    Standing bids matter: if holders re-bid like everyone else, each winner
    is left indifferent minus epsilon and two UAVs can swap tasks in lockstep
    forever (seen on the paper's 4.2.2 case), the known failure of fully
    synchronous auctions.
    """
    pr = problem.params
    name = "dynamic_benefit_auction" if adjust else "traditional_auction"
    if not problem.uavs:
        return AllocationResult({}, objective(problem, {}), 0, True, name)
    benefit = {j: problem.value[j] for j in problem.tasks}
    price = {j: 0.0 for j in problem.tasks}
    holder: dict[int, int] = {}  # task -> UAV whose bid set its price
    n = len(problem.uavs)
    bids: dict[int, int] = {}
    for rnd in range(1, pr.max_rounds + 1):
        held = {i: j for j, i in holder.items()}
        bids = {}
        best_bid: dict[int, tuple[float, int]] = {}  # task -> (amount, -uav)
        for i in problem.uavs:
            if i in held:
                bids[i] = held[i]
                continue
            # feasible[i] is in task-rank order, so max() breaks net ties by rank.
            nets = [(problem.score(i, j, benefit[j]) - price[j], j) for j in problem.feasible[i]]
            best_net, best = max(nets, key=lambda t: t[0])
            second = max((v for v, j in nets if j != best), default=best_net)
            bids[i] = best
            offer = (price[best] + (best_net - second) + pr.epsilon, -i)
            best_bid[best] = max(best_bid.get(best, offer), offer)
        for j, (amount, neg_i) in best_bid.items():
            price[j], holder[j] = amount, -neg_i
        counts = {j: 0 for j in problem.tasks}
        for j in bids.values():
            counts[j] += 1
        if all(counts[j] > 0 for j in problem.tasks):
            return AllocationResult(bids, objective(problem, bids), rnd, True, name)
        if adjust:
            _adjust(problem, benefit, counts, n)
    final = complete_assignment(problem, bids)
    return AllocationResult(final, objective(problem, final), pr.max_rounds, False, name)


def consensus_auction(problem: AllocationProblem) -> AllocationResult:
    """One-to-one auction with consensus coordination and repair (6.2).

    Each round every unassigned UAV bids on its best unassigned task by a_ij;
    a task bid by several goes to the higher fault level, then the higher
    a_ij, then the lower id. Winners leave; unbid tasks raise their benefit.
    Each round assigns at least one UAV, so rounds <= number of UAVs.
    """
    benefit = {j: problem.value[j] for j in problem.tasks}
    open_tasks = set(problem.tasks)
    assigned: dict[int, int] = {}
    n = max(len(problem.uavs), 1)
    rounds = 0
    while open_tasks:
        bidders: dict[int, list[tuple[int, float]]] = {}
        for i in problem.uavs:
            if i in assigned:
                continue
            options = [j for j in problem.feasible[i] if j in open_tasks]
            if not options:
                continue
            j = max(options, key=lambda j: problem.score(i, j, benefit[j]))
            bidders.setdefault(j, []).append((i, problem.score(i, j, benefit[j])))
        if not bidders:
            break
        rounds += 1
        for j, bs in bidders.items():
            winner, _ = max(bs, key=lambda b: (problem.level[b[0]], b[1], -b[0]))
            assigned[winner] = j
            open_tasks.discard(j)
        # Tasks still open were bid by nobody this round: raise their benefit.
        _adjust(problem, benefit, {j: 0 for j in sorted(open_tasks)}, n)
        if len(assigned) == len(problem.uavs):
            break
    final = complete_assignment(problem, assigned)
    repaired = final != assigned
    return AllocationResult(
        final, objective(problem, final), rounds, not repaired, "consensus_auction"
    )
