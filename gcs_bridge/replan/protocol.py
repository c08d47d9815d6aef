"""The distributed replanning protocol of one agent (SPEC sections 4-6), sans-IO.

`ReplanApp` is a `gcs_bridge.mesh.app.MeshApp`: it runs unchanged on the
virtual bus (tests) and on Zenoh (bridges). Its only other input is
`own(now)`, the agent's own state from its vehicle's telemetry; its outputs
are mesh messages and `Action`s for the vehicle (a new task and path, or exit).

How agreement is reached (no central computer, no global view):

1. BEACON (hop 0, every `beacon_period_s`): id, evaluation position and its
   velocity, health, task. Each agent's communication circle is the set of
   agents it hears directly whose evaluation position, carried forward from
   their last beacon, is within R now and still `link_horizon_s` later (or
   the scenario's links).
2. REQUEST (relayed once): a UAV that cannot do its task sends its level, its
   circle (ids), position and task, twice for loss. Every agent that hears a
   request collects requests for `request_window_s`, then runs the same
   `planners.division.divide` on what it heard and so decides locally which
   centre survives and which one it joins.
3. JOIN (relayed once, resent until answered): a member sends its state (fault,
   level, range, task, position) to its centre; absorbed centres join too.
4. ROSTER (centre, resent): the members and their original tasks. The centre
   waits until every UAV it expects has joined or `join_window_s` ends; it
   keeps joins heard before it divided, and stops waiting for a UAV that is
   down or listed in another centre's roster or inputs.
5. ESTIMATES (each member, computed in parallel, resent): its path length and
   cost (9) from its evaluation position to each task of the roster.
6. INPUTS (centre, resent until acknowledged): every member's state and
   estimates, in one message. Every member then computes the same
   deterministic allocation (`planners.pipeline.build_problem` + `allocate`,
   the code the centralized reference runs) on identical inputs, so all end
   with the same assignment; each answers ACK with a digest of it, and the
   centre counts matching digests.

The subsystem centre aggregates inputs; it does not decide for the others.
A member that never delivers its estimates within `estimate_window_s` is left
out by the centre (it keeps its mission); everyone sees the same INPUTS, so
exclusion is consistent. The members of a centre that goes down divide
again on the living requests. Every wait is bounded; a session that times out
falls back to the current missions. A fault during a session is handled by a
new session afterwards (a new epoch), never mixed into the running one.
"""

from __future__ import annotations

import hashlib
import json
import logging
import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field, replace
from enum import Enum
from typing import Any

from gcs_bridge.mesh.app import Outgoing
from gcs_bridge.mesh.core import Delivery
from gcs_bridge.mesh.liveliness import PeerEvent, PeerState
from planners.allocation import AllocationResult
from planners.division import Topology, divide
from planners.model import FaultType, Level, PathEstimate, Point, Scenario, Task, Uav, distance
from planners.pipeline import Estimator, allocate, build_problem, path_cost_raw

log = logging.getLogger(__name__)

BEACON, REQUEST, JOIN, ROSTER, ESTIMATES, INPUTS, ACK = (
    "beacon",
    "request",
    "join",
    "roster",
    "estimates",
    "inputs",
    "ack",
)


@dataclass(frozen=True)
class OwnState:
    """What an agent knows of its own vehicle (from telemetry and assessment)."""

    position: Point  # evaluation position: predicted at t + t_d + delta
    task: int | None
    fault_type: FaultType | None = None
    level: Level = Level.HEALTHY
    range_m: float = math.inf
    # How fast the evaluation position moves, in metres per second of the
    # agent's clock (not the vehicle's: a sped-up simulation moves faster).
    velocity: Point = (0.0, 0.0)


