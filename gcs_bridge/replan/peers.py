"""What one agent knows of the others: who it hears, where they were, what they hold.

Each agent's communication circle comes from the beacons it hears
(`gcs_bridge.replan.neighbours`) or the scenario's links. Who holds which
task is taken from the newest knowledge: an allocation we computed (until
the holder's beacons show it: the handover watch), INPUTS we heard (we
compute what they gave), its beacons. Nothing here sends or decides; the
recovery (`gcs_bridge.replan.recovery`) and the sessions read it.
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from dataclasses import dataclass

from gcs_bridge.mesh.core import Delivery
from gcs_bridge.replan.agreement import allocate_inputs
from gcs_bridge.replan.config import ProtocolConfig
from gcs_bridge.replan.messages import Basis, Beacon, Inputs, Sid
from gcs_bridge.replan.neighbours import NeighbourTable
from gcs_bridge.replan.own import OwnState
from planners.model import Point, Scenario, distance

# A peer that went down this long after we last heard of it had left us
# anyway: its task is not ours to speak for. Longer than the Zenoh lease
# (10 s), after which a frozen peer's token goes.
SILENT_MAX_S = 30.0
_COMPUTED_KEPT = 16  # allocations remembered, newest last


@dataclass(frozen=True)
class Known:
    """What another UAV holds, as far as this agent knows."""

    task: int | None
    allocated: bool  # from an allocation (ours, or INPUTS heard), not beacons alone
    at: float  # when we learnt it
    done: bool  # its beacons say it reached the task


class Peers:
    """The other UAVs as this agent knows them; pure, times from the caller."""

    def __init__(self, uav_id: int, scenario: Scenario, config: ProtocolConfig) -> None:
        self.uav_id = uav_id
        self.scenario = scenario
        self.config = config
        self.neighbours = NeighbourTable(
            scenario.comm_radius_m, config.neighbour_timeout_s, config.link_horizon_s
        )
        self.down: set[int] = set()
        # Each neighbour's task from its beacons: (task, reached, when heard).
        self.holds: dict[int, tuple[int | None, bool, float]] = {}
        self.beacons: dict[int, Beacon] = {}  # each neighbour's last beacon
        # Each neighbour's latest silence longer than the neighbour timeout
        # (a partition, a frozen bridge, out of range): (last heard before, heard again).
        self.unheard: dict[int, tuple[float, float]] = {}
        self._beacon_at: dict[int, float] = {}  # kept past `forget`: when heard last
        # where each was last heard (kept past a timeout, unlike the circle's table)
        self.last_pos: dict[int, Point] = {}
        # What our allocations gave the others until their beacons show it:
        # uav -> (task, deadline).
        self.handover: dict[int, tuple[int, float]] = {}
        # The last INPUTS heard that name each UAV (other subsystems' too, as
        # relays bring them), and when: what it was given can be computed.
        self.inputs_of: dict[int, tuple[Inputs, float]] = {}
        self._computed: dict[Sid, dict[int, int | None]] = {}  # the last allocations known
        # requester -> (its task, when): replanned by a subsystem we divided
        # out of; we do not learn how, and do not speak for that task
        self.elsewhere: dict[int, tuple[int, float]] = {}

    # -- what we hear -----------------------------------------------------------------

    def heard_beacon(self, d: Delivery, b: Beacon, now: float) -> None:
        if d.envelope.hop != 0 or b.state.id != d.origin:
            return
        if b.state.pos is not None:
            self.neighbours.heard(d.origin, b.state.pos, b.vel, now)
            self.last_pos[d.origin] = b.state.pos
        self.holds[d.origin] = (b.state.task, b.reached, now)
        self.beacons[d.origin] = b
        last = self._beacon_at.get(d.origin)
        if last is not None and now - last > self.config.neighbour_timeout_s:
            self.unheard[d.origin] = (last, now)
        self._beacon_at[d.origin] = now
        due = self.handover.get(d.origin)
        if due is not None and (b.state.task == due[0] or due[1] == math.inf):
            # It flies what the allocation gave it; or, heard again after its
            # handover time, it says for itself what it flies.
            del self.handover[d.origin]

    def heard_inputs(self, inputs: Inputs, now: float) -> None:
        for m in inputs.member_ids:
            if m != self.uav_id:
                self.inputs_of[m] = (inputs, now)

    def forget(self, peer: int) -> None:
        """A peer is gone for good: what it held is no longer ours to know."""
        for table in (self.handover, self.holds, self.inputs_of, self.elsewhere, self.beacons):
            table.pop(peer, None)

    # -- who holds what -----------------------------------------------------------------

    def task_of(self, uav: int, now: float) -> Known | None:
        """What `uav` holds by our newest knowledge of it: an allocation we
        computed (until its beacons show it), else INPUTS we heard unless its
        beacons are clearly newer (we compute what they gave it), else its beacons;
        None when we know nothing of it from the last `SILENT_MAX_S`."""
        due = self.handover.get(uav)
        if due is not None:
            return Known(due[0], True, now, False)
        held = self.holds.get(uav)
        heard = self.inputs_of.get(uav)
        # A beacon less than a beacon period after the INPUTS may have been
        # sent before the UAV applied them.
        if heard is not None and now - heard[1] <= SILENT_MAX_S and (
            held is None or heard[1] + self.config.beacon_period_s > held[2]
        ):
            return Known(self.assignment(heard[0]).get(uav), True, heard[1], False)
        if held is not None and now - held[2] <= SILENT_MAX_S:
            return Known(held[0], False, held[2], held[1])
        return None

    def allocated_elsewhere(self, uav: int, sid: Sid, basis: Basis) -> bool:
        """Whether `uav` took part in an allocation of this epoch other than
        `sid` (one whose requests overlap `basis`): its beacons name one of
        this epoch's sessions, or we heard INPUTS that list it."""
        epoch = set(basis)
        b = self.beacons.get(uav)
        if b is not None and b.alloc is not None and b.alloc != sid and b.alloc in epoch:
            return True
        heard = self.inputs_of.get(uav)
        return heard is not None and heard[0].sid != sid and bool(epoch & set(heard[0].basis))

    def speaks_for(self, peer: int, now: float) -> bool:
        """Whether `peer`'s task is ours to speak for: we gave it the task, or
        heard it lately."""
        held = self.holds.get(peer)
        return peer in self.handover or (held is not None and now - held[2] <= SILENT_MAX_S)

    def flown_by_another(self, task: int, holder: int, own_task: int | None, now: float) -> bool:
        """A living UAV other than `holder` has `task` (or has done it): ours
        (`own_task`), by an allocation we know of, or by its fresh beacons."""
        if holder != self.uav_id and task == own_task:
            return True
        fresh = self.config.neighbour_timeout_s
        for uav in self.holds.keys() | self.handover.keys() | self.inputs_of.keys():
            if uav in (holder, self.uav_id) or uav in self.down:
                continue
            known = self.task_of(uav, now)
            if known is not None and known.task == task and (
                known.allocated or now - known.at <= fresh
            ):
                return True
        return False

    def assignment(self, inputs: Inputs) -> dict[int, int | None]:
        """The assignment of `inputs`, as every member computes it (cached by session)."""
        final = self._computed.get(inputs.sid)
        if final is None:
            final = allocate_inputs(inputs, self.scenario)[1]
            self.remember(inputs.sid, final)
        return final

    def gave(self, sid: Sid, uav: int) -> int | None:
        """The task allocation `sid` gave `uav`, if we computed it (else None)."""
        return self._computed.get(sid, {}).get(uav)

    def remember(self, sid: Sid, final: dict[int, int | None]) -> None:
        self._computed[sid] = final
        while len(self._computed) > _COMPUTED_KEPT:
            del self._computed[next(iter(self._computed))]

    # -- the handover watch -------------------------------------------------------------

    def expect(self, assignment: dict[int, int | None], now: float) -> None:
        """An allocation we computed: watch that the others take up their tasks."""
        due = now + self.config.handover_s
        for uav, task in assignment.items():
            if uav != self.uav_id and task is not None:
                self.handover[uav] = (task, due)

    def handover_dues(self) -> Iterable[float]:
        return (due for _, due in self.handover.values())

    def overdue(self, now: float) -> list[tuple[int, int]]:
        """(uav, task) of the handovers whose time is up, in the order they were watched."""
        return [(uav, task) for uav, (task, due) in self.handover.items() if now >= due]

    def missed_handover(self, uav: int, now: float) -> bool:
        """An overdue handover: True when `uav`'s fresh beacons still show
        another task, so it never got its new one (it missed INPUTS, or did
        not apply it). Not heard lately (out of our range, or frozen), what
        it was given stays our knowledge of it, for when its token goes."""
        task, _ = self.handover[uav]
        held = self.holds.get(uav)
        if held is not None and now - held[2] <= self.config.neighbour_timeout_s:
            del self.handover[uav]
            return True
        self.handover[uav] = (task, math.inf)
        return False

    # -- the circle -------------------------------------------------------------------

    def circle(self, own: OwnState, now: float) -> frozenset[int]:
        """UAVs in this agent's communication circle at the evaluation time."""
        links = self.scenario.links
        if links is not None:
            return frozenset(links.get(self.uav_id, frozenset()) - self.down)
        return self.neighbours.circle(own.position, own.velocity, now)

    def proxy_rank(self, holder: int, now: float) -> int:
        """How many living UAVs of lower id than ours we know to be the
        holder's neighbours (within R of where it was last heard)."""
        links = self.scenario.links
        if links is not None:
            near = links.get(holder, frozenset()) & links.get(self.uav_id, frozenset())
            return sum(1 for u in near if u < self.uav_id and u not in self.down)
        where = self.last_pos.get(holder)
        if where is None:
            return 0
        r = self.scenario.comm_radius_m
        return sum(
            1
            for u, p in self.neighbours.positions(now).items()
            if u < self.uav_id and u != holder and u not in self.down and distance(p, where) <= r
        )
