"""Two UAVs that hold one task: who keeps it, the same on both sides.

Two allocations may give one task to two UAVs: the two sides of a network
partition each allocated without the other, or a task was reassigned after
its bridge was taken for lost and that bridge came back with its vehicle
still flying it. Each beacon carries its sender's claim (`Beacon.alloc`,
`Beacon.since`: the allocation that gave it the task and when it applied
it; None for the scenario's initial mission or a bridge started again), so
when the two hear each other again both compute the same rule from the same
two claims. Only a claim made while the other was out of hearing (a
neighbour heard before, silent past the neighbour timeout then, heard
again now: `Peers.unheard`) is in question: two subsystems of one epoch
may give one task twice, or leave a task held by several UAVs, by the
method's own rules (the reference does so too), and that is left alone;
so is a task that the very allocation behind our claim gave the other too,
however long the other's bridge was silent (a loaded machine starves a
bridge past the neighbour timeout).

- the older claim keeps the task (an initial mission is older than any
  allocation), equal ones the lower id; a UAV at its task's last waypoint
  (done) keeps it against any allocation;
- left alone: the claim of a UAV whose beacons tell NF, and one older than
  the latest allocation we took part in, by one of its members (it is
  about to fly what that allocation gave it);
- the loser gives the task up (`Own.released`: it tells no task from then
  on) and asks again, as orphans (`gcs_bridge.replan.recovery`), for the
  tasks of its last allocation that nobody it hears holds: its vehicle is
  free for them, and the next epoch gives it one or sends it home. With
  none to ask for, it exits.

Within a beacon period of hearing each other the loser stops claiming the
task; its orphans are allocated within one epoch.
"""

from __future__ import annotations

import logging
import math

from gcs_bridge.events import TaskReleased
from gcs_bridge.replan.messages import Beacon
from gcs_bridge.replan.outbox import Action, Outbox
from gcs_bridge.replan.own import Claim, Own
from gcs_bridge.replan.peers import Peers
from gcs_bridge.replan.recovery import Recovery
from planners.model import FaultType

log = logging.getLogger(__name__)


def older(a: tuple[float | None, int], b: tuple[float | None, int]) -> bool:
    """Whether claim `a` (since, uav) is older than `b`: None (initial) first, then lower id."""
    ka = (-math.inf if a[0] is None else a[0], a[1])
    kb = (-math.inf if b[0] is None else b[0], b[1])
    return ka < kb


class Claims:
    """Settles a task held twice, from our claim and another's beacon."""

    def __init__(self, uav_id: int, own: Own, peers: Peers, recovery: Recovery,
                 out: Outbox) -> None:
        self.uav_id = uav_id
        self._own = own
        self._peers = peers
        self._recovery = recovery
        self._out = out

    def heard(self, b: Beacon, now: float) -> bool:
        """A neighbour's beacon (heard directly). True when we gave our task
        up and asked for orphans (the sessions then request them)."""
        task = self._own.told().task
        other = b.state.id
        if task is None or b.state.task != task or other == self.uav_id:
            return False
        if not self._loses(self._own.claim, b):
            return False
        log.info("U%d: U%d holds T%d by an older claim; releasing it", self.uav_id, other, task)
        self._out.report(TaskReleased(at=now, task=task, keeper=other))
        tasks = self._own.claim.tasks
        self._own.released()
        asked = False
        for t in tasks:
            if t != task and self._recovery.unheld(t, now):
                asked |= self._recovery.orphan(t, self.uav_id, "released", now, allocated=True)
        if not asked:
            self._out.act(Action(None, True))  # nothing left for us: exit
        return asked

    def _loses(self, mine: Claim, b: Beacon) -> bool:
        gap = self._peers.unheard.get(b.state.id)
        if mine.since is None or gap is None or not gap[0] < mine.since < gap[1]:
            return False  # not a claim made out of its hearing (an initial one never loses)
        if b.state.fault is FaultType.NF:
            return False
        if mine.alloc is not None and self._peers.gave(mine.alloc, b.state.id) == b.state.task:
            # The allocation that gave us the task gave it to the other as
            # well (a task the method gives twice): its silence was a stall,
            # not a partition in which two allocations were made.
            return False
        if b.reached:
            return True
        stale = mine.latest_at is not None and (b.since is None or b.since < mine.latest_at)
        if b.state.id in mine.members and stale:
            return False  # it is about to fly what our last allocation gave it
        return older((b.since, b.state.id), (mine.since, self.uav_id))
