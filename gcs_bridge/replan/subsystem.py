"""A session once divided: who leads, who joins, and dividing again when a request comes late.

The division (`gcs_bridge.replan.epochs`) gives this agent its role:
centre (`gcs_bridge.replan.centre`: roster, inputs, acknowledgements) or
member (`gcs_bridge.replan.member`: join, estimates, allocation). This
module routes the session's messages to the role, runs its resends and
deadlines, and supersedes a division:

- a request learnt before the allocation (heard late, or passed on by an
  agent whose basis held it, `gcs_bridge.replan.sync`) makes the agent
  divide again on the larger set; a centre that no longer leads tells its
  members so, with every request it divides on (REQUESTS, `moved`), and a
  UAV that joins a centre that does not lead that session is told the same;
- the members of a centre that goes down divide again on the living
  requests and join the centre that gives.

Every wait is bounded (`ProtocolConfig.session_bound_s`); a session that
times out falls back to the current missions.
"""

from __future__ import annotations

import logging
import math

from msgspec.structs import replace as struct_replace

from gcs_bridge.events import CentreLost
from gcs_bridge.mesh.core import Delivery
from gcs_bridge.replan.centre import Centre
from gcs_bridge.replan.epochs import basis_of
from gcs_bridge.replan.member import Member
from gcs_bridge.replan.messages import (
    Decision,
    Estimates,
    Inputs,
    Join,
    Request,
    Requests,
    Roster,
)
from gcs_bridge.replan.parts import Parts
from gcs_bridge.replan.session import DIVIDED, Phase, Session
from gcs_bridge.replan.sync import RequestSync
from planners.division import Subsystem

log = logging.getLogger(__name__)


