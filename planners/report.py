"""The replanning result as plain data (the JSON of DESIGN.md) and as a table."""

from __future__ import annotations

from typing import Any

from planners.model import FaultType, Scenario
from planners.pipeline import ReplanResult


def fault_label(fault: str | None, level: str) -> str:
    """The `fault` column of every table: "healthy", or type and level ("AF minor")."""
    return "healthy" if fault is None else f"{fault} {level}"


def task_completion_rate(scenario: Scenario, result: ReplanResult) -> float:
    """Share of the scenario's tasks that still have a UAV after replanning."""
    if not scenario.tasks:
        return 1.0
    after = {t for t in result.final_task.values() if t is not None}
    return len(after & {t.id for t in scenario.tasks}) / len(scenario.tasks)


def to_dict(scenario: Scenario, result: ReplanResult) -> dict[str, Any]:
    centre_of = {i: p.subsystem.centre for p in result.plans for i in p.subsystem.members}
    uavs = {
        str(u.id): {
            "initial_task": u.task,
            "final_task": result.final_task[u.id],
            "note": result.note(u.id),
            "fault": None if u.fault_type is None else u.fault_type.value,
            "level": u.level.label,
            "range_m": None if u.fault_type is FaultType.NF else round(u.range_m, 3),
            "subsystem": centre_of.get(u.id),
        }
        for u in result.uavs
    }
    allocations = []
    for p in result.plans:
        if not p.tasks:
            continue  # a subsystem without tasks (paper 4.1) has nothing to allocate
        allocations.append(
            {
                "centre": p.subsystem.centre,
                "mode": p.mode.value,
                "method": p.result.method,
                "online": list(p.online),
                "tasks": list(p.tasks),
                "kept_tasks": list(p.kept),
                "dropped_tasks": [t for t in p.tasks if t not in p.kept],
                "assignment": {str(i): j for i, j in sorted(p.result.assignment.items())},
                "objective": round(p.result.objective, 6),
                "exact_objective": None if p.exact is None else round(p.exact.objective, 6),
                "exact_note": p.exact_note,
                "rounds": p.result.rounds,
                "converged": p.result.converged,
            }
        )
    return {
        "scenario": scenario.name,
        "requesting": list(result.requesting),
        "subsystems": [
            {
                "centre": p.subsystem.centre,
                "members": list(p.subsystem.members),
                "absorbed": list(p.subsystem.absorbed),
            }
            for p in result.plans
        ],
        "uavs": uavs,
        "allocations": allocations,
        "task_completion_rate": round(task_completion_rate(scenario, result), 6),
        "total_objective": round(sum(p.result.objective for p in result.plans if p.tasks), 6),
    }


def format_table(data: dict[str, Any]) -> str:
    """Human table like the paper's Table 8, then the subsystems."""

    def task(t: int | None) -> str:
        return "-" if t is None else f"T{t}"

    lines = [
        f"scenario {data['scenario']}",
        "",
        f"{'UAV':>5}  {'fault':<12} {'initial':>7} {'replanned':>9}  note",
    ]
    for uid, u in sorted(data["uavs"].items(), key=lambda kv: int(kv[0])):
        if u["subsystem"] is None and u["initial_task"] is None:
            continue  # bystanders without tasks (paper 4.1) would only add noise
        fault = fault_label(u["fault"], u["level"])
        lines.append(
            f"{'U' + uid:>5}  {fault:<12} {task(u['initial_task']):>7} "
            f"{task(u['final_task']):>9}  {u['note']}"
        )
    lines += ["", f"subsystems ({len(data['subsystems'])}):"]
    for s in data["subsystems"]:
        lines.append(f"  centre U{s['centre']}: " + ", ".join(f"U{m}" for m in s["members"]))
    for a in data["allocations"]:
        exact = "n/a" if a["exact_objective"] is None else f"{a['exact_objective']:.3f}"
        lines.append(
            f"  allocation U{a['centre']}: {a['method']} ({a['mode']}), rounds {a['rounds']}, "
            f"objective {a['objective']:.3f}, exact {exact}"
            + (
                f", dropped {', '.join(f'T{t}' for t in a['dropped_tasks'])}"
                if a["dropped_tasks"]
                else ""
            )
        )
    lines.append(f"task completion rate {100 * data['task_completion_rate']:.0f} %")
    return "\n".join(lines)
