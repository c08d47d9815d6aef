"""One holder per task after a partition heals, or a bridge taken for lost comes back.

On virtual time (`tests.support.fleet`). Checked from outside the protocol:
at the end no task is told by two living UAVs, and every task nobody holds
was dropped by the priority rule in the last allocation that considered it
(checked by brute force); the paper's Table 11 for 4.2.2.
"""

from __future__ import annotations

from dataclasses import replace

from gcs_bridge.events import (
    AllocationAgreed,
    GraceStarted,
    OrphanFound,
    SessionClosed,
    TaskReleased,
)
from gcs_bridge.mesh.core import Transmission
from gcs_bridge.replan.protocol import ProtocolConfig
from planners.model import Scenario
from planners.pipeline import replan
from planners.scenario import config_path, load_scenario, parse_scenario
from tests.support.apps import Stalls
from tests.support.fleet import FAULT_AT, assert_quiet, build_fleet, held, held_twice, stranded

TABLE_11 = {1: 2, 2: None, 3: None, 4: 4, 5: 3, 6: None, 7: 5}
SPLIT, HEAL = 1.0, 23.0  # a 22 s partition, the faults within it
SIDE = frozenset({1, 2, 3, 4})  # the other side: U5, U6, U7


def test_a_partition_of_the_4_2_2_fleet_ends_with_every_task_held_once() -> None:
    """The fleet splits into {U1-U4} and {U5-U7} for 22 s and the faults
    strike in it. Each side replans alone: the first gives the urgent T5 to
    U4, which drops T4; the second keeps U7 on T5. When the sides hear each
    other again, U4's claim (an allocation) is newer than U7's (its initial
    mission): U4 gives T5 up and asks for T4, which its allocation had left
    unheld, and takes it. The end is Table 11, within a beacon period and
    one epoch of the heal."""
    sc = load_scenario(config_path("paper_4_2_2.yaml"))

    def link(tx: int, rx: int, t: Transmission, now: float) -> float | None:
        cut = SPLIT <= now < HEAL and (tx in SIDE) != (rx in SIDE)
        return None if cut else 0.0

    fleet = build_fleet(sc, fault_at=FAULT_AT, link=link)
    fleet.run(until=HEAL - 0.1)
    assert held_twice(fleet) == {5: [4, 7]}  # what the partition left (the premise)
    assert held(fleet)[4] == 5
    cfg = ProtocolConfig()
    bound = cfg.beacon_period_s + cfg.session_bound_s(0.0)
    fleet.run(until=HEAL + bound)
    assert held_twice(fleet) == {}
    assert held(fleet) == TABLE_11
    assert stranded(sc, fleet, held(fleet)) == []
    released = [(i, e.task, e.keeper, e.at) for i, a in fleet.apps.items() for e in a.events
                if isinstance(e, TaskReleased)]
    assert [r[:3] for r in released] == [(4, 5, 7)]
    assert released[0][3] <= HEAL + cfg.beacon_period_s + 0.05
    assert_quiet(fleet)
    last = max(e.at for a in fleet.apps.values() for e in a.events if isinstance(e, SessionClosed))
    assert last <= HEAL + bound


def three_in_range() -> Scenario:
    """U1, U2, U3 in each other's range on tasks of their own; T2 urgent."""
    return parse_scenario({
        "name": "three",
        "comm_radius_m": 800,
        "uavs": [{"id": 1, "position_m": [-300, 0], "task": 1},
                 {"id": 2, "position_m": [0, 0], "task": 2},
                 {"id": 3, "position_m": [250, 0], "task": 3}],
        "tasks": [{"id": 1, "position_m": [-300, 900], "priority": "general"},
                  {"id": 2, "position_m": [0, 900], "priority": "urgent"},
                  {"id": 3, "position_m": [300, 900], "priority": "general"}],
    })


def test_a_frozen_bridge_that_comes_back_keeps_its_task_and_the_taker_gives_it_back() -> None:
    """U2's bridge freezes at 5 s (a SIGSTOP) while its vehicle flies T2 on.
    Its token goes when the lease ends (15 s); its beacons showed it healthy
    on T2, so its task stays its own for the grace (to 30 s); then it is
    asked for, and U3 takes the urgent T2, dropping T3. At 35 s U2's bridge
    resumes, its vehicle still on T2: its claim (the initial mission) is
    older than U3's, so U3 gives T2 back and asks for T3, which it takes
    again. Every task ends with one holder, its own."""
    fleet = build_fleet(three_in_range(), fault_at=100.0)
    lease = fleet.host.lease_s or 0.0
    grace = ProtocolConfig().bridge_grace_s
    fleet.bus.at(5.0, lambda: fleet.host.freeze(2))
    fleet.run(until=5.0 + lease + grace - 0.1)
    assert not [e for a in fleet.apps.values() for e in a.events if isinstance(e, OrphanFound)]
    assert [e.holder for e in fleet.apps[1].events if isinstance(e, GraceStarted)] == [2]
    fleet.run(until=35.0)
    assert held(fleet) == {1: 1, 3: 2}  # the grace over, U3 took T2 (T3 dropped)
    fleet.host.thaw(2)
    fleet.run(until=35.0 + ProtocolConfig().session_bound_s(0.0))
    assert held(fleet) == {1: 1, 2: 2, 3: 3}
    released = [(i, e.task, e.keeper) for i, a in fleet.apps.items() for e in a.events
                if isinstance(e, TaskReleased)]
    assert released == [(3, 2, 2)]
    assert_quiet(fleet)


