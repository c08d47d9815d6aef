"""The agents' answer does not depend on scheduling: the reference's, however the requests come.

On virtual time, with scripted scheduling adversaries: a request held back
past every window, CPU stalls of 0.1-2 s of any agent, random delays per
transmission (so random delivery order). Whenever every agent handled every
request it heard before it allocated, the subsystems the centres formed
and every UAV's task are those of `planners.pipeline.replan` on the
scenario's snapshot (the independent reference); in every run each
subsystem's members computed one assignment, and every session ended.
"""

from __future__ import annotations

import random
from dataclasses import dataclass

import pytest
from hypothesis import HealthCheck, event, given, settings
from hypothesis import strategies as st

from gcs_bridge.events import AllocationAgreed, SessionClosed, SubsystemChosen
from gcs_bridge.mesh.bus import LinkScript
from gcs_bridge.mesh.core import Transmission
from gcs_bridge.replan.agreement import digest_of
from planners.division import build_topology
from planners.model import Scenario
from planners.pipeline import replan
from planners.scenario import config_path, load_scenario, parse_scenario
from tests.support.apps import Stalls
from tests.support.fleet import FAULT_AT, Fleet, assert_quiet, build_fleet, finals

CASES = ("paper_4_2_1.yaml", "paper_4_2_2.yaml")
_SCENARIOS = {name: load_scenario(config_path(name)) for name in CASES}


@dataclass(frozen=True)
class Reference:
    subsystems: dict[int, tuple[int, ...]]  # centre -> members
    tasks: dict[int, int | None]


def reference(sc: Scenario) -> Reference:
    ref = replan(sc)
    return Reference({p.subsystem.centre: p.subsystem.members for p in ref.plans},
                     dict(ref.final_task))


def formed(fleet: Fleet) -> dict[int, tuple[int, ...]]:
    """The subsystems whose centre allocated: centre -> the members of its INPUTS."""
    out: dict[int, tuple[int, ...]] = {}
    for i, a in fleet.apps.items():
        for e in a.events:
            if isinstance(e, AllocationAgreed) and e.sid[0] == i:
                out[i] = e.inputs.member_ids
    return out


def heard_before_allocating(fleet: Fleet) -> bool:
    """Every agent handled every request it ever heard before its own first allocation."""
    for a in fleet.apps.values():
        agreed = [e.at for e in a.events if isinstance(e, AllocationAgreed)]
        if agreed and any(t > agreed[0] for t in a.requests_heard.values()):
            return False
    return True


def check_sane(fleet: Fleet) -> None:
    """Whatever the scheduling: every session ended within its bound, and the
    members of each allocation computed one assignment."""
    assert_quiet(fleet)
    digests: dict[tuple[int, int], set[str]] = {}
    for a in fleet.apps.values():
        for e in a.events:
            if isinstance(e, AllocationAgreed):
                digests.setdefault(e.sid, set()).add(digest_of(e.assignment))
    assert all(len(d) == 1 for d in digests.values()), digests
    for a in fleet.apps.values():
        bound = a.config.session_bound_s(0.0)
        opened = FAULT_AT
        for e in a.events:
            if isinstance(e, SessionClosed):
                assert e.at - opened <= bound + 1e-6
                opened = e.at


def run(name: str, *, link: LinkScript | None = None, stalls: Stalls | None = None) -> Fleet:
    fleet = build_fleet(_SCENARIOS[name], fault_at=FAULT_AT, link=link, stalls=stalls)
    fleet.run(until=40.0)
    return fleet


def check_reference(name: str, fleet: Fleet) -> None:
    ref = reference(_SCENARIOS[name])
    assert formed(fleet) == ref.subsystems
    assert finals(fleet) == ref.tasks


def requesters(name: str) -> list[int]:
    sc = _SCENARIOS[name]
    return sorted({p.subsystem.centre for p in replan(sc).plans}
                  | {a for p in replan(sc).plans for a in p.subsystem.absorbed})


def held_back(name: str) -> list[tuple[str, int, int]]:
    """(case, requester, receiver) for every agent within two radio hops of
    the requester (a request is relayed once), from the scenario's geometry."""
    sc = _SCENARIOS[name]
    circle = build_topology(sc.uavs, sc.comm_radius_m, sc.links).circle
    out = []
    for r in requesters(name):
        reach = set(circle[r]).union(*(circle[n] for n in circle[r])) - {r}
        out += [(name, r, u) for u in sorted(reach)]
    return out


@pytest.mark.parametrize(("name", "late", "to"), [c for n in CASES for c in held_back(n)])
def test_a_request_held_back_past_every_window_divides_as_the_reference(
    name: str, late: int, to: int
) -> None:
    """One requester's request reaches one agent 1.2 s late, after every
    fixed window (a heartbeat period and 60 ms; the longest collection, 1 s).
    That agent divides without it; the others' bases hold it, so whoever
    waits for the agent sends it the request, or asks for what it knows, and
    it divides again: the reference's subsystems and tasks."""

    def link(tx: int, rx: int, t: Transmission, now: float) -> float | None:
        env = t.envelope
        return 1.2 if rx == to and env.kind == "request" and env.origin == late else 0.0

    fleet = run(name, link=link)
    check_sane(fleet)
    check_reference(name, fleet)


