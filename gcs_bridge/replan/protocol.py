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
   requests until none came for `request_window_s`, and for at least a
   heartbeat period plus that window after the first (faults that strike
   together show that far apart in telemetry), at most `collect_max_s` (or
   that span, when longer); then it runs the same `planners.division.divide`
   on what it heard and so decides locally which centre survives and which one it
   joins. A centre sends its request again every `retry_s` while it is
   collecting (`request_copies` in all) and while UAVs it expects have not
   joined: a member that missed it (one lost reception, when the centre is
   its only path) still joins within the window.
3. JOIN (relayed once, resent until answered): a member sends its state to
   its centre, and (`estimate_ahead`) its estimates of the roster's likely
   tasks; absorbed centres join too.
4. ROSTER (centre, resent): the members and their original tasks. The centre
   waits until every UAV it expects has joined or `join_window_s` ends; it
   keeps joins heard before it divided, and stops waiting for a UAV that is
   down or listed in another centre's roster or inputs.
5. ESTIMATES (each member, computed in parallel, resent): its path length and
   cost (9) from its evaluation position to each task of the roster; not
   sent by the members the roster names in `have`, whose join covered it.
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

Recovery after the allocation: a task whose holder is lost (its token
gone: killed, or frozen past Zenoh's lease), never shows it in its beacons
within `handover_s`, or reports that its vehicle did not take the mission
(`OwnState.lost_task`) is an orphan. What the holder had is taken from the
newest knowledge: an allocation we computed, INPUTS we heard, its beacons.
The agents that noticed ask for it in a REQUEST's `orphans`, in turns by id
so that one asks; the division gives each orphan to one subsystem
(`orphan_owners`), whose roster lists it with the members' tasks.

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
    OrphanFound,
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
from planners.division import Subsystem, Topology, divide
from planners.model import FaultType, Level, PathEstimate, Point, Scenario, Task, distance
from planners.pipeline import Estimator, path_cost_raw

log = logging.getLogger(__name__)

# A peer that went down this long after we last heard of it had left us
# anyway: its task is not ours to speak for. Longer than the Zenoh lease
# (10 s), after which a frozen peer's token goes.
SILENT_MAX_S = 30.0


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
    reached: bool = False  # at its task's last waypoint: the task is done
    # A task an allocation gave this UAV that its vehicle did not take (the
    # upload failed or was refused, or the start failed): another must fly it.
    lost_task: int | None = None
    # False once a mission failed or the flight is over: this UAV estimates
    # only the task it flies, so no allocation gives it another.
    takes_new: bool = True
    # How long after it strikes a fault may first show in this vehicle's
    # telemetry: one heartbeat period (HEARTBEAT's MAV_STATE is what tells a
    # motor failure in `gcs_bridge.mavlink.faults`, and PX4 sends it at 1 Hz
    # whatever SET_MESSAGE_INTERVAL asks), on the agent's clock. 0: the state
    # changes the moment the fault strikes (a scripted state).
    telemetry_period_s: float = 0.0


@dataclass(frozen=True)
class Known:
    """What another UAV holds, as far as this agent knows."""

    task: int | None
    allocated: bool  # from an allocation (ours, or INPUTS heard), not beacons alone
    at: float  # when we learnt it
    done: bool  # its beacons say it reached the task


@dataclass(frozen=True)
class ProtocolConfig:
    """Timing of the protocol, in seconds of the agent's clock."""

    beacon_period_s: float = 0.25
    neighbour_timeout_s: float = 2.0  # a neighbour not heard for this long is gone
    # Collect requests until none came for request_window_s, at most
    # collect_max_s: faults that strike together belong in one epoch. Their
    # requests reach every agent that divides on them within two hops of
    # radio delay (10 ms each in the emulation) plus the spread of their
    # detection (up to 13 ms measured: each bridge reacts to its vehicle's
    # next telemetry message); 60 ms is twice that. It was 150 ms, which was
    # half of the 4.2.2 loop's fault-to-ACK time. A fault that struck with
    # the first request's may show a heartbeat period later in its own
    # vehicle's telemetry (`OwnState.telemetry_period_s`), so collecting also
    # lasts that period plus this window from the first request on.
    request_window_s: float = 0.06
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
    # After an allocation, a member has this long to show its new task in its
    # beacons (one upload, with retries on a lossy link); a member that falls
    # silent or shows another task is taken for lost and its task requested
    # again. At most `orphan_tries` epochs are started for one task.
    handover_s: float = 6.0
    orphan_tries: int = 3
    # Estimate the tasks a roster will likely list while waiting for it (and
    # refine the likely new paths): it spends the CPU the collection wait
    # leaves idle on latency, also in a host of many agents (fleet_100, 25
    # agents a process: last ACK 574 ms median with it, 689 without).
    estimate_ahead: bool = True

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
            handover_s=k * self.handover_s,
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
        # (own task, from where, estimate, cost) that made this UAV ask, kept
        # for the epoch
        self._asked_with: tuple[int, Point, PathEstimate, float] | None = None
        self._next_beacon = math.inf
        self._my_request: Request | None = None
        self._last_ack: Ack | None = None  # to re-ack when our ack was lost
        self._flying: int | None = None  # the task our last allocation gave us
        # That task, (task,), until the vehicle side shows it or says it could
        # not take it: a transfer under way delays it, and meanwhile the others
        # must hear the task we are committed to, not the one we leave.
        self._committed: tuple[int | None] | None = None
        # Who holds which task, for the tasks of UAVs that are lost: each
        # neighbour's from its beacons (task, reached, when heard), and what
        # our allocations gave the others until their beacons show it.
        self._holds: dict[int, tuple[int | None, bool, float]] = {}
        # where each was last heard (kept past a timeout, unlike the circle's table)
        self._last_pos: dict[int, Point] = {}
        self._handover: dict[int, tuple[int, float]] = {}  # uav -> (task, deadline)
        # The last INPUTS heard that name each UAV (other subsystems' too, as
        # relays bring them), and when: what it was given can be computed.
        self._inputs_of: dict[int, tuple[Inputs, float]] = {}
        self._computed: dict[Sid, dict[int, int | None]] = {}  # the last allocations known
        # requester -> (its task, when): replanned by a subsystem we divided
        # out of; we do not learn how, and do not speak for that task
        self._elsewhere: dict[int, tuple[int, float]] = {}
        # task -> (its lost holder, when to request it unless another has)
        self._orphans: dict[int, tuple[int, float]] = {}
        self._orphan_tries: Counter[int] = Counter()
        # holder -> (task, when, we are in the circle): orphan requests heard
        self._spoken: dict[int, tuple[int, float, bool]] = {}
        self._lost_seen: int | None = None  # our own lost task, already reported
        self._judge_at = math.inf  # a fault to judge with a path estimate, at this time
        self._send: list[Outgoing] = []
        self._actions: list[Action] = []
        self._events: list[Event] = []

    # -- inputs --------------------------------------------------------------------------

    def update(self, own: OwnState, now: float) -> Output:
        """The agent's own state changed (a telemetry update): the only way in for it."""
        first = self.own is None
        self.own = own
        if self._committed is not None:
            # Settled when the vehicle side shows the task, or says it could
            # not take it (an exit, None, is never "lost": no lost task is no answer).
            task = self._committed[0]
            if task == own.task or (task is not None and task == own.lost_task) \
                    or not own.takes_new:
                self._committed = None
        if first:
            self._beacon(now)
        if own.lost_task is not None and own.lost_task != self._lost_seen:
            self._lost_seen = own.lost_task
            self._orphan(own.lost_task, self.uav_id, "mission refused", now, allocated=True)
        self._check_own(now)
        return self._flush()

    def next_timer(self) -> float | None:
        if self.own is None:
            return None
        t = min((due for _, due in self._handover.values()), default=self._next_beacon)
        t = min(t, self._judge_at)
        s = self.session
        if s is None:  # orphans wait for no session of ours; one that closes requests them
            return min(self._next_beacon, t, *(at for _, at in self._orphans.values()))
        # Estimates to make ahead are due at once (the session's opening is past).
        ahead = s.opened_at if s.ahead else math.inf
        return min(self._next_beacon, t, s.deadline, s.next_retry, ahead)

    def on_timer(self, now: float) -> Output:
        if self.own is None:
            return Output()
        if now >= self._next_beacon:
            self._beacon(now)
        if now >= self._judge_at:
            self._judge_at = math.inf
            self._check_own(now, deferred=True)
        self._check_handovers(now)
        self._request_orphans(now)
        s = self.session
        if s is not None and now >= s.next_retry:
            self._retry(s, now)
        if s is not None and self.session is s and now >= s.deadline:
            self._deadline(s, now)
        s = self.session
        if s is not None and s.ahead and not self._send:
            # Nothing else to do: one estimate of a task the roster will
            # likely list (one per call, so that deliveries come in between).
            t = s.ahead.pop(0)
            if self._estimable(s, t):
                self._path_to(s, t)
        return self._flush()

    def on_peer_event(self, event: PeerEvent, now: float) -> Output:
        if event.state is not PeerState.DOWN:
            self.down.discard(event.peer)
            return Output()
        self.down.add(event.peer)
        self._peer_lost(event, now)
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
        """Our own state as we tell it: with the task we are committed to."""
        assert self.own is not None, "no own state yet"
        if self._committed is not None and self.own.task != self._committed[0]:
            return replace(self.own, task=self._committed[0])
        return self.own

    def member_state(self) -> MemberState:
        return member_of(self.uav_id, self._own())

    def _beacon(self, now: float) -> None:
        own = self._own()
        vx, vy = own.velocity
        beacon = Beacon(self.member_state(), (vx, vy), reached=own.reached)
        self._send.append(_out(beacon, relay=False))
        self._next_beacon = now + self.config.beacon_period_s

    def _on_beacon(self, d: Delivery, b: Beacon, now: float) -> None:
        if d.envelope.hop != 0 or b.state.id != d.origin:
            return
        if b.state.pos is not None:
            self.neighbours.heard(d.origin, b.state.pos, b.vel, now)
            self._last_pos[d.origin] = b.state.pos
        self._holds[d.origin] = (b.state.task, b.reached, now)
        due = self._handover.get(d.origin)
        if due is not None and (b.state.task == due[0] or due[1] == math.inf):
            # It flies what the allocation gave it; or, heard again after its
            # handover time, it says for itself what it flies.
            del self._handover[d.origin]

    # -- tasks whose holder is lost ---------------------------------------------------------

    def _peer_lost(self, event: PeerEvent, now: float) -> None:
        """A peer is down. If its process is gone (its token deleted: killed,
        or frozen until Zenoh's lease ran out) and it held a task that is ours
        to speak for (we heard it, or gave it the task), the task is asked for
        again. Silence alone is not enough: a UAV that flew out of range, or
        whose predicted position jumped to a new path, is silent too (the
        campaign found both), so a timeout only keeps what we know of it for
        when its token goes. A peer that "left" stopped on purpose (its
        leaving token came first): its vehicle flies on, nothing is lost.
        """
        peer = event.peer
        if event.reason not in ("token_deleted", "left"):
            return
        known = self._task_of(peer, now)
        held = self._holds.get(peer)
        ours = peer in self._handover or (held is not None and now - held[2] <= SILENT_MAX_S)
        elsewhere = self._elsewhere.get(peer)
        for table in (self._handover, self._holds, self._inputs_of, self._elsewhere):
            table.pop(peer, None)
        # It asked for that task in a subsystem not ours, whose outcome we lack.
        asked_elsewhere = known is not None and not known.allocated and (
            elsewhere is not None and elsewhere[0] == known.task
            and now - elsewhere[1] <= SILENT_MAX_S
        )
        if (event.reason == "token_deleted" and ours and known is not None
                and known.task is not None and not known.done and not asked_elsewhere):
            self._orphan(known.task, peer, "lost", now, allocated=known.allocated)
        self._last_pos.pop(peer, None)  # after: the turns to ask go by where it was

    def _task_of(self, uav: int, now: float) -> Known | None:
        """What `uav` holds by our newest knowledge of it: an allocation we
        computed (until its beacons show it), else INPUTS we heard unless its
        beacons are clearly newer (we compute what they gave it), else its beacons;
        None when we know nothing of it from the last `SILENT_MAX_S`."""
        due = self._handover.get(uav)
        if due is not None:
            return Known(due[0], True, now, False)
        held = self._holds.get(uav)
        heard = self._inputs_of.get(uav)
        # A beacon less than a beacon period after the INPUTS may have been
        # sent before the UAV applied them.
        if heard is not None and now - heard[1] <= SILENT_MAX_S and (
            held is None or heard[1] + self.config.beacon_period_s > held[2]
        ):
            return Known(self._assignment(heard[0]).get(uav), True, heard[1], False)
        if held is not None and now - held[2] <= SILENT_MAX_S:
            return Known(held[0], False, held[2], held[1])
        return None

    def _assignment(self, inputs: Inputs) -> dict[int, int | None]:
        """The assignment of `inputs`, as every member computes it (cached by session)."""
        final = self._computed.get(inputs.sid)
        if final is None:
            final = allocate_inputs(inputs, self.scenario)[1]
            self._remember(inputs.sid, final)
        return final

    def _remember(self, sid: Sid, final: dict[int, int | None]) -> None:
        self._computed[sid] = final
        while len(self._computed) > 16:
            del self._computed[next(iter(self._computed))]

    def _expect(self, assignment: dict[int, int | None], now: float) -> None:
        """An allocation we computed: watch that the others take up their tasks."""
        due = now + self.config.handover_s
        for uav, task in assignment.items():
            if uav != self.uav_id and task is not None:
                self._handover[uav] = (task, due)

    def _check_handovers(self, now: float) -> None:
        """A member whose beacons, past the handover time, still show another
        task never got its new one (it missed INPUTS, or it did not apply it)."""
        for uav, (task, due) in list(self._handover.items()):
            if now < due:
                continue
            held = self._holds.get(uav)
            if held is not None and now - held[2] <= self.config.neighbour_timeout_s:
                del self._handover[uav]
                self._orphan(task, uav, "not taken", now, allocated=True)
            else:
                # Not heard lately: out of our range, or frozen. What it was
                # given stays our knowledge of it, for when its token goes.
                self._handover[uav] = (task, math.inf)

    def _flown_by_another(self, task: int, holder: int, now: float) -> bool:
        """A living UAV other than `holder` has `task` (or has done it): ours,
        by an allocation we know of, or by its fresh beacons."""
        if holder != self.uav_id and task == self._own().task:
            return True
        fresh = self.config.neighbour_timeout_s
        for uav in self._holds.keys() | self._handover.keys() | self._inputs_of.keys():
            if uav in (holder, self.uav_id) or uav in self.down:
                continue
            known = self._task_of(uav, now)
            if known is not None and known.task == task and (
                known.allocated or now - known.at <= fresh
            ):
                return True
        return False

    def _orphan(
        self, task: int, holder: int, reason: str, now: float, *, allocated: bool
    ) -> None:
        """`task` has no living holder that flies it: request it again.
        `allocated`: we know it from an allocation we computed, not only from
        the holder's beacons (which may predate that allocation)."""
        if task in self._orphans or self._flown_by_another(task, holder, now):
            return
        if self._orphan_tries[task] >= self.config.orphan_tries:
            return  # given up on (logged when it was)
        log.info("U%d: T%d of U%d is orphaned (%s)", self.uav_id, task, holder, reason)
        # Every neighbour of the lost UAV notices; the lowest id asks first,
        # and the others only when they heard nobody ask for the holder within
        # their turn. Those who know the holder's task from its beacons only
        # wait a turn more, for those who computed its last allocation.
        turn = 0
        if holder != self.uav_id:
            turn = self._proxy_rank(holder, self._last_pos.get(holder), now)
            turn += 0 if allocated else 1
        at = now + turn * self.config.retry_s
        spoken = self._spoken.get(holder)
        if spoken is not None and now - spoken[1] <= self._epoch_s():
            # Another asked for this holder already (we heard it before we
            # noticed the loss): its task, on its terms.
            task, at = spoken[0], self._after_spoken(holder, at, now)
            if task in self._orphans or self._flown_by_another(task, holder, now):
                return
        self._orphans[task] = (holder, at)
        self._event(OrphanFound(at=now, task=task, holder=holder, reason=reason))
        self._request_orphans(now)

    def _proxy_rank(self, holder: int, where: Point | None, now: float) -> int:
        """How many living UAVs of lower id than ours we know to be the
        holder's neighbours (within R of `where` it was last heard)."""
        links = self.scenario.links
        if links is not None:
            near = links.get(holder, frozenset()) & links.get(self.uav_id, frozenset())
            return sum(1 for u in near if u < self.uav_id and u not in self.down)
        if where is None:
            return 0
        r = self.scenario.comm_radius_m
        return sum(
            1
            for u, p in self.neighbours.positions(now).items()
            if u < self.uav_id and u != holder and u not in self.down and distance(p, where) <= r
        )

    def _heard_orphans(self, r: Request, now: float) -> None:
        """Another speaks for lost holders we were waiting to speak for. Its
        view of what they held is the better one: those who computed their
        last allocation speak first. If we are in its circle we should be in
        its subsystem: we wait, and ask only if a session of ours closes
        without the task allocated. If not, we give its epoch time to end and
        ask then, in our part of the field, if nobody we hear flies the task
        (its requester may have had nobody near to give it to)."""
        mine = self._my_request.orphan_tasks if self._my_request is not None else ()
        theirs = {h: t for t, h in r.orphans}
        for task, holder in r.orphans:  # also for a loss we notice only later
            self._spoken[holder] = (task, now, self.uav_id in r.circle)
        for task, (holder, at) in list(self._orphans.items()):
            if task in mine or (holder not in theirs and task not in r.orphan_tasks):
                continue
            del self._orphans[task]
            new = theirs.get(holder, task)
            if new not in mine:
                self._orphans[new] = (holder, self._after_spoken(holder, at, now))

    def _after_spoken(self, holder: int, at: float, now: float) -> float:
        """When to ask for `holder`'s task, another having asked for it:
        never by ourselves if we are in that requester's circle (a session of
        ours that ends without the task allocated asks for it), else after
        its epoch, if nobody we hear flies the task by then."""
        _, when, in_circle = self._spoken[holder]
        return math.inf if in_circle else max(at, when + self._epoch_s())

    def _epoch_s(self) -> float:
        cfg = self.config
        return self._collect_max() + cfg.join_window_s + cfg.estimate_window_s + cfg.ack_window_s

    def _due_orphans(self, now: float) -> tuple[tuple[int, int], ...]:
        return tuple(sorted((t, h) for t, (h, at) in self._orphans.items() if at <= now))

    def _request_orphans(self, now: float) -> None:
        """Request the orphans whose turn came, unless a session of ours is
        under way (then at its close)."""
        for task, (holder, at) in list(self._orphans.items()):
            if at <= now and self._flown_by_another(task, holder, now):
                del self._orphans[task]  # another epoch gave it to a UAV we hear
            elif self._orphan_tries[task] >= self.config.orphan_tries:
                log.warning("U%d: T%d stays unflown: %d epochs tried", self.uav_id, task,
                            self._orphan_tries[task])
                del self._orphans[task]
        s = self.session
        free = s is None or (s.phase is Phase.COLLECT and self._my_request is None)
        if free and self._due_orphans(now):
            self._send_request(now)

    def circle(self, now: float) -> frozenset[int]:
        """UAVs in this agent's communication circle at the evaluation time."""
        links = self.scenario.links
        if links is not None:
            return frozenset(links.get(self.uav_id, frozenset()) - self.down)
        own = self._own()
        return self.neighbours.circle(own.position, own.velocity, now)

    def _judged_cheaply(self) -> bool | None:
        """Whether our fault leaves the task undoable, where that is known
        without a path estimate (None: it takes one)."""
        st = self._own()
        if st.fault_type is FaultType.NF:
            return True
        if st.fault_type is not FaultType.AF or st.task is None:
            return False
        asked = self._asked_with
        if asked is not None and asked[:2] == (st.task, st.position):
            # One telemetry update can raise several assessments (system
            # status, then battery): the path from here is the same.
            return asked[2].length_m > st.range_m
        opened_here = self.session is None or self.session.pos == st.position
        if opened_here and distance(st.position, self.tasks[st.task].position) > st.range_m:
            # No path is shorter than the straight line: ask at once, without
            # the RRT* that would hold the request (and every relay through
            # this process) back. The session it opens estimates the task from
            # this same position.
            self._asked_with = None
            return True
        return None

    def _judged_by_estimate(self) -> bool:
        """Whether our AF fault leaves the task undoable, by a path estimate."""
        st = self._own()
        assert st.task is not None
        est = self.estimate(self.member_state().to_uav(self.scenario.params), self.tasks[st.task])
        # Kept for this epoch's estimates: the allocation must judge the task
        # with the same estimate that made this UAV ask (a later one, from
        # further along, may say the task is reachable after all).
        self._asked_with = (st.task, st.position, est, path_cost_raw(est, self.scenario))
        return est.length_m > st.range_m

    def _check_own(self, now: float, *, deferred: bool = False) -> None:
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
        cheap = self._judged_cheaply()
        if cheap is None and not deferred:
            # The path estimate (tens of ms) waits for the next timer call,
            # after what the socket already holds: the vehicle sends its
            # BATTERY_STATUS right after the HEARTBEAT that showed the fault,
            # and a read between the two would judge on half the news.
            self._judge_at = now
            return
        self._seen = fault
        needs = self._judged_by_estimate() if cheap is None else cheap
        asked = self._asked_with
        estimate = (asked[2].length_m, asked[3]) if asked is not None else None
        self._event(
            FaultDetected(
                at=now, fault=fault[0].value, level=int(fault[1]), task=st.task, estimate=estimate
            )
        )
        if needs:
            self._send_request(now)

    def _send_request(self, now: float) -> None:
        """Ask for replanning: for our own task, and for the orphans we hold."""
        st = self._own()
        orphans = self._due_orphans(now)
        self._orphan_tries.update(t for t, _ in orphans)
        self._request_no += 1
        circle = tuple(sorted(self.circle(now)))
        held = {self._holds[m][0] for m in circle if m in self._holds}
        self._my_request = Request(
            rid=(self.uav_id, self._request_no),
            level=st.level,
            circle=circle,
            pos=wire_point(st.position),
            task=st.task,
            orphans=orphans,
            held=tuple(sorted(t for t in held if t is not None)),
        )
        s = self._open_session(now)
        s.requests[self.uav_id] = self._my_request
        self._foresee(s, (st.task, *self._my_request.orphan_tasks))
        self._extend_collection(s, now)
        s.request_copies_left = self.config.request_copies - 1
        s.next_retry = now + self.config.retry_s
        self._event(RequestSent(at=now, circle=self._my_request.circle, task=st.task,
                                orphans=self._my_request.orphan_tasks))
        self._send.append(_out(self._my_request))

    # -- sessions ---------------------------------------------------------------------------

    def _open_session(self, now: float) -> Session:
        if self.session is None:
            self.session = Session(
                opened_at=now,
                deadline=now + self._first_window(),
                pos=self._own().position,
            )
            for r in self.pending.values():
                self._heard_in(self.session, r)
            self.pending.clear()
        return self.session

    def _heard_in(self, s: Session, r: Request) -> None:
        """Collect `r`. A request whose circle lists us will likely put its
        task in our roster, beside ours and those its circle flies: we
        estimate them while the requests are collected."""
        s.requests[r.rid[0]] = r
        if self.uav_id in r.circle:
            self._foresee(s, (r.task, *r.orphan_tasks, self._own().task, *r.held))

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
        for task, (holder, at) in list(self._orphans.items()):
            if at == math.inf:  # left to another's session, which did not allocate it
                self._orphans[task] = (holder, now)
        self.session = None
        self._my_request = None
        self._asked_with = None
        # The next epoch: a fault of our own that came during the session,
        # orphans still unallocated, and the requests heard meanwhile (but
        # not those this session handled).
        self.pending = {c: r for c, r in self.pending.items() if r.rid not in self.resolved}
        self._check_own(now)
        self._request_orphans(now)
        if self.pending:
            self._open_session(now)

    def _on_request(self, d: Delivery, r: Request, now: float) -> None:
        if r.rid[0] != d.origin or r.rid in self.resolved:
            return
        named = (*r.orphan_tasks, *([] if r.task is None else [r.task]))
        if any(t not in self.tasks for t in named):
            self.dropped[d.kind] += 1
            log.warning("U%d: request %s names a task not in the scenario", self.uav_id, r.rid)
            return
        self._heard_orphans(r, now)
        # The windows count from when the request was heard, which is earlier
        # than now when our loop was busy (a path estimate).
        heard = min(now, d.received_at)
        s = self.session
        if s is not None and s.phase is Phase.COLLECT and heard > s.deadline:
            # Our collection ended before this request was heard, but the busy
            # loop had not yet closed it: close it first, as an idle agent
            # would have, so that the request counts after it, as there.
            self._deadline(s, now)
            s = self.session
        if s is None or s.phase is Phase.COLLECT:
            known = s.requests.get(r.rid[0]) if s is not None else None
            if known is not None and known.rid == r.rid:
                return  # a copy of one we have
            s = self._open_session(heard)
            self._heard_in(s, r)
            self._extend_collection(s, heard)
        elif not r.again and all(q.rid != r.rid for q in s.requests.values()):
            self.pending[r.rid[0]] = r  # a new fault while busy: the next epoch

    def _first_window(self) -> float:
        """How long the first request keeps the collection open. Faults that
        strike together show in their vehicles' telemetry up to a heartbeat
        period apart (the vehicles' phases differ), and every agent that
        divides must have heard all of their requests. Every UAV's period is
        taken to be like our own vehicle's."""
        return self._own().telemetry_period_s + self.config.request_window_s

    def _collect_max(self) -> float:
        """The longest a collection lasts: `collect_max_s`, or the first
        window when that is longer (a slow heartbeat)."""
        return max(self.config.collect_max_s, self._first_window())

    def _extend_collection(self, s: Session, now: float) -> None:
        """A new request (heard or our own) keeps the collection open a little."""
        s.deadline = min(max(s.deadline, now + self.config.request_window_s),
                         s.opened_at + self._collect_max())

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
            missed = s.roster.tasks if s.phase is Phase.ROSTERED and s.roster else ()
            self._close(now, f"timeout_{s.phase.value}")
            # Our estimates went out, so the centre may have given us one of
            # the roster's tasks and counted it as flown; its handover watch
            # cannot tell once we are out of its hearing. Ask for those we
            # hear nobody fly (a chaos run left one with nobody that way).
            own = self._own().task
            for task in missed:
                if task != own:
                    self._orphan(task, self.uav_id, "inputs missed", now, allocated=False)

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
        for sub in subs:  # requests replanned in a subsystem we are not in
            if self.uav_id not in sub.members:
                for c in sub.members:
                    task = reqs[c].task if c in reqs else None
                    if task is not None:
                        self._elsewhere[c] = (task, now)
        owners = orphan_owners(subs, reqs)
        s.orphans = tuple(sorted(t for t, c in owners.items() if c == mine.centre))
        for t, c in owners.items():
            if c != mine.centre:
                self._orphans.pop(t, None)  # another subsystem allocates it
        s.sid = (mine.centre, reqs[mine.centre].rid[1])
        self._event(SubsystemChosen(at=now, centre=mine.centre, heard=tuple(sorted(reqs))))
        # The roster's likely tasks, to estimate while the joins come: the
        # requests' and the orphans first, then what the members fly.
        held = (self._holds[m][0] for m in mine.members if m in self._holds)
        asked = [reqs[c] for c in mine.members if c in reqs]
        told = (t for r in asked for t in r.held)  # what the requesters' circles fly
        likely = (*(r.task for r in asked), *s.orphans, self._own().task, *held, *told)
        self._foresee(s, likely)
        if self.config.estimate_ahead and mine.centre != self.uav_id:
            # A member's join carries its estimates of them (made now, what
            # the idle window has not made yet): a roster within them needs
            # no ESTIMATES round, two radio hops less on the critical path.
            s.offered = tuple(sorted({t for t in likely if t in self.tasks}))
        if mine.centre == self.uav_id:
            # Expect every UAV that the same rule, on our beacon table, puts here.
            s.expected = frozenset(mine.members) - s.elsewhere - self.down
            s.joins.update(s.early_joins)
            s.joins[self.uav_id] = self._session_state(s)
            self._enter(s, Phase.GATHER, now)
            self._maybe_roster(s, now)
        else:
            self._enter(s, Phase.JOINED, now)
            self._send.append(self._join_msg(s))

    def _join_msg(self, s: Session) -> Outgoing:
        assert s.sid is not None
        est = self._my_estimates(s, s.offered)
        return _out(Join(s.sid, self._session_state(s), s.offered, est))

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
                s.offers[d.origin] = (j.covers, j.est)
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
            s.offers[d.origin] = (j.covers, j.est)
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
        held = {st.task for st in s.joins.values() if st.task is not None}
        tasks = tuple(sorted(held | set(s.orphans)))
        # The members whose join covered every task sent their estimates with it.
        have = tuple(m for m in members if m != self.uav_id and m in s.offers
                     and set(tasks) <= set(s.offers[m][0]))
        for m in have:
            s.estimates[m] = {t: e for t, e in s.offers[m][1].items() if t in tasks}
        s.roster = Roster(s.sid, members, tasks, have)
        self._enter(s, Phase.ESTIMATE, now)
        self._event(SubsystemFormed(at=now, centre=self.uav_id, members=members))
        s.estimates[self.uav_id] = self._my_estimates(s, tasks)
        self._send.append(_out(s.roster))
        self._maybe_inputs(s, now)

    # -- estimates and inputs -----------------------------------------------------------------

    def _session_state(self, s: Session) -> MemberState:
        """Our state as this session tells it: at the position it estimates from."""
        assert s.pos is not None
        return member_of(self.uav_id, replace(self._own(), position=s.pos))

    def _estimable(self, s: Session, t: int) -> bool:
        """Whether we estimate task `t`: a UAV that takes no new task (its
        mission failed) estimates only its own, so no allocation gives it another."""
        me = self._session_state(s)
        return me.to_uav(self.scenario.params).can_fly and (self._own().takes_new or t == me.task)

    def _foresee(self, s: Session, tasks: Sequence[int | None]) -> None:
        if not self.config.estimate_ahead:
            return
        for t in tasks:
            if t in self.tasks and t not in s.paths and t not in s.ahead and self._estimable(s, t):
                s.ahead.append(t)

    def _path_to(self, s: Session, t: int) -> tuple[PathEstimate, float]:
        """Our path and cost to task `t`, made once: from the session's position,
        or the estimate our own fault was judged by."""
        got = s.paths.get(t)
        if got is None:
            asked = self._asked_with
            if asked is not None and asked[0] == t:
                got = (asked[2], asked[3])
            else:
                me = self._session_state(s).to_uav(self.scenario.params)
                est = self.estimate(me, self.tasks[t])
                got = (est, path_cost_raw(est, self.scenario))
            s.paths[t] = got
        return got

    def likely_paths(self) -> list[tuple[int, PathEstimate]]:
        """The estimated paths to the tasks the running session most likely
        gives us instead of ours (with `estimate_ahead`): those asked for by
        requests whose circle lists us, estimated already and within our
        range. What the vehicle side may refine while it waits; not the
        members' tasks too: each refinement holds this agent's loop 20-40 ms,
        and a swap of kept tasks is rare."""
        s = self.session
        if s is None or not self.config.estimate_ahead:
            return []
        own = self._own()
        asked = {t for r in s.requests.values() if self.uav_id in r.circle
                 for t in (r.task, *r.orphan_tasks)}
        return [(t, s.paths[t][0]) for t in sorted(t for t in asked if t in s.paths)
                if t != own.task and s.paths[t][0].length_m <= own.range_m]

    def _path_of(self, s: Session, t: int | None) -> PathEstimate | None:
        """The estimate the allocation judged our new task `t` by, for the vehicle side."""
        got = None if t is None else s.paths.get(t)
        return None if got is None else got[0]

    def _my_estimates(self, s: Session, tasks: Sequence[int]) -> dict[int, Estimate]:
        """Path length and cost to each task; the paths are kept for the vehicle side."""
        return {t: to_estimate(*self._path_to(s, t)) for t in tasks if self._estimable(s, t)}

    def _estimates_msg(self, s: Session) -> Outgoing:
        assert s.roster is not None
        if self.uav_id not in s.estimates:
            s.estimates[self.uav_id] = self._my_estimates(s, s.roster.tasks)
        return _out(
            Estimates(s.roster.sid, self.uav_id, self._session_state(s), s.estimates[self.uav_id])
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
        if self.uav_id not in r.have:  # else our join carried them; resent only if no INPUTS come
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
        # A member that went down after its estimates would be given a task
        # nobody flies: it is left out, and its task allocated to the living.
        members = [m for m in s.roster.members if m in s.estimates and m not in self.down]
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
        for m in inp.member_ids:
            if m != self.uav_id:
                self._inputs_of[m] = (inp, now)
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
            self._adopt(dec, task, before, self._path_of(s, task), now)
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
        for t in dec.assignment.values():
            if t is not None:
                self._orphans.pop(t, None)
        self._expect(dec.assignment, now)
        if task != before:
            self._actions.append(Action(task, True, path))
            self._committed = (task,)
        self._flying = task

    # -- the allocation ---------------------------------------------------------------------

    def _apply_inputs(self, s: Session, inputs: Inputs, now: float) -> str:
        """Compute the subsystem's allocation from INPUTS; act on our own part."""
        _, final = allocate_inputs(inputs, self.scenario)
        self._event(AllocationAgreed(at=now, sid=inputs.sid, assignment=final, inputs=inputs))
        s.final = final
        self._remember(inputs.sid, final)
        for task in inputs.tasks:
            self._orphans.pop(task, None)  # allocated (or dropped by the priority rule)
        self._expect(final, now)
        me = inputs.member(self.uav_id)
        assert me is not None
        new = final.get(self.uav_id)
        self._flying = new
        changed = new != me.task
        if changed:
            self._committed = (new,)
        self._actions.append(Action(new, changed, self._path_of(s, new) if changed else None))
        return digest_of(final)




def orphan_owners(subs: Sequence[Subsystem], reqs: dict[int, Request]) -> dict[int, int]:
    """Which subsystem allocates each orphan: of those holding a UAV that
    requested it, the largest (the most UAVs that may take it), then the one
    of the lowest centre. Every agent that divided on the same requests
    agrees, so an orphan asked for by several is allocated once."""
    owner: dict[int, int] = {}
    for sub in sorted(subs, key=lambda x: (-len(x.members), x.centre)):
        for uav in sub.members:
            if uav in reqs:
                for task in reqs[uav].orphan_tasks:
                    owner.setdefault(task, sub.centre)
    return owner