def test_a_bridge_back_within_its_grace_keeps_its_task_untouched() -> None:
    """The same, U2's bridge resuming at 20 s, within its grace: nobody
    asked for T2, nothing is released, every task is its holder's."""
    fleet = build_fleet(three_in_range(), fault_at=100.0)
    fleet.bus.at(5.0, lambda: fleet.host.freeze(2))
    fleet.bus.at(20.0, lambda: fleet.host.thaw(2))
    fleet.run(until=20.0 + ProtocolConfig().bridge_grace_s + 5.0)
    assert held(fleet) == {1: 1, 2: 2, 3: 3}
    events = [e for a in fleet.apps.values() for e in a.events]
    assert [e.holder for e in events if isinstance(e, GraceStarted)] == [2, 2]  # U1's and U3's
    assert not [e for e in events if isinstance(e, OrphanFound | TaskReleased)]


def test_a_task_the_method_itself_gives_twice_is_left_alone() -> None:
    """U1 crashes on the urgent T1; its subsystem {U1, U2} gives T1 to U2
    (T2 dropped), while U3, outside U1's circle but in U2's hearing all
    along, flies T1 too, as the scenario started it: the reference keeps
    both, and so do the agents (no claim was made out of the other's
    hearing)."""
    sc = parse_scenario({
        "name": "twice",
        "comm_radius_m": 500,
        "uavs": [{"id": 1, "position_m": [0, 0], "task": 1},
                 {"id": 2, "position_m": [300, 0], "task": 2},
                 {"id": 3, "position_m": [700, 0], "task": 1}],
        "tasks": [{"id": 1, "position_m": [0, 900], "priority": "urgent"},
                  {"id": 2, "position_m": [300, 900], "priority": "general"}],
        "faults": [{"uav": 1, "type": "NF", "at_s": 0}],
    })
    fleet = build_fleet(sc, fault_at=FAULT_AT)
    fleet.run(until=30.0)
    assert dict(replan(sc).final_task) == {1: None, 2: 1, 3: 1}
    assert held(fleet) == {1: None, 2: 1, 3: 1}
    assert not [e for a in fleet.apps.values() for e in a.events if isinstance(e, TaskReleased)]


def one_task_twice() -> Scenario:
    """U1 crashes; its subsystem (the whole fleet) moves U4 from T2 to T1,
    which U2 keeps flying: the reference gives T1 twice (found by a search
    over random four-UAV fields; checked below)."""
    return parse_scenario({
        "name": "one_task_twice",
        "comm_radius_m": 900,
        "uavs": [{"id": 1, "position_m": [235, 129], "task": 2},
                 {"id": 2, "position_m": [210, -185], "task": 1},
                 {"id": 3, "position_m": [130, -12], "task": 2},
                 {"id": 4, "position_m": [-144, -191], "task": 2}],
        "tasks": [{"id": 1, "position_m": [302, 919], "priority": "important"},
                  {"id": 2, "position_m": [411, 862], "priority": "general"}],
        "faults": [{"uav": 1, "type": "NF", "at_s": 0}],
    })


def test_a_stalled_bridge_that_shares_its_task_by_the_allocation_is_no_rival() -> None:
    """U2's process stalls for 3 s (past the neighbour timeout) the moment it
    applied the allocation that gave U4 its task T1 as well, and its vehicle
    reaches T1 meanwhile. When U4 hears U2 again, at T1's end, the
    allocation behind U4's claim gave T1 to both: U4 keeps T1 (on a loaded
    machine, fleet_100's U11 released such a task and went home)."""
    sc = one_task_twice()
    assert dict(replan(sc).final_task) == {1: None, 2: 1, 3: 2, 4: 1}
    calm = build_fleet(sc, fault_at=FAULT_AT)
    calm.run(until=10.0)
    agreed = next(e.at for e in calm.apps[2].events if isinstance(e, AllocationAgreed))
    fleet = build_fleet(sc, fault_at=FAULT_AT, stalls=Stalls({2: [(agreed + 1e-3, 3.0)]}))
    flies = fleet.apps[2].own  # U2 reaches T1 during its stall
    fleet.apps[2].own = lambda now: replace(flies(now), reached=now > agreed + 1.0)
    fleet.run(until=agreed + 3.0 + ProtocolConfig().session_bound_s(0.0))
    assert 2 in fleet.apps[4].protocol.peers.unheard  # the premise: U4 heard a gap
    assert held(fleet) == {1: None, 2: 1, 3: 2, 4: 1}
    assert not [e for a in fleet.apps.values() for e in a.events if isinstance(e, TaskReleased)]
    assert_quiet(fleet)
