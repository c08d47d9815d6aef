"""The closed loop's bookkeeping and report, fed events without processes.

The events are the ones the agents really record: a whole fleet replans
4.2.2 on virtual time, and its events are replayed into the runner's
`RunState` as if they had arrived from the bridges.
"""

from __future__ import annotations

from pathlib import Path

import pytest

from gcs_bridge.sitl.report import build_report
from gcs_bridge.sitl.state import RunState, UavRecord
from planners.scenario import config_path, load_scenario
from tests.support.fleet import build_fleet

START, FAULT_AT = 1000.0, 2.0  # wall clock of the mock's start; virtual fault time


def test_latency_is_the_first_epochs_and_a_later_fault_is_timed_apart(tmp_path: Path) -> None:
    sc = load_scenario(config_path("paper_4_2_2.yaml"))
    fleet = build_fleet(sc, fault_at=FAULT_AT)
    fleet.run(until=20.0)
    fault_sim = min(f.at_s for f in sc.faults)
    state = RunState({u.id: UavRecord(u.id, u.task) for u in sc.uavs}, [fault_sim])
    state.apply(0, "mock_ready", {"start_wall": START, "speedup": 1.0}, START)
    inj = START + fault_sim  # virtual time FAULT_AT is the injection

    def wall(at: float) -> float:
        return inj + at - FAULT_AT

    acks = []
    recorded = [(e.at, i, k, e) for i, a in fleet.apps.items() for k, e in enumerate(a.events)]
    for at, uid, _, ev in sorted(recorded, key=lambda r: r[:3]):
        state.apply(uid, ev.name, dict(ev.data), wall(at))
        if ev.name == "allocation_agreed":
            app = fleet.apps[uid]
            action = app.actions[-1]
            state.apply(uid, "inputs", app.last_inputs or {}, wall(at))
            state.apply(uid, "allocation", {"task": action.task}, wall(at))
            if action.changed and action.task is not None:
                acks.append(wall(at) + 0.3)
                state.apply(
                    uid,
                    "mission_acked",
                    {"initial": False, "task": action.task, "waypoints": [], "verified": True},
                    acks[-1],
                )
            elif action.changed:
                state.apply(uid, "exit", {}, wall(at))
                me = next(m for m in app.last_inputs["members"] if m["id"] == uid)  # type: ignore[index]
                if me["fault"] != "NF":  # a crashed vehicle gets no RTL
                    acks.append(wall(at) + 0.6)  # the RTL's COMMAND_ACK
                    state.apply(uid, "exit_acked", {"error": None}, acks[-1])
    assert len(acks) == 2  # U1 takes T2 and U2 returns; U3 and U6 crashed (Table 11)

    # Much later U5's battery fails: an epoch of its own, with a new mission.
    t5 = inj + 30.0
    me = {"id": 5, "pos": [1200.0, 1000.0], "task": 3, "fault": None, "level": 0, "range": None}
    state.apply(5, "request_sent", {"circle": [], "task": 3, "estimate": None}, t5)
    inputs = {"sid": [5, 1], "tasks": [3], "members": [me], "est": {"5": {"3": [900.0, 900.0]}}}
    state.apply(5, "allocation_agreed", {"sid": [5, 1], "assignment": {5: 3}}, t5 + 0.5)
    state.apply(5, "inputs", inputs, t5 + 0.5)
    state.apply(
        5,
        "mission_acked",
        {"initial": False, "task": 3, "waypoints": [], "verified": True},
        t5 + 1.25,
    )

    report = build_report(sc, state, outcome="completed", out=tmp_path, wall_s=40.0)
    assert report["replan_latency_ms"] == pytest.approx(1000 * (max(acks) - inj), abs=0.1)
    assert report["later_epochs"] == [
        {"centre": 5, "members": [5], "request_to_last_ack_ms": 1250.0}
    ]
    ref = report["reference"]
    assert ref["later_epochs"] == 1
    assert ref["match"] and ref["subsystems_equal"] == ref["subsystems_total"] > 0
