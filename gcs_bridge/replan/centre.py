"""A centre's side of a divided session: the joins, ROSTER, INPUTS, the ACKs and a DECISION.

The centre closes each round once every member it waits for has answered
on its own basis (the requests it divided on) or is known gone; the
windows only bound the wait for members that are alive and have not:

1. ROSTER (resent): once every UAV it expects (the members the division
   gives, on its beacon table) has joined on its basis, or is gone, and
   every UAV of its circle that the division gives to another centre has
   joined us or that one (which of two centres is nearer is judged at
   positions that differ from agent to agent; the UAV's own choice is the
   one that counts); or at most `join_window_s` after it divided. It keeps
   joins heard before it divided. The roster names the members whose join
   covered every roster task (`have`): their estimates are in hand.
2. INPUTS (resent until acknowledged): once every roster member's
   estimates for this roster are in, on its basis, or it is gone, or at
   most `estimate_window_s` after the roster. A member that joins while the
   centre waits for estimates joins the round: the roster goes out again
   with it. One that joins after the INPUTS gets them, and sees it is not
   in them.
3. The ACKs: when every member acknowledged, or `ack_window_s` ended. When
   some computed another assignment, the centre's decides: DECISION, sent
   until they acknowledge it.

An answer counts on the centre's basis, or on part of it from a UAV it
expects (`gcs_bridge.replan.sync`). Gone, for a round: its token deleted
(`Peers.down`), silent past the silence timeout (`gcs_bridge.replan.delays`),
listed in another centre's INPUTS of this epoch or its beacons naming such
an allocation, or joining (or listed by) another centre on our very basis
(a tie our beacon table broke otherwise). A member with another basis is
not gone: the requests are exchanged and it answers again. Everyone sees
the same INPUTS, so a member left out is left out for all.
"""

from __future__ import annotations

import logging
import math

from gcs_bridge.events import AcksCounted, SubsystemFormed
from gcs_bridge.mesh.core import Delivery
from gcs_bridge.replan.member import Member
from gcs_bridge.replan.messages import Ack, Decision, Estimates, Inputs, Join, Roster
from gcs_bridge.replan.parts import Parts
from gcs_bridge.replan.session import Phase, Session
from gcs_bridge.replan.sync import within
from planners.division import Subsystem

log = logging.getLogger(__name__)


