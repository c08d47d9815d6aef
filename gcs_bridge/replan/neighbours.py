"""Who an agent hears, and its communication circle (SPEC section 3), from beacons.

A beacon carries the sender's evaluation position and its velocity. A beacon
is up to a period old, and a sped-up vehicle covers tens of metres in that
time: judged from the beacon's own position, a UAV near R would be counted
in a circle while the radio, which judges the positions at transmission, no
longer lets it hear the request. So positions are carried forward to `now`
at the beacon's velocity, and a neighbour counts in the circle only if it is
within R now and still `horizon_s` later: a link that breaks before the
session ends loses the member's join or estimates, and the subsystem then
waits out a window without it. (The paper takes its circles at one instant.)
"""

from __future__ import annotations

from dataclasses import dataclass

from planners.model import Point, distance


@dataclass(frozen=True)
class Heard:
    position: Point
    velocity: Point
    at: float

    def at_time(self, now: float) -> Point:
        dt = now - self.at
        return (self.position[0] + self.velocity[0] * dt, self.position[1] + self.velocity[1] * dt)


class NeighbourTable:
    """The last beacon of every UAV heard directly; pure, times from the caller."""

    def __init__(self, radius_m: float, timeout_s: float, horizon_s: float) -> None:
        self.radius_m = radius_m
        self.timeout_s = timeout_s  # a neighbour not heard for this long is gone
        self.horizon_s = horizon_s
        self._heard: dict[int, Heard] = {}

    def heard(self, uav: int, position: Point, velocity: Point, now: float) -> None:
        self._heard[uav] = Heard(position, velocity, now)

    def forget(self, uav: int) -> None:
        self._heard.pop(uav, None)

    def positions(self, now: float) -> dict[int, Point]:
        """Neighbours heard within the timeout, carried forward to `now`."""
        return {
            i: h.at_time(now) for i, h in self._heard.items() if now - h.at <= self.timeout_s
        }

    def circle(self, own: Point, velocity: Point, now: float) -> frozenset[int]:
        """The UAVs within R of `own` now and `horizon_s` later."""
        h = self.horizon_s
        later = (own[0] + velocity[0] * h, own[1] + velocity[1] * h)
        r = self.radius_m
        return frozenset(
            i
            for i, p in self.positions(now).items()
            if distance(p, own) <= r and distance(self._heard[i].at_time(now + h), later) <= r
        )