@dataclass(frozen=True)
class ProtocolConfig:
    """Timing of the protocol, in seconds of the agent's clock."""

    beacon_period_s: float = 0.25
    check_period_s: float = 0.05  # how often the agent looks at its own vehicle's state
    neighbour_timeout_s: float = 2.0  # a neighbour not heard for this long is gone
    # Collect requests until none came for request_window_s (> 2 hops of
    # delay), at most collect_max_s: faults that strike together are detected
    # up to a telemetry period apart and belong in one epoch.
    request_window_s: float = 0.15
    collect_max_s: float = 1.0
    join_window_s: float = 1.0  # centre: wait at most this for expected joins
    estimate_window_s: float = 2.0  # centre: wait at most this for estimates
    ack_window_s: float = 2.0  # centre: resend inputs until acked or this ends
    member_timeout_s: float = 6.0  # member: give up a session after this
    retry_s: float = 0.25  # resend period of unanswered messages
    request_copies: int = 2  # a request is sent this many times, retry_s apart
    # A neighbour counts in the circle only if it is within R now and still
    # is `link_horizon_s` later (both carried forward at their velocities):
    # a link that breaks before the session ends loses the member's join or
    # estimates, and the subsystem then waits out a window without it.
    link_horizon_s: float = 1.0

    def scaled(self, k: float) -> ProtocolConfig:
        """Every wait (not the beacon or check periods) times `k`: many agents
        sharing a few cores answer later than one agent per computer would."""
        return replace(
            self,
            neighbour_timeout_s=max(self.neighbour_timeout_s, 4 * self.beacon_period_s),
            request_window_s=k * self.request_window_s,
            collect_max_s=k * self.collect_max_s,
            join_window_s=k * self.join_window_s,
            estimate_window_s=k * self.estimate_window_s,
            ack_window_s=k * self.ack_window_s,
            member_timeout_s=k * self.member_timeout_s,
            retry_s=k * self.retry_s,
            link_horizon_s=k * self.link_horizon_s,
        )


class Phase(Enum):
    IDLE = "idle"
    COLLECT = "collect"  # gathering requests
    GATHER = "gather"  # centre: waiting for joins
    ESTIMATE = "estimate"  # centre: waiting for estimates
    CONFIRM = "confirm"  # centre: waiting for acks
    JOINED = "joined"  # member: waiting for the roster
    ROSTERED = "rostered"  # member: waiting for inputs


@dataclass(frozen=True)
class Action:
    """What the vehicle side must do after an allocation."""

    task: int | None  # None: exit (land or return)
    changed: bool
    estimate: PathEstimate | None  # the estimate to the new task, when changed


@dataclass(frozen=True)
class Event:
    name: str  # fault_detected, request_sent, subsystem_formed, allocation_agreed, ...
    at: float
    data: Mapping[str, Any] = field(default_factory=dict)


@dataclass
class _Session:
    sid: tuple[int, int] | None = None  # (centre, request number) of the subsystem
    opened_at: float = 0.0
    phase: Phase = Phase.COLLECT
    deadline: float = 0.0
    next_retry: float = math.inf
    requests: dict[int, dict[str, Any]] = field(default_factory=dict)  # centre -> request
    joins: dict[int, dict[str, Any]] = field(default_factory=dict)  # centre: uav -> state
    early_joins: dict[int, dict[str, Any]] = field(default_factory=dict)  # heard in COLLECT
    elsewhere: set[int] = field(default_factory=set)  # in another centre's roster
    expected: frozenset[int] = frozenset()
    roster: dict[str, Any] | None = None
    estimates: dict[int, dict[str, list[float]]] = field(default_factory=dict)
    inputs: dict[str, Any] | None = None
    acks: dict[int, str] = field(default_factory=dict)
    digest: str | None = None
    my_request_copies_left: int = 0


def _dump(obj: Any) -> bytes:
    return json.dumps(obj, separators=(",", ":"), sort_keys=True).encode()


def digest_of(assignment: Mapping[int, int | None]) -> str:
    return hashlib.sha256(_dump([[k, v] for k, v in sorted(assignment.items())])).hexdigest()[:16]


def _uav_from(state: Mapping[str, Any], scenario: Scenario) -> Uav:
    ftype = FaultType(state["fault"]) if state["fault"] else None
    level = Level(state["level"])
    rng = math.inf if state["range"] is None else float(state["range"])
    return Uav(
        int(state["id"]),
        (float(state["pos"][0]), float(state["pos"][1])),
        state["task"],
        level,
        ftype,
        rng,
        scenario.params.reliability[level],
    )


