"""An agent's sessions, one per epoch of replanning: requests, collection, division.

REQUEST (relayed once): a UAV that cannot do its task sends its level, its
circle (ids), position and task, and the orphans whose turn came
(`gcs_bridge.replan.recovery`). Every agent that hears a request collects
requests until none came for `request_window_s`, and for at least a
heartbeat period plus that window after the first (faults that strike
together show that far apart in telemetry), at most `collect_max_s` (or that
span, when longer); then it runs the same `planners.division.divide` on what
it heard and so decides locally which centre survives and which one it
joins. The requests it divided on are the session's basis, which every
message of the divided session carries (`Session.basis`).

A request heard after the division and before the allocation (up to
`supersede_max_s` after the session opened) joins the session, and the
agent divides again on the larger set (`gcs_bridge.replan.subsystem`): the
windows set how soon an agent divides, not what. One heard later, or while
a centre's allocation is out, is a new fault for a new epoch, never mixed
into the running one: it waits in `pending`. A copy of a request (`again`,
or passed on in a REQUESTS message) joins a session but never starts a next
epoch. An agent that the division leaves out does not count the requests
as handled: one it lacked, heard late or passed on by a centre that expects
it, has it divide again. A session's phases and the moves between them are
one table (`gcs_bridge.replan.session`); what happens in a subsystem once
divided is `gcs_bridge.replan.subsystem`.
"""

from __future__ import annotations

import logging
import math
from collections import Counter

from gcs_bridge.events import RequestSent, SessionClosed, SubsystemChosen
from gcs_bridge.mesh.core import Delivery
from gcs_bridge.replan.config import ProtocolConfig
from gcs_bridge.replan.estimates import OwnEstimates
from gcs_bridge.replan.judge import FaultJudge
from gcs_bridge.replan.messages import Basis, Request, Sid, wire_point
from gcs_bridge.replan.outbox import Outbox
from gcs_bridge.replan.own import Own
from gcs_bridge.replan.peers import Peers
from gcs_bridge.replan.recovery import Recovery, orphan_owners
from gcs_bridge.replan.session import (
    DIVIDED,
    NEXT_PHASES,
    TIMING,
    Phase,
    ProtocolStateError,
    Session,
)
from planners.division import Subsystem, Topology, divide
from planners.model import Task

log = logging.getLogger(__name__)


