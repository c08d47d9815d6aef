"""The closed loop's bookkeeping: what the runner knows of every UAV, from the agents' events.

Pure: fed events with the wall time they were reported at, it keeps per-UAV
records (phase, fault, task, track, acknowledged changes) and the run's
timeline, from which the report is built.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any


@dataclass
class UavRecord:
    uav_id: int
    initial_task: int | None
    task: int | None = None
    phase: str = "wait_link"
    fault: str | None = None
    level: str = "healthy"
    range_m: float | None = None  # last assessed remaining range
    detected_at: float | None = None
    reached: bool = False
    exited: bool = False
    track: list[tuple[float, float]] = field(default_factory=list)
    predicted: tuple[float, float] | None = None
    new_mission: list[list[float]] | None = None
    new_mission_acked_at: float | None = None
    new_mission_verified: bool = False  # read back from the vehicle, item by item
    exit_acked: bool = False
    upload_failed: str | None = None
    sid: tuple[int, int] | None = None  # the session of its latest allocation
    # (session, wall time) of each acknowledged change: a new mission or RTL
    acked: list[tuple[tuple[int, int] | None, float]] = field(default_factory=list)

    bridge_down: str | None = None  # "KILL" / "STOP" when the test runner took it down

    @property
    def done(self) -> bool:
        return (
            self.reached
            or self.exited
            or self.fault == "NF"
            or self.phase == "failed"
            or self.bridge_down is not None
        )


@dataclass
class RunState:
    uavs: dict[int, UavRecord]
    faults_at_sim: Sequence[float]
    start_wall: float | None = None
    speedup: float = 1.0
    inputs: list[dict[str, Any]] = field(default_factory=list)
    events: list[tuple[float, int, str]] = field(default_factory=list)  # wall, uav, name
    first: dict[str, float] = field(default_factory=dict)  # event name -> first wall time
    last: dict[str, float] = field(default_factory=dict)
    errors: list[str] = field(default_factory=list)
    disruptions: list[dict[str, Any]] = field(default_factory=list)
    requested_at: dict[tuple[int, int], float] = field(default_factory=dict)  # sid -> wall
    # every UAV's predicted position when the first replan request went out:
    # the evaluation positions of the snapshot for UAVs outside any subsystem
    epoch_positions: dict[int, tuple[float, float]] = field(default_factory=dict)
    circles: dict[int, list[int]] = field(default_factory=dict)  # centre -> its request's circle
    # centre -> (its task, [length, cost]) of the estimate that made it ask
    asked_with: dict[int, tuple[int, list[float]]] = field(default_factory=dict)

    def sim_time(self, wall: float) -> float:
        return 0.0 if self.start_wall is None else (wall - self.start_wall) * self.speedup

    def fault_wall(self) -> float | None:
        if self.start_wall is None or not self.faults_at_sim:
            return None
        return self.start_wall + min(self.faults_at_sim) / self.speedup

    def apply(self, uid: int, event: str, data: Mapping[str, Any], wall: float) -> None:
        if event == "mock_ready":
            self.start_wall, self.speedup = float(data["start_wall"]), float(data["speedup"])
            return
        if event == "bridge_crashed":
            self.errors.append(str(data["error"]))
            return
        rec = self.uavs.get(uid)
        if rec is None:
            return
        if event == "request_sent" and not self.epoch_positions:
            self.epoch_positions = {
                i: r.predicted for i, r in self.uavs.items() if r.predicted is not None
            }
        if event != "telemetry":
            label = (
                f"{event}:{data['outcome']}"
                if event == "session_closed"
                else f"{event}:U{data['centre']}"
                if event == "subsystem_chosen"
                else event
            )
            self.events.append((wall, uid, label))
            self.first.setdefault(event, wall)
            self.last[event] = wall
        if event == "telemetry":
            rec.phase = str(data["phase"])
            if data.get("position"):
                p = (float(data["position"][0]), float(data["position"][1]))
                if not rec.track or math.dist(rec.track[-1], p) > 1.0:
                    rec.track.append(p)
            rec.predicted = (float(data["predicted"][0]), float(data["predicted"][1]))
        elif event == "assessment":
            rec.fault, rec.level = data["fault"], str(data["level"])
            rec.range_m = data.get("range_m")
            if rec.fault is not None and rec.detected_at is None:
                rec.detected_at = wall
        elif event == "allocation":
            rec.task = data["task"]
        elif event == "exit":
            rec.exited = True
            rec.task = None
        elif event == "reached":
            rec.reached = True
        elif event == "request_sent":
            # a session id is (centre, its request number): count them
            n = 1 + sum(1 for c, _ in self.requested_at if c == uid)
            self.requested_at[(uid, n)] = wall
            # the first epoch's circle: the snapshot is that epoch's
            self.circles.setdefault(uid, [int(i) for i in data["circle"]])
            if data.get("estimate") is not None:
                self.asked_with.setdefault(uid, (int(data["task"]), list(data["estimate"])))
        elif event == "exit_acked":
            rec.exit_acked = True
            rec.acked.append((rec.sid, wall))
        elif event == "mission_acked":
            if data.get("initial"):
                rec.task = data["task"]
            else:
                rec.new_mission = [list(p) for p in data["waypoints"]]
                rec.new_mission_acked_at = wall - float(data.get("ack_age_s", 0.0))
                rec.acked.append((rec.sid, rec.new_mission_acked_at))
                rec.new_mission_verified = bool(data.get("verified"))
                rec.reached = False
        elif event == "upload_failed":
            rec.upload_failed = str(data["error"])
        elif event == "inputs":
            rec.sid = (int(data["sid"][0]), int(data["sid"][1]))
            if all(i["sid"] != data["sid"] for i in self.inputs):
                self.inputs.append(dict(data))

    def all_done(self, wall: float) -> bool:
        if self.start_wall is None or self.sim_time(wall) < max(self.faults_at_sim, default=0):
            return False
        return all(r.done for r in self.uavs.values())

    def progress(self, wall: float) -> str:
        recs = self.uavs.values()
        flying = sum(1 for r in recs if r.phase in ("fly", "upload_new", "restart"))
        faulty = sum(1 for r in recs if r.fault)
        reached = sum(1 for r in recs if r.reached)
        uploads = sum(1 for r in recs if r.new_mission_acked_at)
        return (
            f"t={self.sim_time(wall):7.1f} s sim | flying {flying} | faulty {faulty} | "
            f"replans {len(self.inputs)} | new missions {uploads} | reached {reached} | "
            f"exited {sum(1 for r in recs if r.exited)} / {len(self.uavs)}"
        )
