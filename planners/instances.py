"""Seeded random allocation instances for property tests and benchmarks.

One subsystem at a time: UAVs and tasks on a 2500 m field, random fault
types and levels, ranges, priorities and values, path lengths the straight
line times a random detour factor (as obstacle-aware estimates are).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from planners.allocation import AllocationProblem, Mode
from planners.model import (
    Fault,
    FaultType,
    Level,
    PathEstimate,
    Priority,
    Scenario,
    Task,
    Uav,
    distance,
)
from planners.pipeline import build_problem
from planners.scenario import load_defaults


def random_subsystem(
    rng: np.random.Generator,
    *,
    n_uavs: tuple[int, int] = (2, 8),
    n_tasks: tuple[int, int] = (1, 6),
    field_m: float = 2500.0,
) -> tuple[list[Uav], list[Task], Scenario, dict[tuple[int, int], PathEstimate]]:
    radius, params = load_defaults()
    n = int(rng.integers(n_uavs[0], n_uavs[1] + 1))
    m = int(rng.integers(n_tasks[0], n_tasks[1] + 1))
    tasks = []
    for j in range(1, m + 1):
        prio = Priority(int(rng.integers(1, 4)))
        value = float(params.value[prio]) if rng.random() < 0.5 else float(rng.integers(10, 101))
        tasks.append(
            Task(j, (float(rng.uniform(0, field_m)), float(rng.uniform(0, field_m))), prio, value)
        )
    uavs = []
    for i in range(1, n + 1):
        pos = (float(rng.uniform(0, field_m)), float(rng.uniform(0, field_m)))
        task = int(rng.integers(1, m + 1))
        level = Level(int(rng.integers(0, 4)))
        ftype = None
        rng_m = params.healthy_range_m
        if level is not Level.HEALTHY:
            ftype = FaultType.NF if rng.random() < 0.25 else FaultType.AF
            rng_m = 0.0 if ftype is FaultType.NF else float(rng.uniform(200, 2500))
        uavs.append(Uav(i, pos, task, level, ftype, rng_m, params.reliability[level]))
    estimates = {}
    for u in uavs:
        assert u.position is not None
        for t in tasks:
            detour = 1.0 + float(rng.uniform(0.0, 0.3))
            estimates[(u.id, t.id)] = PathEstimate(distance(u.position, t.position) * detour)
    scenario = Scenario("random", radius, tuple(uavs), tuple(tasks), (), (), params)
    return uavs, tasks, scenario, estimates


def random_problem(
    rng: np.random.Generator, **kw: tuple[int, int]
) -> tuple[Mode, AllocationProblem]:
    uavs, tasks, scenario, estimates = random_subsystem(rng, **kw)  # type: ignore[arg-type]
    _, _, mode, problem = build_problem(uavs, tasks, scenario, estimates)
    return mode, problem


def random_fleet(
    rng: np.random.Generator,
    n_uavs: int,
    *,
    fault_share: float = 0.15,
    comm_radius_m: float = 500.0,
    density_per_km2: float = 100 / 16.0,
) -> Scenario:
    """A whole fleet on an obstacle-free field at the paper's 4.1 density.

    The paper's 4.1 case has 100 UAVs on about 4 km x 4 km with R = 500 m;
    bigger fleets keep that density, so subsystems stay the same size and
    the work per subsystem stays constant. One task per two UAVs, each UAV
    on a task near it; `fault_share` of the UAVs get a random fault.
    """
    _, params = load_defaults()
    side = 1000.0 * float(np.sqrt(n_uavs / density_per_km2))
    n_tasks = max(1, n_uavs // 2)
    tpos = rng.uniform(0, side, (n_tasks, 2))
    prio = rng.integers(1, 4, n_tasks)
    tasks = tuple(
        Task(
            j + 1,
            (float(tpos[j, 0]), float(tpos[j, 1])),
            Priority(int(prio[j])),
            float(params.value[Priority(int(prio[j]))]),
        )
        for j in range(n_tasks)
    )
    upos = rng.uniform(0, side, (n_uavs, 2))
    # each UAV flies to one of the tasks in the grid cell around it (or any)
    cell = 1500.0
    buckets: dict[tuple[int, int], list[int]] = {}
    for j in range(n_tasks):
        buckets.setdefault((int(tpos[j, 0] // cell), int(tpos[j, 1] // cell)), []).append(j + 1)
    uavs = []
    for i in range(n_uavs):
        x, y = float(upos[i, 0]), float(upos[i, 1])
        near = buckets.get((int(x // cell), int(y // cell))) or [int(rng.integers(1, n_tasks + 1))]
        uavs.append(
            Uav(
                i + 1,
                (x, y),
                int(near[int(rng.integers(len(near)))]),
                range_m=params.healthy_range_m,
            )
        )
    faulty = rng.choice(n_uavs, size=round(fault_share * n_uavs), replace=False)
    faults = []
    for i in sorted(int(k) + 1 for k in faulty):
        level = Level(int(rng.integers(1, 4)))
        if rng.random() < 0.3:
            faults.append(Fault(i, FaultType.NF, level))
        else:
            faults.append(Fault(i, FaultType.AF, level, float(rng.uniform(100, 1500))))
    return Scenario(
        "random_fleet",
        comm_radius_m,
        tuple(uavs),
        tasks,
        (),
        tuple(faults),
        params,
        area_m=(side, side),
        seed=int(rng.integers(2**31)),
    )


def scenario_mapping(sc: Scenario) -> dict[str, Any]:
    """The scenario as its YAML file would hold it (`load_scenario` reads it back)."""
    out: dict[str, Any] = {"name": sc.name, "comm_radius_m": sc.comm_radius_m, "seed": sc.seed}
    if sc.area_m is not None:
        out["area_m"] = list(sc.area_m)
    out["uavs"] = [
        {"id": u.id, "position_m": list(u.position or ()), "task": u.task} for u in sc.uavs
    ]
    out["tasks"] = [
        {"id": t.id, "position_m": list(t.position), "priority": t.priority.label, "value": t.value}
        for t in sc.tasks
    ]
    out["faults"] = [
        {
            "uav": f.uav,
            "type": f.type.value,
            "level": f.level.label,
            **({} if f.range_m is None else {"range_m": f.range_m}),
            "at_s": f.at_s,
        }
        for f in sc.faults
    ]
    return out