class Epochs:
    """The running session (if any), our request in it, and what the next epoch handles."""

    def __init__(
        self,
        uav_id: int,
        config: ProtocolConfig,
        tasks: dict[int, Task],
        *,
        own: Own,
        peers: Peers,
        recovery: Recovery,
        judge: FaultJudge,
        estimates: OwnEstimates,
        out: Outbox,
        dropped: Counter[str],
    ) -> None:
        self.uav_id = uav_id
        self.config = config
        self.tasks = tasks
        self._own = own
        self._peers = peers
        self._recovery = recovery
        self._judge = judge
        self._estimates = estimates
        self._out = out
        self._dropped = dropped  # invalid messages, by kind
        self.session: Session | None = None
        self.resolved: set[Sid] = set()  # request ids already handled
        self.pending: dict[int, Request] = {}  # requests heard while busy
        self.my_request: Request | None = None
        self._request_no = 0

    # -- our own request ----------------------------------------------------------------

    def check_own(self, now: float, *, deferred: bool = False) -> None:
        """Ask for replanning if our own fault leaves our task undoable."""
        if self._judge.check(now, self.session, deferred=deferred):
            self.send_request(now)

    def request_orphans(self, now: float) -> None:
        """Request the orphans whose turn came, unless a session of ours is
        under way (then at its close)."""
        self._recovery.prune(now)
        s = self.session
        free = s is None or (s.phase is Phase.COLLECT and self.my_request is None)
        if free and self._recovery.due(now):
            self.send_request(now)

    def send_request(self, now: float) -> None:
        """Ask for replanning: for our own task, and for the orphans whose turn came."""
        st = self._own.told()
        orphans = self._recovery.take_due(now)
        self._request_no += 1
        circle = tuple(sorted(self._peers.circle(st, now)))
        holds = self._peers.holds
        held = {holds[m][0] for m in circle if m in holds}
        self.my_request = Request(
            rid=(self.uav_id, self._request_no),
            level=st.level,
            circle=circle,
            pos=wire_point(st.position),
            task=st.task,
            orphans=orphans,
            held=tuple(sorted(t for t in held if t is not None)),
        )
        s = self.open(now)
        s.requests[self.uav_id] = self.my_request
        self._estimates.foresee(s, (st.task, *self.my_request.orphan_tasks))
        self.extend_collection(s, now)
        s.request_copies_left = self.config.request_copies - 1
        s.next_retry = now + self.config.retry_s
        self._out.report(RequestSent(at=now, circle=self.my_request.circle, task=st.task,
                                     orphans=self.my_request.orphan_tasks))
        self._out.send(self.my_request)

    def my_orphans(self) -> tuple[int, ...]:
        return self.my_request.orphan_tasks if self.my_request is not None else ()

    # -- collecting ---------------------------------------------------------------------

    def accepts(self, d: Delivery, r: Request, *, copy: bool = False) -> bool:
        """Whether `r` is a request to handle: from its sender (or a `copy`
        another passes on), new, and naming only tasks of the scenario (else
        dropped, counted and logged)."""
        if (r.rid[0] != d.origin and not copy) or r.rid in self.resolved:
            return False
        named = (*r.orphan_tasks, *([] if r.task is None else [r.task]))
        if any(t not in self.tasks for t in named):
            self._dropped[d.kind] += 1
            log.warning("U%d: request %s names a task not in the scenario", self.uav_id, r.rid)
            return False
        return True

    def collect(self, r: Request, heard: float) -> bool:
        """Another's request, heard at `heard`: into the collection, or, while
        a divided session awaits its allocation, into that session (True: it
        must divide again), or else kept for the next epoch."""
        s = self.session
        known = s.requests.get(r.rid[0]) if s is not None else None
        if known is not None and known.rid == r.rid:
            return False  # a copy of one we have
        if s is None or s.phase is Phase.COLLECT:
            s = self.open(heard)
            self._heard_in(s, r)
            self.extend_collection(s, heard)
            return False
        if s.phase in DIVIDED and heard <= s.opened_at + self.config.supersede_max_s:
            self._heard_in(s, r)
            return True
        if not r.again:
            self.pending[r.rid[0]] = r  # a new fault while busy: the next epoch
        return False

    def open(self, now: float) -> Session:
        """The running session, or a new one collecting from `now` (with the
        requests heard while busy)."""
        if self.session is None:
            own = self._own.told()
            self.session = Session(
                opened_at=now,
                deadline=now + self.config.first_window(own.telemetry_period_s),
                pos=own.position,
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
            self._estimates.foresee(s, (r.task, *r.orphan_tasks, self._own.told().task, *r.held))

    def extend_collection(self, s: Session, now: float) -> None:
        """A new request (heard or our own) keeps the collection open a little."""
        collect_max = self.config.collect_max(self._own.told().telemetry_period_s)
        s.deadline = min(max(s.deadline, now + self.config.request_window_s),
                         s.opened_at + collect_max)

    # -- the session's moves ------------------------------------------------------------

    def enter(self, s: Session, phase: Phase, now: float) -> None:
        """Move the session to `phase` (the table's rule), with that phase's
        timers (a roster sent again keeps the estimates' running window)."""
        if phase not in NEXT_PHASES[s.phase]:
            raise ProtocolStateError(f"U{self.uav_id}: session {s.phase.value} -> {phase.value}")
        again = phase is s.phase is Phase.ESTIMATE
        s.phase = phase
        window, resend = TIMING[phase]
        if window is not None and not again:
            s.deadline = now + getattr(self.config, window)
        s.next_retry = now + self.config.retry_s if resend else math.inf

    def resolve(self, sid: Sid) -> None:
        """Session `sid` is handled: its requests, heard again, start nothing."""
        self.resolved.add(sid)

    def close(self, now: float, outcome: str, *, allocated: Basis | None = None) -> None:
        """End the session. `allocated`: the basis of the allocation it ended
        with; a request it learnt after (not in it) is the next epoch's."""
        s = self.session
        if s is None:
            return
        for c, req in s.requests.items():
            if allocated is not None and req.rid not in allocated:
                self.pending.setdefault(c, req)
            elif outcome != "not_involved":  # left out: nothing handled (the docstring)
                self.resolved.add(req.rid)
        self._out.report(SessionClosed(at=now, outcome=outcome, sid=s.sid))
        self._recovery.session_closed(now)
        self.session = None
        self.my_request = None
        self._judge.epoch_over()
        # The next epoch: a fault of our own that came during the session,
        # orphans still unallocated, and the requests heard meanwhile (but
        # not those this session handled).
        self.pending = {c: r for c, r in self.pending.items() if r.rid not in self.resolved}
        self.check_own(now)
        self.request_orphans(now)
        if self.pending:
            self.open(now)

    # -- division -----------------------------------------------------------------------

    def divide(self, s: Session, now: float) -> Subsystem | None:
        """Run the reference division on the requests heard; decide this
        agent's subsystem (None: the session closed, nothing to join)."""
        down = self._peers.down
        reqs = {c: r for c, r in s.requests.items() if c not in down}
        if not reqs:
            self.close(now, "no_request")
            return None
        subs = divide(
            self._topology(reqs, now), sorted(reqs), {c: int(r.level) for c, r in reqs.items()}
        )
        s.basis = basis_of(s)
        s.divided_at = now
        mine = next((sub for sub in subs if self.uav_id in sub.members), None)
        if mine is None:
            self.close(now, "not_involved")
            return None
        for sub in subs:  # requests replanned in a subsystem we are not in
            if self.uav_id not in sub.members:
                for c in sub.members:
                    task = reqs[c].task if c in reqs else None
                    if task is not None:
                        self._peers.elsewhere[c] = (task, now)
        if mine.centre == self.uav_id:
            ours = set(reqs[self.uav_id].circle)
            s.contested = frozenset(
                m for sub in subs if sub is not mine for m in sub.members
                if m in ours and m not in reqs)
        else:
            s.contested = frozenset()
        owners = orphan_owners(subs, reqs)
        s.orphans = tuple(sorted(t for t, c in owners.items() if c == mine.centre))
        self._recovery.allocated(t for t, c in owners.items() if c != mine.centre)
        s.sid = (mine.centre, reqs[mine.centre].rid[1])
        self._out.report(SubsystemChosen(at=now, centre=mine.centre, heard=tuple(sorted(reqs))))
        # The roster's likely tasks, to estimate while the joins come: the
        # requests' and the orphans first, then what the members fly.
        holds = self._peers.holds
        held = (holds[m][0] for m in mine.members if m in holds)
        asked = [reqs[c] for c in mine.members if c in reqs]
        told = (t for r in asked for t in r.held)  # what the requesters' circles fly
        likely = (*(r.task for r in asked), *s.orphans, self._own.told().task, *held, *told)
        self._estimates.foresee(s, likely)
        if self.config.estimate_ahead and mine.centre != self.uav_id:
            # A member's join carries its estimates of them (made now, what
            # the idle window has not made yet): a roster within them needs
            # no ESTIMATES round, two radio hops less on the critical path.
            s.offered = tuple(sorted({t for t in likely if t in self.tasks}))
        return mine

    def _topology(self, reqs: dict[int, Request], now: float) -> Topology:
        """The circles and positions every agent that heard `reqs` divides on."""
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
        positions = self._peers.neighbours.positions(now)
        positions.update({c: r.pos for c, r in reqs.items() if r.pos is not None})
        own = wire_point(self._own.told().position)
        if own is not None:
            positions[self.uav_id] = own
        if self.uav_id not in circle:
            circle[self.uav_id] = self._peers.circle(self._own.told(), now)
        return Topology(circle, positions)


def basis_of(s: Session) -> Basis:
    """The ids of every request the session knows, sorted: its basis once divided."""
    return tuple(sorted(r.rid for r in s.requests.values()))