class ReplanApp:
    """One agent's protocol state; see the module docstring for the messages."""

    def __init__(
        self,
        uav_id: int,
        scenario: Scenario,
        own: Callable[[float], OwnState],
        estimate: Estimator,
        config: ProtocolConfig | None = None,
    ) -> None:
        self.uav_id = uav_id
        self.scenario = scenario
        self.own = own
        self.estimate = estimate
        self.config = config or ProtocolConfig()
        self.tasks: dict[int, Task] = {t.id: t for t in scenario.tasks}
        # id -> (position, velocity, heard at), from the neighbour's last beacon
        self.neighbours: dict[int, tuple[Point, Point, float]] = {}
        self.down: set[int] = set()
        self.session: _Session | None = None
        self.resolved: set[tuple[int, int]] = set()  # request ids already handled
        self.pending: dict[int, dict[str, Any]] = {}  # requests heard while busy
        self.actions: list[Action] = []
        self.events: list[Event] = []
        self.results: list[AllocationResult] = []  # allocations this agent computed
        self.last_inputs: dict[str, Any] | None = None
        self._request_no = 0
        self._seen: tuple[str, int] | None = None  # the fault state already handled
        self._asked_with: tuple[int, list[float]] | None = None  # own task, [length, cost]
        self._next_beacon = 0.0
        self._next_check = 0.0
        self._my_request: dict[str, Any] | None = None
        self._last_ack: tuple[tuple[int, int], str] | None = None  # to re-ack lost acks

    # -- MeshApp interface ------------------------------------------------------

    def start(self, now: float) -> Sequence[Outgoing]:
        self._next_beacon = self._next_check = now
        return self.on_timer(now)

    def next_timer(self) -> float | None:
        times = [self._next_beacon, self._next_check]
        s = self.session
        if s is not None:
            times += [s.deadline, s.next_retry]
        return min(times)

    def on_peer_event(self, event: PeerEvent, now: float) -> Sequence[Outgoing]:
        if event.state is not PeerState.DOWN:
            self.down.discard(event.peer)
            return ()
        self.down.add(event.peer)
        self.neighbours.pop(event.peer, None)
        s = self.session
        if s is None or s.sid is None:
            return ()  # still collecting: the division leaves the dead out
        if s.sid[0] == event.peer and s.phase in (Phase.JOINED, Phase.ROSTERED):
            # Our centre died: divide again on the requests of the living and
            # join the centre that rule gives, rather than time out.
            log.info("U%d: centre U%d is down, dividing again", self.uav_id, event.peer)
            self.events.append(Event("centre_lost", now, {"centre": event.peer}))
            s.sid, s.roster = None, None
            s.estimates.clear()
            return self._divide(s, now)
        if s.sid[0] == self.uav_id and s.phase is Phase.GATHER and event.peer in s.expected:
            s.expected = s.expected - {event.peer}
            return self._maybe_roster(s, now)
        if s.sid[0] == self.uav_id and s.phase is Phase.ESTIMATE:
            return self._maybe_inputs(s, now)  # a dead member's estimates will not come
        return ()

    def on_timer(self, now: float) -> Sequence[Outgoing]:
        out: list[Outgoing] = []
        if now >= self._next_beacon:
            out += self._beacon(now)
            self._next_beacon = now + self.config.beacon_period_s
        if now >= self._next_check:
            out += self._check_own(now)
            self._next_check = now + self.config.check_period_s
        if self.session is None and self.pending:
            self._open_session(now)  # requests heard while busy: the next epoch
        s = self.session
        if s is not None and now >= s.next_retry:
            out += self._retry(s, now)
        if s is not None and self.session is s and now >= s.deadline:
            out += self._deadline(s, now)
        return out

    def on_delivery(self, delivery: Delivery, now: float) -> Sequence[Outgoing]:
        try:
            body = json.loads(delivery.payload)
        except ValueError:
            log.warning("U%d: undecodable %s from U%d", self.uav_id, delivery.kind, delivery.origin)
            return ()
        if not isinstance(body, dict):
            return ()
        handler = {
            BEACON: self._on_beacon,
            REQUEST: self._on_request,
            JOIN: self._on_join,
            ROSTER: self._on_roster,
            ESTIMATES: self._on_estimates,
            INPUTS: self._on_inputs,
            ACK: self._on_ack,
        }.get(delivery.kind)
        if handler is None:
            return ()
        try:
            return handler(delivery, body, now)
        except (KeyError, TypeError, ValueError) as exc:
            # Authenticated peers run this same code, so a malformed body is a
            # bug or a version mismatch: drop it, never crash the agent.
            log.warning(
                "U%d: bad %s from U%d: %r", self.uav_id, delivery.kind, delivery.origin, exc
            )
            return ()

    # -- own state and beacons ----------------------------------------------------

    def _state_dict(self, now: float) -> dict[str, Any]:
        st = self.own(now)
        return {
            "id": self.uav_id,
            "pos": [st.position[0], st.position[1]],
            "task": st.task,
            "fault": st.fault_type.value if st.fault_type else None,
            "level": int(st.level),
            "range": None if math.isinf(st.range_m) else st.range_m,
        }

    def _beacon(self, now: float) -> list[Outgoing]:
        vx, vy = self.own(now).velocity
        return [Outgoing(BEACON, _dump({**self._state_dict(now), "vel": [vx, vy]}))]

    def _on_beacon(self, d: Delivery, body: dict[str, Any], now: float) -> list[Outgoing]:
        if d.envelope.hop == 0 and body["id"] == d.origin:
            vel = body.get("vel") or (0.0, 0.0)
            self.neighbours[d.origin] = (
                (float(body["pos"][0]), float(body["pos"][1])),
                (float(vel[0]), float(vel[1])),
                now,
            )
        return []

    def neighbour_positions(self, now: float) -> dict[int, Point]:
        """Neighbours heard within `neighbour_timeout_s`, carried forward to `now`.

        A beacon is up to a period old, and a sped-up vehicle covers tens of
        metres in that time: judged from the beacon's own position, a UAV
        near R would be counted in a circle while the radio, which judges
        the positions at transmission, no longer lets it hear the request.
        """
        out = {}
        for i, ((x, y), (vx, vy), heard) in self.neighbours.items():
            age = now - heard
            if age <= self.config.neighbour_timeout_s:
                out[i] = (x + vx * age, y + vy * age)
        return out

    def circle(self, now: float) -> frozenset[int]:
        """UAVs in this agent's communication circle at the evaluation time."""
        links = self.scenario.links
        if links is not None:
            return frozenset(links.get(self.uav_id, frozenset()) - self.down)
        own = self.own(now)
        (x, y), (vx, vy) = own.position, own.velocity
        h = self.config.link_horizon_s
        later = (x + vx * h, y + vy * h)
        r = self.scenario.comm_radius_m
        out = set()
        for i, p in self.neighbour_positions(now).items():
            if distance(p, own.position) > r:
                continue
            pvx, pvy = self.neighbours[i][1]
            if distance((p[0] + pvx * h, p[1] + pvy * h), later) <= r:
                out.add(i)
        return frozenset(out)

    def _own_uav(self, now: float) -> Uav:
        return _uav_from(self._state_dict(now), self.scenario)

    def _needs_replan(self, now: float) -> bool:
        st = self.own(now)
        if st.fault_type is FaultType.NF:
            return True
        if st.fault_type is FaultType.AF and st.task is not None:
            est = self.estimate(self._own_uav(now), self.tasks[st.task])
            # Kept for this epoch's estimates: the allocation must judge the
            # task with the same estimate that made this UAV ask (a later one,
            # from further along, may say the task is reachable after all).
            self._asked_with = (st.task, [est.length_m, path_cost_raw(est, self.scenario)])
            return est.length_m > st.range_m
        return False

    def _check_own(self, now: float) -> list[Outgoing]:
        """Request replanning once per fault state (type, level) that leaves the task undoable.

        A task given by an allocation is trusted: the allocation checked it
        against the range at the evaluation position, and re-checking it from
        each new position would start epochs on estimation noise alone.
        """
        st = self.own(now)
        if st.fault_type is None:
            self._seen = None
            return []
        fault = (st.fault_type.value, int(st.level))
        if fault == self._seen:
            return []
        if self.session is not None and self.session.phase is not Phase.COLLECT:
            return []  # a new epoch after the running session ends
        self._seen = fault
        self.events.append(Event("fault_detected", now, {"fault": fault[0], "level": fault[1]}))
        if not self._needs_replan(now):
            return []
        self._request_no += 1
        self._my_request = {
            "rid": [self.uav_id, self._request_no],
            "level": int(st.level),
            "circle": sorted(self.circle(now)),
            "pos": list(st.position),
            "task": st.task,
        }
        s = self._open_session(now)
        s.requests[self.uav_id] = self._my_request
        self._extend_collection(s, now)
        s.my_request_copies_left = self.config.request_copies - 1
        s.next_retry = now + self.config.retry_s
        self.events.append(
            Event(
                "request_sent",
                now,
                {
                    "circle": self._my_request["circle"],
                    "task": st.task,
                    "estimate": self._asked_with[1] if self._asked_with else None,
                },
            )
        )
        return [Outgoing(REQUEST, _dump(self._my_request), relay=True)]

    # -- sessions ---------------------------------------------------------------------

    def _open_session(self, now: float) -> _Session:
        if self.session is None:
            self.session = _Session(opened_at=now, deadline=now + self.config.request_window_s)
            for c, req in self.pending.items():
                self.session.requests[c] = req
            self.pending.clear()
        return self.session

    def _close(self, now: float, outcome: str) -> None:
        s = self.session
        if s is not None:
            for req in s.requests.values():
                self.resolved.add((int(req["rid"][0]), int(req["rid"][1])))
            self.events.append(Event("session_closed", now, {"outcome": outcome, "sid": s.sid}))
        self.session = None
        self._my_request = None
        self._asked_with = None

    def _on_request(self, d: Delivery, body: dict[str, Any], now: float) -> list[Outgoing]:
        rid = (int(body["rid"][0]), int(body["rid"][1]))
        if rid[0] != d.origin or rid in self.resolved:
            return []
        s = self.session
        if s is None or s.phase is Phase.COLLECT:
            s = self._open_session(now)
            s.requests[rid[0]] = body
            self._extend_collection(s, now)

        else:
            self.pending[rid[0]] = body  # next epoch
        return []

    def _extend_collection(self, s: _Session, now: float) -> None:
        """A new request (heard or our own) keeps the collection open a little."""
        cfg = self.config
        s.deadline = min(
            max(s.deadline, now + cfg.request_window_s), s.opened_at + cfg.collect_max_s
        )

    def _retry(self, s: _Session, now: float) -> list[Outgoing]:
        cfg = self.config
        s.next_retry = now + cfg.retry_s
        if s.phase is Phase.COLLECT and s.my_request_copies_left > 0 and self._my_request:
            s.my_request_copies_left -= 1
            return [Outgoing(REQUEST, _dump(self._my_request), relay=True)]
        if s.phase is Phase.JOINED and s.sid is not None:
            return [self._join_msg(s, now)]
        if s.phase is Phase.ROSTERED and s.roster is not None:
            return [self._estimates_msg(s, now)]
        if s.phase is Phase.ESTIMATE and s.roster is not None:
            return [Outgoing(ROSTER, _dump(s.roster), relay=True)]
        if s.phase is Phase.CONFIRM and s.inputs is not None:
            return [Outgoing(INPUTS, _dump(s.inputs), relay=True)]
        if s.phase is Phase.COLLECT:
            s.next_retry = math.inf
        return []

    def _deadline(self, s: _Session, now: float) -> list[Outgoing]:
        if s.phase is Phase.COLLECT:
            return self._divide(s, now)
        if s.phase is Phase.GATHER:
            return self._send_roster(s, now)
        if s.phase is Phase.ESTIMATE:
            return self._send_inputs(s, now)
        if s.phase is Phase.CONFIRM:
            agreed = sum(1 for v in s.acks.values() if v == s.digest)
            self.events.append(
                Event(
                    "acks",
                    now,
                    {"agreed": agreed, "members": len(s.inputs["members"]) if s.inputs else 0},
                )
            )
            self._close(
                now,
                "confirmed"
                if s.inputs and agreed == len(s.inputs["members"])
                else "partially_confirmed",
            )
            return []
        # member phases: the centre went silent
        log.warning("U%d: session %s timed out in %s", self.uav_id, s.sid, s.phase.value)
        self._close(now, f"timeout_{s.phase.value}")
        return []

    # -- division -------------------------------------------------------------------

    def _divide(self, s: _Session, now: float) -> list[Outgoing]:
        """Run the reference division on the requests heard; decide this agent's role."""
        reqs = {c: r for c, r in s.requests.items() if c not in self.down}
        if not reqs:
            self._close(now, "no_request")
            return []
        # The circles as their centres sent them: `down` also holds peers
        # merely out of radio range for a while, which differs from agent to
        # agent, and every agent must divide on the same lists.
        circle = {c: frozenset(r["circle"]) for c, r in reqs.items()}
        # A link is symmetric: two moving centres measure their distance from
        # beacons of different ages, and near R one may count the other while
        # the other does not. Every agent closes the same lists the same way.
        for m, r in reqs.items():
            for n in r["circle"]:
                if n in circle and m not in circle[n]:
                    circle[n] = circle[n] | {m}
        # Positions break ties between centres: neighbours' from beacons, the
        # centres' from their requests, ours from our own state.
        positions = self.neighbour_positions(now)
        positions.update({c: (r["pos"][0], r["pos"][1]) for c, r in reqs.items()})
        positions[self.uav_id] = self.own(now).position
        if self.uav_id not in circle:
            circle[self.uav_id] = self.circle(now)
        subs = divide(
            Topology(circle, positions), sorted(reqs), {c: int(r["level"]) for c, r in reqs.items()}
        )
        mine = next((sub for sub in subs if self.uav_id in sub.members), None)
        if mine is None:
            self._close(now, "not_involved")
            return []
        s.sid = (mine.centre, int(reqs[mine.centre]["rid"][1]))
        cfg = self.config
        self.events.append(
            Event("subsystem_chosen", now, {"centre": mine.centre, "heard": sorted(reqs)})
        )
        if mine.centre == self.uav_id:
            # Expect every UAV that the same rule, on our beacon table, puts here.
            s.expected = frozenset(mine.members) - s.elsewhere - self.down
            s.joins.update(s.early_joins)
            s.joins[self.uav_id] = self._state_dict(now)
            s.phase = Phase.GATHER
            s.deadline = now + cfg.join_window_s
            s.next_retry = math.inf
            return self._maybe_roster(s, now)
        s.phase = Phase.JOINED
        s.deadline = now + cfg.member_timeout_s
        s.next_retry = now + cfg.retry_s
        return [self._join_msg(s, now)]

    def _join_msg(self, s: _Session, now: float) -> Outgoing:
        assert s.sid is not None
        return Outgoing(
            JOIN, _dump({"sid": list(s.sid), "state": self._state_dict(now)}), relay=True
        )

    def _on_join(self, d: Delivery, body: dict[str, Any], now: float) -> list[Outgoing]:
        s = self.session
        state = body["state"]
        if s is None or int(state["id"]) != d.origin:
            return []
        if s.phase is Phase.COLLECT:
            # A member that divided before us: keep its join for when we have
            # divided too (if we turn out to be its centre), instead of
            # making it wait a retry period to send it again.
            if self._my_request is not None and body["sid"] == self._my_request["rid"]:
                s.early_joins[d.origin] = state
            return []
        if s.sid is None or s.sid[0] != self.uav_id:
            return []
        if tuple(body["sid"]) != s.sid:
            # It joined another centre: stop waiting for it (our guess of its
            # choice used a beacon position that may be a little old).
            if s.phase is Phase.GATHER and d.origin in s.expected:
                s.expected = s.expected - {d.origin}
                return self._maybe_roster(s, now)
            return []
        if s.phase is Phase.GATHER:
            s.joins[d.origin] = state
            return self._maybe_roster(s, now)
        if s.roster is None:
            return []
        late = d.origin not in s.roster["members"]
        if late and s.phase is Phase.ESTIMATE and state["task"] in (None, *s.roster["tasks"]):
            # A late joiner that brings no new task can still be counted: the
            # others' estimates cover every task it could take.
            s.joins[d.origin] = state
            s.roster = {**s.roster, "members": sorted(s.joins)}
        # The roster again: the member missed it, or learns it is not in it
        # (and stops waiting) when it joined too late.
        return [Outgoing(ROSTER, _dump(s.roster), relay=True)]

    def _maybe_roster(self, s: _Session, now: float) -> list[Outgoing]:
        if s.expected <= set(s.joins):
            return self._send_roster(s, now)
        return []

    def _send_roster(self, s: _Session, now: float) -> list[Outgoing]:
        assert s.sid is not None
        members = sorted(s.joins)
        tasks = sorted({int(st["task"]) for st in s.joins.values() if st["task"] is not None})
        s.roster = {"sid": list(s.sid), "members": members, "tasks": tasks}
        s.phase = Phase.ESTIMATE
        s.deadline = now + self.config.estimate_window_s
        s.next_retry = now + self.config.retry_s
        self.events.append(
            Event("subsystem_formed", now, {"centre": self.uav_id, "members": members})
        )
        s.estimates[self.uav_id] = self._my_estimates(tasks, now)
        out = [Outgoing(ROSTER, _dump(s.roster), relay=True)]
        return out + self._maybe_inputs(s, now)

    # -- estimates and inputs ----------------------------------------------------------

    def _my_estimates(self, tasks: Sequence[int], now: float) -> dict[str, list[float]]:
        me = self._own_uav(now)
        if not me.can_fly:
            return {}
        out = {}
        for t in tasks:
            if self._asked_with is not None and self._asked_with[0] == t:
                out[str(t)] = list(self._asked_with[1])
                continue
            est = self.estimate(me, self.tasks[t])
            out[str(t)] = [est.length_m, path_cost_raw(est, self.scenario)]
        return out

    def _estimates_msg(self, s: _Session, now: float) -> Outgoing:
        assert s.roster is not None
        if self.uav_id not in s.estimates:
            s.estimates[self.uav_id] = self._my_estimates(s.roster["tasks"], now)
        return Outgoing(
            ESTIMATES,
            _dump(
                {
                    "sid": s.roster["sid"],
                    "uav": self.uav_id,
                    "state": self._state_dict(now),
                    "est": s.estimates[self.uav_id],
                }
            ),
            relay=True,
        )

    def _on_roster(self, d: Delivery, body: dict[str, Any], now: float) -> list[Outgoing]:
        s = self.session
        sid = (int(body["sid"][0]), int(body["sid"][1]))
        if s is not None and s.sid != sid and sid[0] == d.origin:
            return self._led_elsewhere(s, {sid[0], *map(int, body["members"])}, now)
        if s is None or s.sid != sid or sid[0] != d.origin or s.phase is not Phase.JOINED:
            return []
        if self.uav_id not in body["members"]:
            self._close(now, "not_in_roster")
            return []
        s.roster = body
        s.phase = Phase.ROSTERED
        s.next_retry = now + self.config.retry_s
        self.events.append(
            Event("subsystem_formed", now, {"centre": sid[0], "members": body["members"]})
        )
        return [self._estimates_msg(s, now)]

    def _led_elsewhere(self, s: _Session, uavs: set[int], now: float) -> list[Outgoing]:
        """Another centre's roster or inputs: its centre and members will not
        join us (they divided on requests we did not all hear), so do not
        wait for them; a UAV that divided differently from us may be
        expected by a centre it never heard."""
        s.elsewhere |= uavs - {self.uav_id}
        if s.phase is Phase.GATHER and s.expected & s.elsewhere:
            s.expected = s.expected - s.elsewhere
            return self._maybe_roster(s, now)
        return []

    def _on_estimates(self, d: Delivery, body: dict[str, Any], now: float) -> list[Outgoing]:
        s = self.session
        if (
            s is None
            or s.roster is None
            or s.sid is None
            or s.sid[0] != self.uav_id
            or tuple(body["sid"]) != s.sid
            or int(body["uav"]) != d.origin
        ):
            return []
        if d.origin not in s.roster["members"]:
            return []
        if s.phase is Phase.ESTIMATE:
            s.estimates[d.origin] = {
                str(k): [float(v[0]), float(v[1])] for k, v in body["est"].items()
            }
            s.joins[d.origin] = body["state"]
            return self._maybe_inputs(s, now)
        if s.phase is Phase.CONFIRM and s.inputs is not None:
            return [Outgoing(INPUTS, _dump(s.inputs), relay=True)]  # it missed them
        return []

    def _maybe_inputs(self, s: _Session, now: float) -> list[Outgoing]:
        assert s.roster is not None
        if set(s.roster["members"]) - self.down <= set(s.estimates):
            return self._send_inputs(s, now)
        return []

    def _send_inputs(self, s: _Session, now: float) -> list[Outgoing]:
        assert s.roster is not None and s.sid is not None
        members = [m for m in s.roster["members"] if m in s.estimates]
        s.inputs = {
            "sid": list(s.sid),
            "tasks": s.roster["tasks"],
            "members": [s.joins[m] for m in members],
            "est": {str(m): s.estimates[m] for m in members},
        }
        s.phase = Phase.CONFIRM
        s.deadline = now + self.config.ack_window_s
        s.next_retry = now + self.config.retry_s
        s.digest = self._apply_inputs(s.inputs, now)
        s.acks[self.uav_id] = s.digest
        return [Outgoing(INPUTS, _dump(s.inputs), relay=True), *self._maybe_done(s, now)]

    def _on_inputs(self, d: Delivery, body: dict[str, Any], now: float) -> list[Outgoing]:
        s = self.session
        sid = (int(body["sid"][0]), int(body["sid"][1]))
        if sid[0] != d.origin:
            return []
        mine = [m for m in body["members"] if int(m["id"]) == self.uav_id]
        if s is not None and s.sid != sid and not mine:
            return self._led_elsewhere(s, {int(m["id"]) for m in body["members"]}, now)
        if s is not None and s.sid == sid and s.phase in (Phase.JOINED, Phase.ROSTERED) and mine:
            digest = self._apply_inputs(body, now)
            s.digest = digest
            self._close(now, "allocated")
            self.resolved.add(sid)
            self._last_ack = (sid, digest)
            return [
                Outgoing(
                    ACK, _dump({"sid": list(sid), "uav": self.uav_id, "digest": digest}), relay=True
                )
            ]
        last = self._last_ack
        if last is not None and last[0] == sid and mine:
            # our ack was lost: answer again without acting twice
            return [
                Outgoing(
                    ACK,
                    _dump({"sid": list(sid), "uav": self.uav_id, "digest": last[1]}),
                    relay=True,
                )
            ]
        return []

    def _on_ack(self, d: Delivery, body: dict[str, Any], now: float) -> list[Outgoing]:
        s = self.session
        if (
            s is None
            or s.phase is not Phase.CONFIRM
            or s.sid is None
            or tuple(body["sid"]) != s.sid
            or int(body["uav"]) != d.origin
        ):
            return []
        s.acks[d.origin] = str(body["digest"])
        return self._maybe_done(s, now)

    def _maybe_done(self, s: _Session, now: float) -> list[Outgoing]:
        assert s.inputs is not None
        members = {int(m["id"]) for m in s.inputs["members"]}
        if members <= set(s.acks):
            agreed = sum(1 for v in s.acks.values() if v == s.digest)
            self.events.append(Event("acks", now, {"agreed": agreed, "members": len(members)}))
            self._close(now, "confirmed" if agreed == len(members) else "disagreement")
        return []

    # -- the allocation -------------------------------------------------------------------

    def _apply_inputs(self, inputs: Mapping[str, Any], now: float) -> str:
        """Compute the subsystem's allocation from INPUTS; act on our own part."""
        result, final = allocate_inputs(inputs, self.scenario)
        self.results.append(result)
        self.last_inputs = dict(inputs)
        self.events.append(
            Event("allocation_agreed", now, {"sid": inputs["sid"], "assignment": final})
        )
        me = next(m for m in inputs["members"] if int(m["id"]) == self.uav_id)
        new = final.get(self.uav_id)
        changed = new != me["task"]
        est = None
        if changed and new is not None:
            est = self.estimate(self._own_uav(now), self.tasks[new])
        self.actions.append(Action(new, changed, est))
        return digest_of(final)


def allocate_inputs(
    inputs: Mapping[str, Any], scenario: Scenario
) -> tuple[AllocationResult, dict[int, int | None]]:
    """The same allocation the centralized reference computes, from INPUTS."""
    members = [_uav_from(m, scenario) for m in inputs["members"]]
    tasks_by_id = {t.id: t for t in scenario.tasks}
    tasks = [tasks_by_id[int(t)] for t in inputs["tasks"]]
    estimates: dict[tuple[int, int], PathEstimate] = {}
    for u, row in inputs["est"].items():
        for t, (length, cost) in row.items():
            estimates[(int(u), int(t))] = PathEstimate(float(length), (), float(cost))
    for u in members:  # a task a flying member could not estimate is unreachable
        if u.can_fly:
            for t in tasks:
                estimates.setdefault((u.id, t.id), PathEstimate(math.inf, (), math.inf))
    _, _, mode, problem = build_problem(members, tasks, scenario, estimates)
    result = allocate(problem, mode)
    final: dict[int, int | None] = {u.id: result.assignment.get(u.id) for u in members}
    return result, final
