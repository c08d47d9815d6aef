"""Typed failures of path estimation and refinement.

Every planner in this package raises one of these instead of hanging or
letting an OMPL or numerical exception escape, so the caller (task evaluation,
SPEC section 4) can turn a failure into "this UAV cannot do this task".
"""

from __future__ import annotations

from planners.model import Point


class PathError(Exception):
    """Base of every path failure."""


def at(p: Point) -> str:
    """A point as messages show it: to the decimetre."""
    return f"({p[0]:.1f}, {p[1]:.1f})"


class StartInObstacle(PathError):
    def __init__(self, point: Point, obstacle_index: int) -> None:
        # numbered as in the scenario file
        super().__init__(f"start {at(point)} lies inside obstacles[{obstacle_index}]")
        self.point = point
        self.obstacle_index = obstacle_index


class GoalInObstacle(PathError):
    def __init__(self, point: Point, obstacle_index: int) -> None:
        super().__init__(f"goal {at(point)} lies inside obstacles[{obstacle_index}]")
        self.point = point
        self.obstacle_index = obstacle_index


class OutsideArea(PathError):
    """The start or the goal lies outside the planning area."""


class Unreachable(PathError):
    """No collision-free path was found.

    `proven` is True when the exact tangent graph shows that no path exists
    (the goal is enclosed), False when only the sampling or grid planner's
    budget ran out (raise the iterations, refine the grid or use
    `method="visibility"`).
    """

    def __init__(self, message: str, *, proven: bool) -> None:
        super().__init__(message)
        self.proven = proven


class RangeExceeded(PathError):
    """The best path found is longer than the range the UAV has left (constraint (11))."""

    def __init__(self, length_m: float, range_m: float) -> None:
        super().__init__(f"path of {length_m:.1f} m exceeds the remaining range {range_m:.1f} m")
        self.length_m = length_m
        self.range_m = range_m


class RefineFailed(PathError):
    """PSO found no path meeting the constraints and the start path does not meet them either."""
