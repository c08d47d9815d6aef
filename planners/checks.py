"""Geometry checks of a scenario: points inside an obstacle or its margin, or outside the area.

Pure. Each issue names the scenario key the way load errors do
(`uavs[3].position_m`, `tasks[0].position_m`, `obstacles[2]`, numbered as in
the file) and says what follows from it for the offline planner. The
closed loop refuses a scenario with an issue on a point it flies from or to
(the launch points and the tasks); `uav-replan plan` warns; `uav-replan
check` lists them all.
"""

from __future__ import annotations

from dataclasses import dataclass

from planners.model import Point, Scenario, distance
from planners.paths import PathOptions


@dataclass(frozen=True)
class GeometryIssue:
    key: str  # e.g. "uavs[3].position_m"
    problem: str  # e.g. "inside obstacles[0]"
    consequence: str  # what the planner does about it
    flown: bool  # a point the closed loop flies from or to

    def __str__(self) -> str:
        return f"{self.key}: {self.problem}"


def _fmt(p: Point) -> str:
    return f"({p[0]:.1f}, {p[1]:.1f})"


def geometry_issues(scenario: Scenario, margin_m: float | None = None) -> list[GeometryIssue]:
    """Every UAV position, launch point and task checked against the field."""
    margin = PathOptions().safety_margin_m if margin_m is None else margin_m
    starts = scenario.starts or {}
    points: list[tuple[str, Point, str, bool]] = []  # key, point, what, flown
    for n, u in enumerate(scenario.uavs):
        if u.position is not None:
            points.append((f"uavs[{n}].position_m", u.position, "uav", u.id not in starts))
        if u.id in starts:
            points.append((f"uavs[{n}].start_m", starts[u.id], "start", True))
    for n, t in enumerate(scenario.tasks):
        points.append((f"tasks[{n}].position_m", t.position, "task", True))
    out = []
    for key, p, what, flown in points:
        for k, o in enumerate(scenario.obstacles):
            d = distance(p, o.center)
            if d < o.radius:
                problem = f"{_fmt(p)} inside obstacles[{k}]"
                consequence = {
                    "task": "no path reaches it: the task is dropped",
                    "uav": "no path leaves it: the UAV reaches no task and exits if it replans",
                    "start": "the vehicle would take off inside an obstacle",
                }[what]
            elif d < o.radius + margin:
                problem = (
                    f"{_fmt(p)} within the {margin:g} m safety margin of obstacles[{k}] "
                    f"({d - o.radius:.1f} m from it)"
                )
                consequence = "paths there pass closer than the margin"
            else:
                continue
            out.append(GeometryIssue(key, problem, consequence, flown))
        if scenario.area_m is not None:
            w, h = scenario.area_m
            if not (0.0 <= p[0] <= w and 0.0 <= p[1] <= h):
                problem = f"{_fmt(p)} outside the area (0, 0)-({w:g}, {h:g})"
                out.append(GeometryIssue(key, problem, "no path reaches or leaves it", flown))
    return out