class SubsystemProtocol:
    """The session's messages and timers; the session itself is `Epochs.session`."""

    def __init__(self, parts: Parts) -> None:
        self.p = parts
        self.uav_id = parts.uav_id
        self.member = Member(parts)
        self.centre = Centre(parts, self.member)

    def _leads(self, s: Session) -> bool:
        return s.sid is not None and s.sid[0] == self.uav_id

    # -- timers -------------------------------------------------------------------------

    def retry(self, s: Session, now: float) -> None:
        """Resend what is unanswered in the session's phase."""
        p = self.p
        mine = p.epochs.my_request
        s.next_retry = now + p.config.retry_s
        if s.phase is Phase.COLLECT:
            if s.request_copies_left > 0 and mine is not None:
                s.request_copies_left -= 1
                p.out.send(struct_replace(mine, again=True))
            else:
                s.next_retry = math.inf
        elif s.phase is Phase.GATHER:
            # To the expected members that have not joined on our basis, every
            # request we divided on: one that missed ours joins, one that
            # lacks others divides again. They are in our circle, so one hop
            # reaches them and nobody needs to relay it.
            missing = tuple(sorted(s.awaited - self.centre.answered(s) - s.elsewhere))
            if missing:
                p.out.send(RequestSync.all_of(s, missing), relay=False)
        elif s.phase is Phase.JOINED:
            self.member.join(s, now)
        elif s.phase is Phase.ROSTERED:
            self.member.send_estimates(s)
        elif s.phase is Phase.ESTIMATE and s.roster is not None:
            p.out.send(s.roster)
        elif s.phase is Phase.CONFIRM and s.inputs is not None:
            p.out.send(s.inputs)
        elif s.phase is Phase.DECIDE and s.sid is not None:
            p.out.send(Decision(s.sid, s.final))

    def deadline(self, s: Session, now: float) -> None:
        """The session's phase ran out of time: on to the next step."""
        p = self.p
        if s.phase is Phase.COLLECT:
            self._divide(s, now)
        elif s.phase is Phase.GATHER:
            self.centre.send_roster(s, now)
        elif s.phase is Phase.ESTIMATE:
            self.centre.send_inputs(s, now)
        elif s.phase is Phase.CONFIRM:
            self.centre.count_acks(s, now, final=True)
        elif s.phase is Phase.DECIDE:
            p.epochs.close(now, "decided_partially", allocated=s.basis)
        else:  # a member phase: the centre went silent
            log.warning("U%d: session %s timed out in %s", self.uav_id, s.sid, s.phase.value)
            self._give_up(s, f"timeout_{s.phase.value}", now)

    def _give_up(self, s: Session, outcome: str, now: float) -> None:
        """A member's session ends with no allocation heard: we keep our mission."""
        p = self.p
        missed = s.estimated
        p.epochs.close(now, outcome)
        # Our estimates went out, so the centre may have given us one of the
        # roster's tasks and counted it as flown; its handover watch cannot
        # tell once we are out of its hearing. Ask for those we hear nobody fly.
        own = p.own.told().task
        for task in missed:
            if task != own and p.recovery.orphan(
                    task, self.uav_id, "inputs missed", now, allocated=False):
                p.epochs.request_orphans(now)

    def wake(self, s: Session, now: float) -> None:
        """A member the centre waits for may have fallen silent: close the round if so."""
        s.wake = math.inf
        if self._leads(s):
            self.centre.check(s, now)

    # -- requests and peers -------------------------------------------------------------

    def on_request(self, d: Delivery, r: Request, now: float) -> None:
        p = self.p
        if not p.epochs.accepts(d, r):
            return
        p.recovery.heard_request(r, now, p.epochs.my_orphans())
        # The windows count from when the request was heard, which is earlier
        # than now when our loop was busy (a path estimate).
        heard = min(now, d.received_at)
        s = p.epochs.session
        if s is not None and s.phase is Phase.COLLECT and heard > s.deadline:
            # Our collection ended before this request was heard, but the busy
            # loop had not yet closed it: close it first, as an idle agent
            # would have, so that the request counts after it, as there.
            self.deadline(s, now)
        elif (s is not None and s.phase in (Phase.JOINED, Phase.ROSTERED) and s.sid is not None
                and r.rid[0] == s.sid[0] and r.rid[1] > s.sid[1]):
            # Our centre asks anew: it closed our session, whose INPUTS we
            # missed. No need to wait for our timeout: this is a new epoch.
            self._give_up(s, "centre_moved_on", now)
        if p.epochs.collect(r, heard):
            self.divide_again(now)

    def on_requests(self, d: Delivery, m: Requests, now: float) -> None:
        """Requests passed on to us: those we lacked join the session; a
        centre that says it no longer leads ours has us divide again."""
        p = self.p
        if self.uav_id not in m.to:
            return
        learnt = p.sync.absorb(d, m, now)
        s = p.epochs.session
        if s is not None and s.phase in DIVIDED and m.moved is not None and m.moved == s.sid \
                and d.origin == m.moved[0]:
            s.refused.add(m.moved)
            learnt = True
        if learnt:
            self.divide_again(now)
        p.sync.exchange(d.origin, m.basis)

    def peer_down(self, peer: int, now: float) -> None:
        s = self.p.epochs.session
        if s is None or s.sid is None:
            return  # still collecting: the division leaves the dead out
        if s.sid[0] == peer and s.phase in (Phase.JOINED, Phase.ROSTERED):
            # Our centre died: divide again on the requests of the living and
            # join the centre that rule gives, rather than time out.
            log.info("U%d: centre U%d is down, dividing again", self.uav_id, peer)
            self.p.out.report(CentreLost(at=now, centre=peer))
            self._redivide(s, now)
        elif self._leads(s):
            self.centre.check(s, now)  # a dead member will not answer

    # -- dividing -----------------------------------------------------------------------

    def divide_again(self, now: float) -> None:
        """A divided session learnt a request before its allocation: supersede the division."""
        s = self.p.epochs.session
        if s is not None and s.phase in DIVIDED:
            log.info("U%d: dividing %s again on %d requests", self.uav_id, s.sid, len(s.requests))
            self._redivide(s, now)

    def _redivide(self, s: Session, now: float) -> None:
        old, led = s.sid, self._leads(s)
        told = tuple(sorted((s.expected | s.joins.keys()) - {self.uav_id}))
        s.sid, s.roster = None, None
        s.estimates.clear()
        s.elsewhere.clear()  # what the old division's messages told
        mine = self.p.epochs.divide(s, now)
        if led and old is not None and told:
            # Our members learn every request we divide on now, and that we
            # no longer lead theirs if we do not.
            moved = None if mine is not None and s.sid == old else old
            self.p.out.send(Requests(told, basis_of(s), tuple(s.requests.values()), moved=moved))
        if mine is not None:
            self._take_part(s, mine, now)

    def _divide(self, s: Session, now: float) -> None:
        mine = self.p.epochs.divide(s, now)
        if mine is not None:
            self._take_part(s, mine, now)

    def _take_part(self, s: Session, mine: Subsystem, now: float) -> None:
        """Our part in the subsystem the division gave: its centre, or a member."""
        assert s.sid is not None
        if s.sid in s.refused:
            # Its centre said it leads no such session though we divide alike
            # (a down peer it counts and we do not): keep our mission.
            self.p.epochs.close(now, "superseded")
        elif mine.centre == self.uav_id:
            self.centre.lead(s, mine, now)
        else:
            s.wake = math.inf
            self.p.epochs.enter(s, Phase.JOINED, now)
            self.member.join(s, now)

    # -- the session's messages ---------------------------------------------------------

    def on_join(self, d: Delivery, j: Join, now: float) -> None:
        s = self.p.epochs.session
        if j.state.id != d.origin:
            return
        if s is not None and s.phase is Phase.COLLECT:
            self.centre.early_join(d, j)
        elif s is not None and self._leads(s):
            self.centre.on_join(d, j, now)
        elif j.sid[0] == self.uav_id:
            self._not_leading(d, j, s)

    def _not_leading(self, d: Delivery, j: Join, s: Session | None) -> None:
        """A join for a session we do not lead: a centre that allocated sends
        its INPUTS (the joiner is not in them); one that divided again tells
        the joiner every request it divides on, and the joiner divides again."""
        p = self.p
        last = self.member.last_inputs
        if last is not None and last.sid == j.sid:
            p.out.send(last)
        elif s is not None and s.phase in DIVIDED:
            key = (d.origin, j.basis, (j.sid,))  # once per joiner, its basis, that session
            if key not in s.replied:
                s.replied.add(key)
                p.out.send(Requests((d.origin,), basis_of(s), tuple(s.requests.values()),
                                    moved=j.sid))

    def on_estimates(self, d: Delivery, e: Estimates, now: float) -> None:
        s = self.p.epochs.session
        last = self.member.last_inputs
        if s is not None and self._leads(s):
            self.centre.on_estimates(d, e, now)
        elif last is not None and last.sid == e.sid and e.uav == d.origin:
            self.p.out.send(last)  # we closed: it missed the INPUTS (or is not in them)

    def on_roster(self, d: Delivery, r: Roster, now: float) -> None:
        s = self.p.epochs.session
        if s is None or r.sid[0] != d.origin:
            return
        if s.sid == r.sid and s.phase in (Phase.JOINED, Phase.ROSTERED):
            self.member.on_roster(d, r, now)
        elif s.sid != r.sid and r.basis == s.basis and s.phase in DIVIDED:
            self.centre.led_elsewhere(s, {r.sid[0], *r.members}, now)

    def on_inputs(self, d: Delivery, inp: Inputs, now: float) -> None:
        p = self.p
        if inp.sid[0] != d.origin or d.origin in p.peers.down:
            # (A centre we took for gone: its members divided again without
            # it, and its INPUTS, still in flight, are void.)
            return
        p.peers.heard_inputs(inp, now)
        if self.member.on_inputs(d, inp, now):
            return
        s = p.epochs.session
        if s is not None and s.sid != inp.sid and s.phase in DIVIDED:
            self.centre.led_elsewhere(s, set(inp.member_ids), now)
