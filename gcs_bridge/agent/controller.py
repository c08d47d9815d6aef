"""One UAV's bridge: its vehicle link, its fault assessment and its protocol app.

`VehicleController` is sans-IO. It reads the vehicle's telemetry through a
`gcs_bridge.mavlink.link.VehicleSession`, gives the protocol (`ReplanApp`) its
own state (evaluation position, task, fault, range) and turns the protocol's
actions into MAVLink: the initial mission, the new mission of a UAV whose task
changed, return-to-launch for a UAV that exits. The host (`bridge_cmd`) owns
the sockets and calls `receive` and `tick`.

Flight phases: WAIT_LINK -> UPLOAD -> START -> FLY (-> UPLOAD_NEW -> RESTART ->
FLY) -> REACHED, or EXITED. A new mission replaces the old one only when the
vehicle acknowledged all of it (the mission protocol's guarantee); a failed
upload leaves the old mission flying and is reported.
"""

from __future__ import annotations

import logging
import math
from collections import deque
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from enum import Enum
from typing import Any

from gcs_bridge.mavlink import commands as cmd
from gcs_bridge.mavlink.codec import MavMessage
from gcs_bridge.mavlink.files import waypoints_to_items
from gcs_bridge.mavlink.link import VehicleSession
from gcs_bridge.mavlink.mission import MissionItem, TransferOutcome
from gcs_bridge.replan.protocol import Action, OwnState, ReplanApp
from planners.estimation import refine
from planners.model import FaultType, Level, PathEstimate, Point, Scenario, Uav, distance
from planners.pipeline import Estimator

log = logging.getLogger(__name__)

MAV_CMD_NAV_TAKEOFF = 22
MAV_FRAME_GLOBAL_RELATIVE_ALT_INT = 6
MAV_AUTOPILOT_PX4 = 12
REACHED_M = 5.0  # at the last waypoint (mission acceptance radius is smaller)
# Streams the bridge never reads: asked off at link-up, as MAVSDK asks for the
# rates it needs. LOCAL_POSITION_NED duplicates GLOBAL_POSITION_INT and was a
# third of what a bridge parsed (pymavlink parsing dominates a bridge's CPU).
UNUSED_STREAMS = (32,)  # LOCAL_POSITION_NED

Status = Callable[[str, dict[str, Any]], None]


class Flight(Enum):
    WAIT_LINK = "wait_link"
    UPLOAD = "upload"
    START = "start"
    FLY = "fly"
    UPLOAD_NEW = "upload_new"
    RESTART = "restart"
    REACHED = "reached"
    EXITED = "exited"
    FAILED = "failed"


@dataclass(frozen=True)
class ControllerConfig:
    altitude_m: float = 30.0
    cruise_speed_mps: float = 10.0  # for the predicted position along the path
    verify_uploads: bool = True  # read every new mission back before flying it
    exit_command: str = "rtl"  # or "land"


def advance_along(path: Sequence[Point], pos: Point, dist: float) -> Point:
    """The point `dist` metres further along `path` from the point nearest `pos`."""
    if len(path) < 2 or dist <= 0:
        return pos
    best = (math.inf, 0, 0.0)
    for k in range(len(path) - 1):
        (ax, ay), (bx, by) = path[k], path[k + 1]
        dx, dy = bx - ax, by - ay
        seg2 = dx * dx + dy * dy
        t = (
            0.0
            if seg2 == 0
            else max(0.0, min(1.0, ((pos[0] - ax) * dx + (pos[1] - ay) * dy) / seg2))
        )
        d = math.hypot(ax + t * dx - pos[0], ay + t * dy - pos[1])
        if d < best[0]:
            best = (d, k, t)
    _, k, t = best
    (ax, ay), (bx, by) = path[k], path[k + 1]
    cur = (ax + t * (bx - ax), ay + t * (by - ay))
    for nxt in path[k + 1 :]:
        seg = distance(cur, nxt)
        if seg >= dist:
            f = dist / seg if seg > 0 else 0.0
            return (cur[0] + f * (nxt[0] - cur[0]), cur[1] + f * (nxt[1] - cur[1]))
        dist -= seg
        cur = nxt
    return cur


class Motion:
    """Velocity of a moving point from its samples over the last `window_s`.

    In units of the sampling clock, so a sped-up vehicle's evaluation
    position moves at its simulated speed times the speed-up, which is what
    a neighbour carrying our beacon forward on its own clock needs.
    """

    def __init__(self, window_s: float = 1.0) -> None:
        self.window_s = window_s
        self._samples: deque[tuple[float, Point]] = deque()

    def add(self, now: float, p: Point) -> None:
        self._samples.append((now, p))
        while len(self._samples) > 2 and now - self._samples[1][0] >= self.window_s:
            self._samples.popleft()

    def velocity(self) -> Point:
        if len(self._samples) < 2:
            return (0.0, 0.0)
        (t0, (x0, y0)), (t1, (x1, y1)) = self._samples[0], self._samples[-1]
        if t1 - t0 < self.window_s / 4:  # too short a baseline: noise, not motion
            return (0.0, 0.0)
        return ((x1 - x0) / (t1 - t0), (y1 - y0) / (t1 - t0))


