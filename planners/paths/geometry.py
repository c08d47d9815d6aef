"""Exact plane geometry shared by the planners: circles, segments, areas.

Collision means entering the open disc: a segment that touches a circle is
valid, up to `TOL` metres of rounding.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import NamedTuple

from planners.model import Obstacle, Point

from .errors import GoalInObstacle, OutsideArea, StartInObstacle, at

Area = tuple[float, float, float, float]  # xmin, ymin, xmax, ymax in metres

TOL = 1e-6  # metres: tangent segments touch their circles up to rounding


class Circle(NamedTuple):
    x: float
    y: float
    r: float


def project_on_segment(p: Point, a: Point, b: Point) -> Point:
    """The point of segment AB nearest to `p`."""
    dx, dy = b[0] - a[0], b[1] - a[1]
    l2 = dx * dx + dy * dy
    t = 0.0 if l2 == 0.0 else max(0.0, min(1.0, ((p[0] - a[0]) * dx + (p[1] - a[1]) * dy) / l2))
    return (a[0] + t * dx, a[1] + t * dy)


def segment_free(a: Point, b: Point, circles: Sequence[Circle], tol: float = TOL) -> bool:
    """True when segment AB enters no open disc (each shrunk by `tol`).

    This is the planners' inner loop (RRT* calls it ~1000 times per query), so
    it rejects circles by bounding box before the projection.
    """
    ax, ay = a
    bx, by = b
    lx, hx = (ax, bx) if ax < bx else (bx, ax)
    ly, hy = (ay, by) if ay < by else (by, ay)
    dx = bx - ax
    dy = by - ay
    l2 = dx * dx + dy * dy
    for cx, cy, r in circles:
        if cx + r <= lx or cx - r >= hx or cy + r <= ly or cy - r >= hy:
            continue
        ex = cx - ax
        ey = cy - ay
        t = ex * dx + ey * dy
        if t <= 0.0:
            px, py = ex, ey
        elif t >= l2:
            px, py = cx - bx, cy - by
        else:
            t /= l2
            px, py = ex - t * dx, ey - t * dy
        rr = r - tol
        if px * px + py * py < rr * rr:
            return False
    return True


def polyline_free(points: Sequence[Point], circles: Sequence[Circle], tol: float = TOL) -> bool:
    return all(segment_free(points[i], points[i + 1], circles, tol) for i in range(len(points) - 1))


def polyline_length(points: Sequence[Point]) -> float:
    return sum(math.dist(points[i], points[i + 1]) for i in range(len(points) - 1))


def turn_angles_deg(points: Sequence[Point]) -> list[float]:
    """Heading change at each intermediate waypoint, degrees in [0, 180]."""
    out: list[float] = []
    for i in range(1, len(points) - 1):
        ux, uy = points[i][0] - points[i - 1][0], points[i][1] - points[i - 1][1]
        vx, vy = points[i + 1][0] - points[i][0], points[i + 1][1] - points[i][1]
        nu, nv = math.hypot(ux, uy), math.hypot(vx, vy)
        if nu == 0.0 or nv == 0.0:
            out.append(0.0)
            continue
        c = max(-1.0, min(1.0, (ux * vx + uy * vy) / (nu * nv)))
        out.append(math.degrees(math.acos(c)))
    return out


def inflate(
    obstacles: Sequence[Obstacle], margin: float, start: Point, goal: Point
) -> tuple[Circle, ...]:
    """Planning circles: each obstacle grown by `margin`, checked against the endpoints.

    Raises StartInObstacle / GoalInObstacle when an endpoint lies in a real
    (closed) disc. An endpoint inside the margin but outside the disc is
    legitimate (the paper's positions do that: a UAV already flies close to an
    obstacle); then that obstacle's margin shrinks to the endpoint's
    clearance, so the path never gets closer to any obstacle than
    min(margin, the clearance it starts or ends with), and every other
    obstacle keeps its full margin.
    """
    out: list[Circle] = []
    for i, o in enumerate(obstacles):
        cx, cy = o.center
        ds = math.hypot(start[0] - cx, start[1] - cy)
        dg = math.hypot(goal[0] - cx, goal[1] - cy)
        if ds <= o.radius:
            raise StartInObstacle(start, i)
        if dg <= o.radius:
            raise GoalInObstacle(goal, i)
        r = o.radius + margin
        for d in (ds, dg):
            if d <= r + TOL:
                # Keep the endpoint strictly outside, by at most a micrometre.
                r = max(o.radius, d - min(1e-6, (d - o.radius) / 2) - 2 * TOL)
        out.append(Circle(cx, cy, r))
    return tuple(out)


def default_area(start: Point, goal: Point, obstacles: Sequence[Obstacle], margin: float) -> Area:
    xs = [start[0], goal[0]]
    ys = [start[1], goal[1]]
    for o in obstacles:
        xs += [o.center[0] - o.radius, o.center[0] + o.radius]
        ys += [o.center[1] - o.radius, o.center[1] + o.radius]
    return (min(xs) - margin, min(ys) - margin, max(xs) + margin, max(ys) + margin)


def check_area(start: Point, goal: Point, area: Area) -> None:
    xmin, ymin, xmax, ymax = area
    if not (xmin < xmax and ymin < ymax):
        raise ValueError(f"empty area {area}")
    for name, p in (("start", start), ("goal", goal)):
        if not (xmin <= p[0] <= xmax and ymin <= p[1] <= ymax):
            raise OutsideArea(f"{name} {at(p)} lies outside the area {area}")