@pytest.mark.parametrize(("name", "late"), [(n, u) for n in CASES for u in requesters(n)])
def test_a_request_held_back_from_everyone_is_waited_for_where_it_is_known(
    name: str, late: int
) -> None:
    """One requester's request reaches every other agent 1.2 s late. A
    centre that never hears of it cannot wait for it, and may allocate
    before it comes (then it is the next epoch's); whenever every agent had
    it before it allocated (its requester's other messages carry it), the
    outcome is the reference's."""

    def link(tx: int, rx: int, t: Transmission, now: float) -> float | None:
        env = t.envelope
        return 1.2 if env.kind == "request" and env.origin == late else 0.0

    fleet = run(name, link=link)
    check_sane(fleet)
    if heard_before_allocating(fleet):
        check_reference(name, fleet)


@pytest.mark.parametrize("length", [0.1, 2.0])
@pytest.mark.parametrize(("name", "who"), [(n, u.id) for n in CASES for u in _SCENARIOS[n].uavs])
def test_a_cpu_stall_changes_nothing(name: str, who: int, length: float) -> None:
    """One agent's process is held still for `length` seconds right after the
    faults' requests went out (its loop busy: a path estimate, a collection).
    It hears them when it resumes; whoever waits for it waits: the
    reference's subsystems and tasks."""
    fleet = run(name, stalls=Stalls({who: [(FAULT_AT + 0.005, length)]}))
    check_sane(fleet)
    check_reference(name, fleet)


def jittered(seed: int, max_s: float) -> LinkScript:
    """Every reception delayed by a random time up to `max_s`: random delivery order."""
    rng = random.Random(seed)

    def link(tx: int, rx: int, t: Transmission, now: float) -> float | None:
        return rng.uniform(0.0, max_s)

    return link


stall_spans = st.lists(
    st.tuples(st.integers(1, 7), st.floats(FAULT_AT - 0.5, FAULT_AT + 1.0),
              st.floats(0.1, 2.0)),
    max_size=3,
)


@settings(max_examples=30, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(name=st.sampled_from(CASES), seed=st.integers(0, 2**32 - 1),
       jitter=st.floats(0.0, 0.15), spans=stall_spans)
def test_the_outcome_is_the_references_whatever_the_scheduling(
    name: str, seed: int, jitter: float, spans: list[tuple[int, float, float]]
) -> None:
    """Random delays per transmission and random CPU stalls of up to three
    agents, around the faults: in every run the sessions end and each
    subsystem agrees on one assignment; whenever every agent handled every
    request it heard before it allocated, the outcome is the reference's."""
    stalls: dict[int, list[tuple[float, float]]] = {}
    for uav, start, length in spans:
        stalls.setdefault(uav, []).append((start, length))
    fleet = run(name, link=jittered(seed, jitter), stalls=Stalls(stalls))
    check_sane(fleet)
    if heard_before_allocating(fleet):
        event("every request heard before the allocation: compared with the reference")
        check_reference(name, fleet)
    else:
        event("a request heard after an allocation")


def two_centres_and_one_between(x0: float) -> Scenario:
    """U1 and U2 crash 1000 m apart (R = 600 m: they do not merge), each with
    a neighbour of its own; U3 flies east between them, at x0 at time 0, in
    both circles. Equal levels and circles: U3 joins the nearer centre."""
    return parse_scenario({
        "name": "between", "comm_radius_m": 600,
        "uavs": [{"id": 1, "position_m": [0, 0], "task": 1},
                 {"id": 2, "position_m": [1000, 0], "task": 2},
                 {"id": 3, "position_m": [x0, 50], "task": 3},
                 {"id": 4, "position_m": [-300, 0], "task": 4},
                 {"id": 5, "position_m": [1300, 0], "task": 5}],
        "tasks": [{"id": 1, "position_m": [0, 900], "priority": "urgent"},
                  {"id": 2, "position_m": [1000, 900], "priority": "urgent"},
                  {"id": 3, "position_m": [500, 900], "priority": "general"},
                  {"id": 4, "position_m": [-300, 900], "priority": "general"},
                  {"id": 5, "position_m": [1300, 900], "priority": "general"}],
        "faults": [{"uav": 1, "type": "NF", "at_s": 0}, {"uav": 2, "type": "NF", "at_s": 0}],
    })


@pytest.mark.parametrize("x0", [481.0, 482.0, 484.0])
def test_a_uav_between_two_centres_joins_the_one_its_own_position_makes_nearer(
    x0: float,
) -> None:
    """U3 flies east at 10 m/s and is 2-5 m east of the midpoint when the
    centres divide, so U2 is the nearer, as the reference has it on the
    positions of that moment; U2 hears U3's beacons 0.6 s late and places it
    6 m back, nearer U1, and U3's join reaches it 50 ms after U5's. U2 must
    not allocate before U3, which chose it, has joined (it did, and left U3
    in no subsystem at all), and U1 hears U3 join U2."""

    def link(tx: int, rx: int, t: Transmission, now: float) -> float | None:
        kind = t.envelope.kind
        if (tx, rx) == (3, 2):
            return {"beacon": 0.6, "join": 0.05}.get(kind, 0.0)
        return 0.0

    fleet = build_fleet(two_centres_and_one_between(x0), fault_at=FAULT_AT, link=link,
                        velocities={3: (10.0, 0.0)})
    fleet.run(until=30.0)
    check_sane(fleet)
    divided = next(e.at for e in fleet.apps[3].events if isinstance(e, SubsystemChosen))
    ref = reference(two_centres_and_one_between(x0 + 10.0 * divided))
    assert ref.subsystems == {1: (1, 4), 2: (2, 3, 5)}  # the premise
    assert formed(fleet) == ref.subsystems
    assert finals(fleet) == ref.tasks