class VehicleController:
    """The flight side of one bridge; see the module docstring."""

    def __init__(
        self,
        uav_id: int,
        scenario: Scenario,
        session: VehicleSession,
        estimator: Estimator,
        status: Status,
        config: ControllerConfig | None = None,
    ) -> None:
        self.uav_id = uav_id
        self.scenario = scenario
        self.session = session
        self.estimator = estimator
        self.status = status
        self.config = config or ControllerConfig()
        self.tasks = {t.id: t for t in scenario.tasks}
        self.task: int | None = next(u.task for u in scenario.uavs if u.id == uav_id)
        self._path: list[Point] = []  # the mission being flown, local plane
        self._path_version = 0
        self.phase = Flight.WAIT_LINK
        self.app: ReplanApp | None = None
        self._pending_items: list[MissionItem] = []
        self._last_item = -1
        self._lead_s = scenario.params.t_d_s + scenario.params.delta_s
        self._reported_fault: tuple[str | None, int] | None = None
        self._old_path: list[Point] = []  # restored when a new upload fails
        self._old_last_item = -1
        self._motion = Motion()
        self._predicted: tuple[object, Point] = (None, (0.0, 0.0))

    @property
    def path(self) -> list[Point]:
        return self._path

    @path.setter
    def path(self, points: list[Point]) -> None:
        self._path = points
        self._path_version += 1
        # The predicted position jumps to the new path: that jump is not
        # motion, and neighbours would carry it forward for a whole window.
        self._motion = Motion()

    # -- what the protocol sees -----------------------------------------------

    def position(self) -> Point | None:
        return self.session.telemetry.position_m

    def predicted(self, now: float) -> Point:
        """Position at t + t_d + delta along the current path (SPEC section 3)."""
        pos = self.position()
        if pos is None:
            base = next(u.position for u in self.scenario.uavs if u.id == self.uav_id)
            return base or (0.0, 0.0)
        if self.phase not in (Flight.FLY, Flight.UPLOAD_NEW, Flight.RESTART):
            return pos
        # Asked for every frame the radio judges: compute once per telemetry
        # position and path, not once per call.
        key = (pos, self._path_version)
        if self._predicted[0] != key:
            lead = self.config.cruise_speed_mps * self._lead_s
            self._predicted = (key, advance_along(self.path, pos, lead))
        return self._predicted[1]

    def own_state(self, now: float) -> OwnState:
        a = self.session.assessment()
        rng = a.range_m
        if a.fault_type is None and math.isinf(rng):
            rng = self.scenario.params.healthy_range_m
        task = self.task if self.phase is not Flight.EXITED else None
        return OwnState(
            self.predicted(now), task, a.fault_type, a.level, rng, self._motion.velocity()
        )

    # -- inputs from the host -----------------------------------------------

    def receive(self, m: MavMessage, now: float) -> None:
        if m.get_srcSystem() != self.session.target_system:
            return
        if (
            m.get_type() == "MISSION_ITEM_REACHED"
            and self.phase is Flight.FLY
            and int(m.seq) == self._last_item
        ):
            self.phase = Flight.REACHED
            self.status("reached", {"task": self.task})

    def tick(self, now: float) -> None:
        self._watch_fault(now)
        self._motion.add(now, self.predicted(now))
        # One transfer per vehicle at a time: an allocation that arrives while
        # a mission is still going up (or being started) waits for it.
        busy = self.phase in (Flight.UPLOAD, Flight.START, Flight.UPLOAD_NEW, Flight.RESTART)
        if self.app is not None and not busy and not self.session.mission.busy:
            while self.app.actions:
                self._act(self.app.actions.pop(0), now)
                if self.phase is Flight.UPLOAD_NEW:
                    break  # the next action (if any) after this upload
        s = self.session
        pos = s.telemetry.position_m
        if (
            self.phase is Flight.FLY
            and self.path
            and pos is not None
            and distance(pos, self.path[-1]) <= REACHED_M
        ):
            # MISSION_ITEM_REACHED may be lost on a lossy link: position decides too
            self.phase = Flight.REACHED
            self.status("reached", {"task": self.task})
        if self.phase is Flight.WAIT_LINK:
            if s.telemetry.position_m is not None and s.telemetry.heartbeat_at is not None:
                self.status("link_up", {"position": list(s.telemetry.position_m)})
                s.commands.submit(cmd.stop_streams(UNUSED_STREAMS), now)
                self._upload_initial(now)
        elif self.phase in (Flight.UPLOAD, Flight.UPLOAD_NEW):
            out = s.mission.poll()
            if out is not None:
                self._uploaded(out, now)
        elif self.phase is Flight.EXITED:
            res = self._command_result()
            if res is not None:
                self.status(
                    "exit_acked" if res.ok else "command_failed",
                    {"error": str(res.error) if res.error else None},
                )
        elif self.phase in (Flight.START, Flight.RESTART):
            res = self._command_result()
            if res is not None:
                if res.ok:
                    self.status("started" if self.phase is Flight.START else "flying", {})
                    self.phase = Flight.FLY
                else:
                    self.status("command_failed", {"error": str(res.error)})
                    self.phase = Flight.FLY if self.path else Flight.FAILED

    def _command_result(self) -> cmd.CommandOutcome | None:
        """The next outcome of a flight command; stream requests are only logged
        (a vehicle that refuses them streams more, and that is all)."""
        while (res := self.session.commands.poll()) is not None:
            if not cmd.is_stream_request(res):
                return res
            if not res.ok:
                log.info("U%d: streams not turned off: %s", self.uav_id, res.error)
        return None

    # -- missions ---------------------------------------------------------------

    def _items(self, points: Sequence[Point], takeoff: bool) -> list[MissionItem]:
        items = waypoints_to_items(points, self.scenario.origin, self.config.altitude_m)
        if takeoff:
            lat, lon = items[0].lat, items[0].lon
            items.insert(
                0,
                MissionItem(
                    command=MAV_CMD_NAV_TAKEOFF,
                    frame=MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
                    param4=math.nan,
                    x=round(lat * 1e7),
                    y=round(lon * 1e7),
                    z=self.config.altitude_m,
                ),
            )
        return items

    def _plan_to(self, task: int, start: Point) -> list[Point]:
        """The path to fly: estimate from `start`, refined (PSO), as the paper does."""
        me = self._uav(start)
        est = self.estimator(me, self.tasks[task])
        if len(est.waypoints) < 2:
            est = PathEstimate(
                distance(start, self.tasks[task].position), (start, self.tasks[task].position)
            )
        return list(refine(self.scenario, me, self.tasks[task], est).waypoints)

    def _uav(self, pos: Point) -> Uav:
        st = self.session.assessment()
        rng = st.range_m if math.isfinite(st.range_m) else self.scenario.params.healthy_range_m
        return Uav(
            self.uav_id,
            pos,
            self.task,
            st.level,
            st.fault_type,
            rng,
            self.scenario.params.reliability[st.level],
        )

    def _upload_initial(self, now: float) -> None:
        pos = self.session.telemetry.position_m
        assert pos is not None
        if self.task is None:
            self.phase = Flight.REACHED  # nothing to fly
            self.status("idle", {})
            return
        self.path = self._plan_to(self.task, pos)
        items = self._items(self.path, takeoff=True)
        self._last_item = len(items) - 1
        self.session.mission.upload(items, now, verify=False)
        self.phase = Flight.UPLOAD

    def _uploaded(self, out: TransferOutcome, now: float) -> None:
        initial = self.phase is Flight.UPLOAD
        if not out.ok:
            self.status("upload_failed", {"initial": initial, "error": str(out.error)})
            # the vehicle keeps its old mission (nothing half-written flies)
            self.phase = Flight.FAILED if initial else Flight.FLY
            if not initial:
                self._last_item = self._old_last_item
                self.path = self._old_path
            return
        self.status(
            "mission_acked",
            {
                "initial": initial,
                "task": self.task,
                "verified": out.verified,
                # how long ago the vehicle accepted it (the readback came after)
                "ack_age_s": 0.0 if out.accepted_at is None else now - out.accepted_at,
                "items": self._last_item + 1,
                "waypoints": [list(p) for p in self.path],
            },
        )
        s = self.session
        if initial:
            s.commands.submit(cmd.arm() + cmd.start_mission(self._autopilot()), now)
            self.phase = Flight.START
        else:
            s.commands.submit(cmd.set_current(0) + cmd.start_mission(self._autopilot()), now)
            self.phase = Flight.RESTART

    def _autopilot(self) -> int:
        ap = self.session.telemetry.autopilot
        return MAV_AUTOPILOT_PX4 if ap is None else ap

    def _act(self, action: Action, now: float) -> None:
        self.status("allocation", {"task": action.task, "changed": action.changed})
        if not action.changed:
            return
        if action.task is None:
            self.task = None
            self.phase = Flight.EXITED
            if self.session.assessment().fault_type is not FaultType.NF:
                exit_cmd = (
                    cmd.land() if self.config.exit_command == "land" else cmd.return_to_launch()
                )
                self.session.commands.submit(exit_cmd, now)
            self.status("exit", {})
            return
        pos = self.session.telemetry.position_m or self.predicted(now)
        self._old_path, self._old_last_item = self.path, self._last_item
        self.task = action.task
        self.path = self._plan_to(action.task, pos)
        items = self._items(self.path, takeoff=False)
        self._last_item = len(items) - 1
        self.session.mission.upload(items, now, verify=self.config.verify_uploads)
        self.phase = Flight.UPLOAD_NEW

    def _watch_fault(self, now: float) -> None:
        a = self.session.assessment()
        key = (a.fault_type.value if a.fault_type else None, int(a.level))
        if key != self._reported_fault and (a.fault_type is not None or self._reported_fault):
            self.status(
                "assessment",
                {
                    "fault": key[0],
                    "level": Level(key[1]).label,
                    "range_m": None if math.isinf(a.range_m) else a.range_m,
                    "cause": a.cause.value,
                },
            )
        self._reported_fault = key
