"""The distributed replanning protocol of one agent (SPEC sections 4-6), sans-IO.

`ReplanProtocol` takes four inputs, each with the time `now`: `update(own)`,
the agent's own state (pushed once per telemetry update by the agent core),
`on_delivery` (a mesh message), `on_peer_event` (a peer up or down) and
`on_timer`; each returns an `Output`: the mesh messages to send, the
`Action`s for the vehicle side (a new task, or exit) and the typed events
(`gcs_bridge.events`) to report. `next_timer()` says when `on_timer` is
wanted. Messages are the typed structs of `gcs_bridge.replan.messages`; an
undecodable or invalid payload is dropped, counted and logged.

How agreement is reached (no central computer, no global view):

1. BEACON (hop 0, every `beacon_period_s`): evaluation position and its
   velocity, health, task. Each agent's communication circle comes from the
   beacons it hears (`gcs_bridge.replan.neighbours`) or the scenario's links.
2. REQUEST (relayed once): a UAV that cannot do its task sends its level, its
   circle (ids), position and task. Every agent that hears a request collects
   requests until none came for `request_window_s` (at most
   `collect_max_s`), then runs the same `planners.division.divide` on what
   it heard and so decides locally which centre survives and which one it
   joins. A centre sends its request again every `retry_s` while it is
   collecting (`request_copies` in all) and while UAVs it expects have not
   joined: a member that missed it (one lost reception, when the centre is
   its only path) still joins within the window.
3. JOIN (relayed once, resent until answered): a member sends its state to
   its centre; absorbed centres join too.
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

A session's phases and the moves between them are one table
(`gcs_bridge.replan.session`: `NEXT_PHASES`, with each phase's deadline and
resend rule in `TIMING`); a move the table does not allow is a bug here and
raises `ProtocolStateError`. What the members compute from INPUTS, and
acknowledge, is `gcs_bridge.replan.agreement`.
"""

from __future__ import annotations

import logging
import math
from collections import Counter
from collections.abc import Sequence
from dataclasses import dataclass, replace

from msgspec.structs import replace as struct_replace

from gcs_bridge.events import (
    AcksCounted,
    AllocationAgreed,
    CentreLost,
    DecisionAdopted,
    Event,
    FaultDetected,
    RequestSent,
    SessionClosed,
    SubsystemChosen,
    SubsystemFormed,
)
from gcs_bridge.mesh.app import Outgoing
from gcs_bridge.mesh.core import Delivery
from gcs_bridge.mesh.liveliness import PeerEvent, PeerState
from gcs_bridge.replan.agreement import allocate_inputs, digest_of
from gcs_bridge.replan.messages import (
    Ack,
    Beacon,
    Decision,
    Estimate,
    Estimates,
    Inputs,
    Join,
    MemberState,
    Message,
    Request,
    Roster,
    Sid,
    WireError,
    decode,
    encode,
    kind_of,
    to_estimate,
    wire_point,
)
from gcs_bridge.replan.neighbours import NeighbourTable
from gcs_bridge.replan.session import NEXT_PHASES, TIMING, Phase, ProtocolStateError, Session
from planners.division import Topology, divide
from planners.model import FaultType, Level, PathEstimate, Point, Scenario, Task
from planners.pipeline import Estimator, path_cost_raw

log = logging.getLogger(__name__)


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
    # What told of the fault ("battery", "system status", "link lost"): a new
    # indication is new information. A vehicle's MAV_STATE may say CRITICAL
    # a message before its battery says how little range is left, and the
    # task must be judged again against that range.
    cause: str = "none"


@dataclass(frozen=True)
class ProtocolConfig:
    """Timing of the protocol, in seconds of the agent's clock."""

    beacon_period_s: float = 0.25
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
    request_copies: int = 2  # sent this many times while collecting, retry_s apart
    # A neighbour counts in the circle only if it is within R now and still
    # is `link_horizon_s` later (see gcs_bridge.replan.neighbours).
    link_horizon_s: float = 1.0

    def scaled(self, k: float) -> ProtocolConfig:
        """Every wait (not the beacon period) times `k`: many agents sharing a
        few cores answer later than one agent per computer would."""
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