class Centre:
    """Our part as a centre."""

    def __init__(self, parts: Parts, member: Member) -> None:
        self.p = parts
        self.uav_id = parts.uav_id
        self._member = member

    def lead(self, s: Session, mine: Subsystem, now: float) -> None:
        """The division made us a centre: expect every UAV the same rule, on
        our beacon table, puts here."""
        p = self.p
        s.expected = frozenset(mine.members) - s.elsewhere - p.peers.down
        s.joins[self.uav_id] = p.estimates.state(s)
        s.join_basis[self.uav_id] = s.basis
        p.epochs.enter(s, Phase.GATHER, now)
        s.asked_at = now
        self.check(s, now)

    def early_join(self, d: Delivery, j: Join) -> None:
        """A member that divided before us: its join is kept, and counts once
        we have divided on the same basis (if we turn out to be its centre)."""
        s = self.p.epochs.session
        mine = self.p.epochs.my_request
        if s is not None and mine is not None and j.sid == mine.rid:
            self._record(s, d.origin, j)

    def _record(self, s: Session, uav: int, j: Join) -> None:
        s.joins[uav] = j.state
        s.join_basis[uav] = j.basis
        s.offers[uav] = (j.covers, j.est)

    def answered(self, s: Session) -> set[int]:
        """The UAVs whose join counts: on our basis, or, for one we expect,
        on part of it (it chose us on fewer requests than we divide on)."""
        return {m for m in s.joins if m == self.uav_id or self._counts(s, m)}

    def _counts(self, s: Session, m: int) -> bool:
        b = s.join_basis.get(m)
        return b is not None and within(b, s.basis) and (b == s.basis or m in s.expected)

    def gone(self, s: Session, m: int, now: float) -> bool:
        p = self.p
        return (m in p.peers.down or m in s.elsewhere
                or (s.sid is not None and p.peers.allocated_elsewhere(m, s.sid, s.basis))
                or now >= p.delays.silent_from(m, s.divided_at, now))

    def check(self, s: Session, now: float) -> None:
        """Close the round if nobody it waits for is left; else wake when the
        first of them counts as silent."""
        waiting: set[int]
        if s.phase is Phase.GATHER:
            waiting = set(s.awaited) - self.answered(s)
        elif s.phase is Phase.ESTIMATE and s.roster is not None:
            waiting = set(s.roster.members) - set(s.estimates)
        else:
            return
        alive = [m for m in waiting if not self.gone(s, m, now)]
        if alive:
            s.wake = min(self.p.delays.silent_from(m, s.divided_at, now) for m in alive)
        elif s.phase is Phase.GATHER:
            self.send_roster(s, now)
        else:
            self.send_inputs(s, now)

    # -- joins and the roster -----------------------------------------------------------

    def on_join(self, d: Delivery, j: Join, now: float) -> None:
        """A join heard while we lead session `s.sid` (ours or another centre's)."""
        p = self.p
        s = p.epochs.session
        assert s is not None and s.sid is not None
        if j.sid != s.sid:
            # It joined another centre. On our very basis it chose otherwise
            # (a tie our beacon table broke the other way): stop waiting for
            # it. On another, it lacks requests, or we do: exchange them. (A
            # join to a centre that is down is an old one, in flight.)
            ours = d.origin in s.awaited or (s.roster is not None and d.origin in s.roster.members)
            if ours and j.sid[0] not in p.peers.down:
                if j.basis == s.basis:
                    s.elsewhere.add(d.origin)
                    self.check(s, now)
                else:
                    p.sync.exchange(d.origin, j.basis)
            return
        self._record(s, d.origin, j)
        if not within(j.basis, s.basis):
            p.sync.exchange(d.origin, j.basis)  # it divided on requests we lack
            return
        if not self._counts(s, d.origin):
            p.sync.exchange(d.origin, j.basis)  # the requests that place it elsewhere
            return
        if s.phase is Phase.GATHER:
            self.check(s, now)
        elif s.phase is Phase.ESTIMATE and s.roster is not None:
            if d.origin in s.roster.members:
                p.out.send(s.roster)  # it missed the roster
            else:
                self.send_roster(s, now)  # a late member joins the round
        elif s.inputs is not None:
            p.out.send(s.inputs)  # too late: it sees it is not in them

    def send_roster(self, s: Session, now: float) -> None:
        assert s.sid is not None
        p = self.p
        members = tuple(sorted(self.answered(s) - {m for m in s.joins if self.gone(s, m, now)}
                               | {self.uav_id}))
        held = {t for m in members if (t := s.joins[m].task) is not None}
        tasks = tuple(sorted(held | set(s.orphans)))
        # The members whose join covered every task sent their estimates with it.
        have = tuple(m for m in members if m != self.uav_id and m in s.offers
                     and set(tasks) <= set(s.offers[m][0]))
        # Estimates for the same tasks stay good when a late member brings none new.
        kept = s.estimates if s.roster is not None and s.roster.tasks == tasks else {}
        s.estimates = {m: e for m, e in kept.items() if m in members}
        s.estimates.update(
            {m: {t: e for t, e in s.offers[m][1].items() if t in tasks} for m in have})
        s.estimates[self.uav_id] = p.estimates.of(s, tasks)
        s.roster = Roster(s.sid, members, tasks, have, s.basis)
        p.epochs.enter(s, Phase.ESTIMATE, now)
        s.asked_at = now
        p.out.report(SubsystemFormed(at=now, centre=self.uav_id, members=members))
        p.out.send(s.roster)
        self.check(s, now)

    def led_elsewhere(self, s: Session, uavs: set[int], now: float) -> None:
        """Another centre's roster (on our basis) or INPUTS: its centre and
        members will not join us, so do not wait for them."""
        s.elsewhere |= uavs - {self.uav_id}
        if s.sid is not None and s.sid[0] == self.uav_id:
            self.check(s, now)

    # -- estimates and inputs -----------------------------------------------------------

    def on_estimates(self, d: Delivery, e: Estimates, now: float) -> None:
        p = self.p
        s = p.epochs.session
        if (s is None or s.roster is None or s.sid is None or s.sid[0] != self.uav_id
                or e.sid != s.sid or e.uav != d.origin or d.origin not in s.roster.members):
            return
        if not within(e.basis, s.basis):
            p.sync.exchange(d.origin, e.basis)
        elif s.phase is Phase.ESTIMATE and e.tasks == s.roster.tasks:
            p.delays.round_trip(s.asked_at, now)
            s.estimates[d.origin] = e.est
            s.joins[d.origin] = e.state
            self.check(s, now)
        elif s.phase is Phase.CONFIRM and s.inputs is not None:
            p.out.send(s.inputs)  # it missed them

    def send_inputs(self, s: Session, now: float) -> None:
        assert s.roster is not None and s.sid is not None
        p = self.p
        # A member that went down after its estimates would be given a task
        # nobody flies: it is left out, and its task allocated to the living.
        down = p.peers.down
        members = [m for m in s.roster.members if m in s.estimates and m not in down]
        s.inputs = Inputs(
            s.sid,
            s.roster.tasks,
            tuple(s.joins[m] for m in members),
            {m: s.estimates[m] for m in members},
            s.basis,
        )
        p.epochs.enter(s, Phase.CONFIRM, now)
        s.wake = math.inf
        s.asked_at = now
        s.digest = self._member.apply(s, s.inputs, now)
        s.acks[self.uav_id] = s.digest
        p.out.send(s.inputs)
        self.count_acks(s, now, final=False)

    # -- acknowledgements and the decision ----------------------------------------------

    def on_ack(self, d: Delivery, a: Ack, now: float) -> None:
        s = self.p.epochs.session
        if s is None or a.sid != s.sid or a.uav != d.origin:
            return
        if s.phase is Phase.CONFIRM:
            if d.origin not in s.acks:
                self.p.delays.round_trip(s.asked_at, now)
            s.acks[d.origin] = a.digest
            self.count_acks(s, now, final=False)
        elif s.phase is Phase.DECIDE:
            s.acks[d.origin] = a.digest
            if all(v == s.digest for v in s.acks.values()):
                self.p.epochs.close(now, "decided", allocated=s.basis)

    def count_acks(self, s: Session, now: float, *, final: bool) -> None:
        """Once every member acknowledged (or at the deadline, `final`): close
        when all computed the centre's assignment; when some computed another
        the centre's decides, and is sent until they acknowledge it."""
        assert s.inputs is not None and s.sid is not None
        p = self.p
        members = set(s.inputs.member_ids)
        if not final and not members <= set(s.acks):
            return
        agreed = sum(1 for v in s.acks.values() if v == s.digest)
        p.out.report(AcksCounted(at=now, agreed=agreed, members=len(members)))
        if agreed < len(s.acks):
            log.warning(
                "U%d: session %s: %d of %d members computed another assignment; "
                "sending the centre's", self.uav_id, s.sid, len(s.acks) - agreed, len(members),
            )
            p.epochs.enter(s, Phase.DECIDE, now)
            p.out.send(Decision(s.sid, s.final))
        else:
            outcome = "confirmed" if agreed == len(members) else "partially_confirmed"
            p.epochs.close(now, outcome, allocated=s.basis)