@dataclass(frozen=True)
class Action:
    """What the vehicle side must do after an allocation."""

    task: int | None  # None: exit (land or return)
    changed: bool
    # The estimate the allocation used for the new task (waypoints from the
    # evaluation position), so the vehicle side refines it instead of
    # estimating the same path again.
    path: PathEstimate | None = None


@dataclass(frozen=True)
class Output:
    send: tuple[Outgoing, ...] = ()
    actions: tuple[Action, ...] = ()
    events: tuple[Event, ...] = ()


def member_of(uav_id: int, own: OwnState) -> MemberState:
    """An agent's own state as it tells the others (and builds its `Uav` from)."""
    return MemberState(
        id=uav_id,
        pos=wire_point(own.position),
        task=own.task,
        fault=own.fault_type,
        level=own.level,
        range_m=own.range_m if math.isfinite(own.range_m) else None,
    )


def _out(message: Message, relay: bool = True) -> Outgoing:
    return Outgoing(kind_of(message), encode(message), relay=relay)


class ReplanProtocol:
    """One agent's protocol state; see the module docstring for the messages."""

    def __init__(
        self,
        uav_id: int,
        scenario: Scenario,
        estimate: Estimator,
        config: ProtocolConfig | None = None,
    ) -> None:
        self.uav_id = uav_id
        self.scenario = scenario
        self.estimate = estimate
        self.config = config or ProtocolConfig()
        self.tasks: dict[int, Task] = {t.id: t for t in scenario.tasks}
        self.neighbours = NeighbourTable(
            scenario.comm_radius_m, self.config.neighbour_timeout_s, self.config.link_horizon_s
        )
        self.own: OwnState | None = None  # None until the first update: not yet in the swarm
        self.down: set[int] = set()
        self.session: Session | None = None
        self.resolved: set[Sid] = set()  # request ids already handled
        self.pending: dict[int, Request] = {}  # requests heard while busy
        self.dropped: Counter[str] = Counter()  # invalid messages, by kind
        self._request_no = 0
        self._seen: tuple[FaultType, Level, str] | None = None  # the fault state handled
        # own task -> (estimate, cost) that made this UAV ask, kept for the epoch
        self._asked_with: tuple[int, PathEstimate, float] | None = None
        self._next_beacon = math.inf
        self._my_request: Request | None = None
        self._last_ack: Ack | None = None  # to re-ack when our ack was lost
        self._flying: int | None = None  # the task our last allocation gave us
        self._send: list[Outgoing] = []
        self._actions: list[Action] = []
        self._events: list[Event] = []

    # -- inputs --------------------------------------------------------------------------

    def update(self, own: OwnState, now: float) -> Output:
        """The agent's own state changed (a telemetry update): the only way in for it."""
        first = self.own is None
        self.own = own
        if first:
            self._beacon(now)
        self._check_own(now)
        return self._flush()

    def next_timer(self) -> float | None:
        if self.own is None:
            return None
        s = self.session
        if s is None:
            return self._next_beacon
        return min(self._next_beacon, s.deadline, s.next_retry)

    def on_timer(self, now: float) -> Output:
        if self.own is None:
            return Output()
        if now >= self._next_beacon:
            self._beacon(now)
        s = self.session
        if s is not None and now >= s.next_retry:
            self._retry(s, now)
        if s is not None and self.session is s and now >= s.deadline:
            self._deadline(s, now)
        return self._flush()

    def on_peer_event(self, event: PeerEvent, now: float) -> Output:
        if event.state is not PeerState.DOWN:
            self.down.discard(event.peer)
            return Output()
        self.down.add(event.peer)
        self.neighbours.forget(event.peer)
        s = self.session
        if self.own is None or s is None or s.sid is None:
            return Output()  # still collecting: the division leaves the dead out
        if s.sid[0] == event.peer and s.phase in (Phase.JOINED, Phase.ROSTERED):
            # Our centre died: divide again on the requests of the living and
            # join the centre that rule gives, rather than time out.
            log.info("U%d: centre U%d is down, dividing again", self.uav_id, event.peer)
            self._event(CentreLost(at=now, centre=event.peer))
            s.sid, s.roster = None, None
            s.estimates.clear()
            self._divide(s, now)
        elif s.sid[0] == self.uav_id and s.phase is Phase.GATHER and event.peer in s.expected:
            s.expected = s.expected - {event.peer}
            self._maybe_roster(s, now)
        elif s.sid[0] == self.uav_id and s.phase is Phase.ESTIMATE:
            self._maybe_inputs(s, now)  # a dead member's estimates will not come
        return self._flush()

    def on_delivery(self, delivery: Delivery, now: float) -> Output:
        if self.own is None:
            return Output()  # not in the swarm yet
        try:
            message = decode(delivery.kind, delivery.payload)
        except WireError as exc:
            # Authenticated peers run this same code, so an invalid message
            # is a bug or a version mismatch: drop it, never crash the agent.
            self.dropped[delivery.kind] += 1
            log.warning("U%d: bad message from U%d: %s", self.uav_id, delivery.origin, exc)
            return Output()
        match message:
            case Beacon():
                self._on_beacon(delivery, message, now)
            case Request():
                self._on_request(delivery, message, now)
            case Join():
                self._on_join(delivery, message, now)
            case Roster():
                self._on_roster(delivery, message, now)
            case Estimates():
                self._on_estimates(delivery, message, now)
            case Inputs():
                self._on_inputs(delivery, message, now)
            case Ack():
                self._on_ack(delivery, message, now)
            case Decision():
                self._on_decision(delivery, message, now)
        return self._flush()

    # -- output ----------------------------------------------------------------------------

    def _flush(self) -> Output:
        out = Output(tuple(self._send), tuple(self._actions), tuple(self._events))
        self._send.clear()
        self._actions.clear()
        self._events.clear()
        return out

    def _event(self, event: Event) -> None:
        self._events.append(event)

    # -- own state and beacons ----------------------------------------------------------

    def _own(self) -> OwnState:
        assert self.own is not None, "no own state yet"
        return self.own

    def member_state(self) -> MemberState:
        return member_of(self.uav_id, self._own())

    def _beacon(self, now: float) -> None:
        vx, vy = self._own().velocity
        self._send.append(_out(Beacon(self.member_state(), (vx, vy)), relay=False))
        self._next_beacon = now + self.config.beacon_period_s

    def _on_beacon(self, d: Delivery, b: Beacon, now: float) -> None:
        if d.envelope.hop == 0 and b.state.id == d.origin and b.state.pos is not None:
            self.neighbours.heard(d.origin, b.state.pos, b.vel, now)

    def circle(self, now: float) -> frozenset[int]:
        """UAVs in this agent's communication circle at the evaluation time."""
        links = self.scenario.links
        if links is not None:
            return frozenset(links.get(self.uav_id, frozenset()) - self.down)
        own = self._own()
        return self.neighbours.circle(own.position, own.velocity, now)

    def _needs_replan(self) -> bool:
        st = self._own()
        if st.fault_type is FaultType.NF:
            return True
        if st.fault_type is FaultType.AF and st.task is not None:
            est = self.estimate(self.member_state().to_uav(self.scenario.params),
                                self.tasks[st.task])
            # Kept for this epoch's estimates: the allocation must judge the
            # task with the same estimate that made this UAV ask (a later one,
            # from further along, may say the task is reachable after all).
            self._asked_with = (st.task, est, path_cost_raw(est, self.scenario))
            return est.length_m > st.range_m
        return False

    def _check_own(self, now: float) -> None:
        """Request replanning once per fault state (type, level, cause) that
        leaves the task undoable.

        A task given by an allocation is trusted: the allocation checked it
        against the range at the evaluation position, and re-checking it from
        each new position would start epochs on estimation noise alone.
        """
        st = self._own()
        if st.fault_type is None:
            self._seen = None
            return
        fault = (st.fault_type, st.level, st.cause)
        if fault == self._seen:
            return
        if self.session is not None and self.session.phase is not Phase.COLLECT:
            return  # a new epoch after the running session ends (`_close` looks again)
        self._seen = fault
        needs = self._needs_replan()
        asked = self._asked_with
        estimate = (asked[1].length_m, asked[2]) if asked is not None else None
        self._event(
            FaultDetected(
                at=now, fault=fault[0].value, level=int(fault[1]), task=st.task, estimate=estimate
            )
        )
        if not needs:
            return
        self._request_no += 1
        self._my_request = Request(
            rid=(self.uav_id, self._request_no),
            level=st.level,
            circle=tuple(sorted(self.circle(now))),
            pos=wire_point(st.position),
            task=st.task,
        )
        s = self._open_session(now)
        s.requests[self.uav_id] = self._my_request
        self._extend_collection(s, now)
        s.request_copies_left = self.config.request_copies - 1
        s.next_retry = now + self.config.retry_s
        self._event(RequestSent(at=now, circle=self._my_request.circle, task=st.task))
        self._send.append(_out(self._my_request))

    # -- sessions ---------------------------------------------------------------------------

    def _open_session(self, now: float) -> Session:
        if self.session is None:
            self.session = Session(opened_at=now, deadline=now + self.config.request_window_s)
            self.session.requests.update(self.pending)
            self.pending.clear()
        return self.session

    def _enter(self, s: Session, phase: Phase, now: float) -> None:
        """Move the session to `phase` (the table's rule), with that phase's timers."""
        if phase not in NEXT_PHASES[s.phase]:
            raise ProtocolStateError(f"U{self.uav_id}: session {s.phase.value} -> {phase.value}")
        s.phase = phase
        window, resend = TIMING[phase]
        if window is not None:
            s.deadline = now + getattr(self.config, window)
        s.next_retry = now + self.config.retry_s if resend else math.inf

    def _close(self, now: float, outcome: str) -> None:
        s = self.session
        if s is None:
            return
        for req in s.requests.values():
            self.resolved.add(req.rid)
        self._event(SessionClosed(at=now, outcome=outcome, sid=s.sid))
        self.session = None
        self._my_request = None
        self._asked_with = None
        # The next epoch: a fault of our own that came during the session, and
        # the requests heard meanwhile (but not those this session handled).
        self._check_own(now)
        self.pending = {c: r for c, r in self.pending.items() if r.rid not in self.resolved}
        if self.pending:
            self._open_session(now)

    def _on_request(self, d: Delivery, r: Request, now: float) -> None:
        if r.rid[0] != d.origin or r.rid in self.resolved:
            return
        s = self.session
        if s is None or s.phase is Phase.COLLECT:
            known = s.requests.get(r.rid[0]) if s is not None else None
            if known is not None and known.rid == r.rid:
                return  # a copy of one we have
            s = self._open_session(now)
            s.requests[r.rid[0]] = r
            self._extend_collection(s, now)
        elif not r.again and all(q.rid != r.rid for q in s.requests.values()):
            self.pending[r.rid[0]] = r  # a new fault while busy: the next epoch

    def _extend_collection(self, s: Session, now: float) -> None:
        """A new request (heard or our own) keeps the collection open a little."""
        cfg = self.config
        s.deadline = min(
            max(s.deadline, now + cfg.request_window_s), s.opened_at + cfg.collect_max_s
        )

    def _retry(self, s: Session, now: float) -> None:
        s.next_retry = now + self.config.retry_s
        if s.phase is Phase.COLLECT:
            if s.request_copies_left > 0 and self._my_request is not None:
                s.request_copies_left -= 1
                self._send.append(_out(struct_replace(self._my_request, again=True)))
            else:
                s.next_retry = math.inf
        elif s.phase is Phase.GATHER:
            # For the expected members that have not joined: they are in our
            # circle, so one hop reaches them and nobody needs to relay it.
            if s.expected - set(s.joins) and self._my_request is not None:
                again = struct_replace(self._my_request, again=True)
                self._send.append(_out(again, relay=False))
        elif s.phase is Phase.JOINED:
            self._send.append(self._join_msg(s))
        elif s.phase is Phase.ROSTERED:
            self._send.append(self._estimates_msg(s))
        elif s.phase is Phase.ESTIMATE and s.roster is not None:
            self._send.append(_out(s.roster))
        elif s.phase is Phase.CONFIRM and s.inputs is not None:
            self._send.append(_out(s.inputs))
        elif s.phase is Phase.DECIDE and s.sid is not None:
            self._send.append(_out(Decision(s.sid, s.final)))

    def _deadline(self, s: Session, now: float) -> None:
        if s.phase is Phase.COLLECT:
            self._divide(s, now)
        elif s.phase is Phase.GATHER:
            self._send_roster(s, now)
        elif s.phase is Phase.ESTIMATE:
            self._send_inputs(s, now)
        elif s.phase is Phase.CONFIRM:
            self._count_acks(s, now, final=True)
        elif s.phase is Phase.DECIDE:
            self._close(now, "decided_partially")
        else:  # a member phase: the centre went silent
            log.warning("U%d: session %s timed out in %s", self.uav_id, s.sid, s.phase.value)
            self._close(now, f"timeout_{s.phase.value}")

    # -- division ---------------------------------------------------------------------------

    def _divide(self, s: Session, now: float) -> None:
        """Run the reference division on the requests heard; decide this agent's role."""
        reqs = {c: r for c, r in s.requests.items() if c not in self.down}
        if not reqs:
            self._close(now, "no_request")
            return
        # The circles as their centres sent them: `down` also holds peers
        # merely out of radio range for a while, which differs from agent to
        # agent, and every agent must divide on the same lists.
        circle = {c: frozenset(r.circle) for c, r in reqs.items()}
        # A link is symmetric: two moving centres measure their distance from
        # beacons of different ages, and near R one may count the other while
        # the other does not. Every agent closes the same lists the same way.
        for m, r in reqs.items():
            for n in r.circle:
                if n in circle and m not in circle[n]:
                    circle[n] = circle[n] | {m}
        # Positions break ties between centres: neighbours' from beacons, the
        # centres' from their requests, ours from our own state.
        positions = self.neighbours.positions(now)
        positions.update({c: r.pos for c, r in reqs.items() if r.pos is not None})
        own = wire_point(self._own().position)
        if own is not None:
            positions[self.uav_id] = own
        if self.uav_id not in circle:
            circle[self.uav_id] = self.circle(now)
        subs = divide(
            Topology(circle, positions), sorted(reqs), {c: int(r.level) for c, r in reqs.items()}
        )
        mine = next((sub for sub in subs if self.uav_id in sub.members), None)
        if mine is None:
            self._close(now, "not_involved")
            return
        s.sid = (mine.centre, reqs[mine.centre].rid[1])
        self._event(SubsystemChosen(at=now, centre=mine.centre, heard=tuple(sorted(reqs))))
        if mine.centre == self.uav_id:
            # Expect every UAV that the same rule, on our beacon table, puts here.
            s.expected = frozenset(mine.members) - s.elsewhere - self.down
            s.joins.update(s.early_joins)
            s.joins[self.uav_id] = self.member_state()
            self._enter(s, Phase.GATHER, now)
            self._maybe_roster(s, now)
        else:
            self._enter(s, Phase.JOINED, now)
            self._send.append(self._join_msg(s))

    def _join_msg(self, s: Session) -> Outgoing:
        assert s.sid is not None
        return _out(Join(s.sid, self.member_state()))

    def _on_join(self, d: Delivery, j: Join, now: float) -> None:
        s = self.session
        if s is None or j.state.id != d.origin:
            return
        if s.phase is Phase.COLLECT:
            # A member that divided before us: keep its join for when we have
            # divided too (if we turn out to be its centre), instead of
            # making it wait a retry period to send it again.
            if self._my_request is not None and j.sid == self._my_request.rid:
                s.early_joins[d.origin] = j.state
            return
        if s.sid is None or s.sid[0] != self.uav_id:
            return
        if j.sid != s.sid:
            # It joined another centre: stop waiting for it (our guess of its
            # choice used a beacon position that may be a little old).
            if s.phase is Phase.GATHER and d.origin in s.expected:
                s.expected = s.expected - {d.origin}
                self._maybe_roster(s, now)
            return
        if s.phase is Phase.GATHER:
            s.joins[d.origin] = j.state
            self._maybe_roster(s, now)
            return
        if s.roster is None:
            return
        late = d.origin not in s.roster.members
        if late and s.phase is Phase.ESTIMATE and j.state.task in (None, *s.roster.tasks):
            # A late joiner that brings no new task can still be counted: the
            # others' estimates cover every task it could take.
            s.joins[d.origin] = j.state
            s.roster = struct_replace(s.roster, members=tuple(sorted(s.joins)))
        # The roster again: the member missed it, or learns it is not in it
        # (and stops waiting) when it joined too late.
        self._send.append(_out(s.roster))

    def _maybe_roster(self, s: Session, now: float) -> None:
        if s.expected <= set(s.joins):
            self._send_roster(s, now)

    def _send_roster(self, s: Session, now: float) -> None:
        assert s.sid is not None
        members = tuple(sorted(s.joins))
        tasks = tuple(sorted({st.task for st in s.joins.values() if st.task is not None}))
        s.roster = Roster(s.sid, members, tasks)
        self._enter(s, Phase.ESTIMATE, now)
        self._event(SubsystemFormed(at=now, centre=self.uav_id, members=members))
        s.estimates[self.uav_id] = self._my_estimates(s, tasks)
        self._send.append(_out(s.roster))
        self._maybe_inputs(s, now)

    # -- estimates and inputs -----------------------------------------------------------------

    def _my_estimates(self, s: Session, tasks: Sequence[int]) -> dict[int, Estimate]:
        """Path length and cost to each task; the paths are kept for the vehicle side."""
        me = self.member_state().to_uav(self.scenario.params)
        if not me.can_fly:
            return {}
        out: dict[int, Estimate] = {}
        for t in tasks:
            if self._asked_with is not None and self._asked_with[0] == t:
                _, est, cost = self._asked_with
            else:
                est = self.estimate(me, self.tasks[t])
                cost = path_cost_raw(est, self.scenario)
            s.paths[t] = est
            out[t] = to_estimate(est, cost)
        return out

    def _estimates_msg(self, s: Session) -> Outgoing:
        assert s.roster is not None
        if self.uav_id not in s.estimates:
            s.estimates[self.uav_id] = self._my_estimates(s, s.roster.tasks)
        return _out(
            Estimates(s.roster.sid, self.uav_id, self.member_state(), s.estimates[self.uav_id])
        )

    def _on_roster(self, d: Delivery, r: Roster, now: float) -> None:
        s = self.session
        if s is not None and s.sid != r.sid and r.sid[0] == d.origin:
            self._led_elsewhere(s, {r.sid[0], *r.members}, now)
            return
        if s is None or s.sid != r.sid or r.sid[0] != d.origin or s.phase is not Phase.JOINED:
            return
        if self.uav_id not in r.members:
            self._close(now, "not_in_roster")
            return
        s.roster = r
        self._enter(s, Phase.ROSTERED, now)
        self._event(SubsystemFormed(at=now, centre=r.sid[0], members=r.members))
        self._send.append(self._estimates_msg(s))

    def _led_elsewhere(self, s: Session, uavs: set[int], now: float) -> None:
        """Another centre's roster or inputs: its centre and members will not
        join us (they divided on requests we did not all hear), so do not
        wait for them; a UAV that divided differently from us may be
        expected by a centre it never heard."""
        s.elsewhere |= uavs - {self.uav_id}
        if s.phase is Phase.GATHER and s.expected & s.elsewhere:
            s.expected = s.expected - s.elsewhere
            self._maybe_roster(s, now)

    def _on_estimates(self, d: Delivery, e: Estimates, now: float) -> None:
        s = self.session
        if (
            s is None
            or s.roster is None
            or s.sid is None
            or s.sid[0] != self.uav_id
            or e.sid != s.sid
            or e.uav != d.origin
            or d.origin not in s.roster.members
        ):
            return
        if s.phase is Phase.ESTIMATE:
            s.estimates[d.origin] = e.est
            s.joins[d.origin] = e.state
            self._maybe_inputs(s, now)
        elif s.phase is Phase.CONFIRM and s.inputs is not None:
            self._send.append(_out(s.inputs))  # it missed them

    def _maybe_inputs(self, s: Session, now: float) -> None:
        assert s.roster is not None
        if set(s.roster.members) - self.down <= set(s.estimates):
            self._send_inputs(s, now)

    def _send_inputs(self, s: Session, now: float) -> None:
        assert s.roster is not None and s.sid is not None
        members = [m for m in s.roster.members if m in s.estimates]
        s.inputs = Inputs(
            s.sid,
            s.roster.tasks,
            tuple(s.joins[m] for m in members),
            {m: s.estimates[m] for m in members},
        )
        self._enter(s, Phase.CONFIRM, now)
        s.digest = self._apply_inputs(s, s.inputs, now)
        s.acks[self.uav_id] = s.digest
        self._send.append(_out(s.inputs))
        self._count_acks(s, now, final=False)

    def _on_inputs(self, d: Delivery, inp: Inputs, now: float) -> None:
        s = self.session
        if inp.sid[0] != d.origin:
            return
        mine = self.uav_id in inp.member_ids
        if s is not None and s.sid != inp.sid and not mine:
            self._led_elsewhere(s, set(inp.member_ids), now)
            return
        waiting = s is not None and s.phase in (Phase.JOINED, Phase.ROSTERED)
        if s is not None and s.sid == inp.sid and waiting and mine:
            digest = self._apply_inputs(s, inp, now)
            s.digest = digest
            self._last_ack = Ack(inp.sid, self.uav_id, digest)
            self._close(now, "allocated")
            self.resolved.add(inp.sid)
            self._send.append(_out(self._last_ack))
        elif self._last_ack is not None and self._last_ack.sid == inp.sid and mine:
            self._send.append(_out(self._last_ack))  # our ack was lost: answer again

    def _on_ack(self, d: Delivery, a: Ack, now: float) -> None:
        s = self.session
        if s is None or a.sid != s.sid or a.uav != d.origin:
            return
        if s.phase is Phase.CONFIRM:
            s.acks[d.origin] = a.digest
            self._count_acks(s, now, final=False)
        elif s.phase is Phase.DECIDE:
            s.acks[d.origin] = a.digest
            if all(v == s.digest for v in s.acks.values()):
                self._close(now, "decided")

    def _count_acks(self, s: Session, now: float, *, final: bool) -> None:
        """Once every member acknowledged (or at the deadline, `final`): close
        when all computed the centre's assignment; when some computed another
        (a solver that differs between machines, say) the centre's decides,
        and is sent until they acknowledge it."""
        assert s.inputs is not None and s.sid is not None
        members = set(s.inputs.member_ids)
        if not final and not members <= set(s.acks):
            return
        agreed = sum(1 for v in s.acks.values() if v == s.digest)
        self._event(AcksCounted(at=now, agreed=agreed, members=len(members)))
        if agreed < len(s.acks):
            log.warning(
                "U%d: session %s: %d of %d members computed another assignment; "
                "sending the centre's", self.uav_id, s.sid, len(s.acks) - agreed, len(members),
            )
            self._enter(s, Phase.DECIDE, now)
            self._send.append(_out(Decision(s.sid, s.final)))
        else:
            self._close(now, "confirmed" if agreed == len(members) else "partially_confirmed")

    def _on_decision(self, d: Delivery, dec: Decision, now: float) -> None:
        """Our centre decided, after acknowledgements that differed: fly its
        assignment (also when its INPUTS never reached us)."""
        if dec.sid[0] != d.origin or self.uav_id not in dec.assignment:
            return
        task = dec.assignment[self.uav_id]
        digest = digest_of(dec.assignment)
        s, last = self.session, self._last_ack
        if s is not None and s.sid == dec.sid and s.phase in (Phase.JOINED, Phase.ROSTERED):
            before = self.member_state().task
            self._adopt(dec, task, before, s.paths.get(task) if task is not None else None, now)
            self._close(now, "decided")
            self.resolved.add(dec.sid)
        elif last is not None and last.sid == dec.sid and digest != last.digest:
            self._adopt(dec, task, self._flying, None, now)
        elif last is None or last.sid != dec.sid:
            return
        self._last_ack = Ack(dec.sid, self.uav_id, digest)
        self._send.append(_out(self._last_ack))

    def _adopt(
        self, dec: Decision, task: int | None, before: int | None,
        path: PathEstimate | None, now: float,
    ) -> None:
        self._event(DecisionAdopted(at=now, sid=dec.sid, task=task, before=before))
        if task != before:
            self._actions.append(Action(task, True, path))
        self._flying = task

    # -- the allocation ---------------------------------------------------------------------

    def _apply_inputs(self, s: Session, inputs: Inputs, now: float) -> str:
        """Compute the subsystem's allocation from INPUTS; act on our own part."""
        _, final = allocate_inputs(inputs, self.scenario)
        self._event(AllocationAgreed(at=now, sid=inputs.sid, assignment=final, inputs=inputs))
        s.final = final
        me = inputs.member(self.uav_id)
        assert me is not None
        new = final.get(self.uav_id)
        self._flying = new
        changed = new != me.task
        path = s.paths.get(new) if changed and new is not None else None
        self._actions.append(Action(new, changed, path))
        return digest_of(final)


