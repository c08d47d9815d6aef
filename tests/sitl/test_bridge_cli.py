"""`uav-replan bridge` as a user runs it: against `uav-replan mock`, on loopback."""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from gcs_bridge.sitl.ports import free_udp_base
from planners.scenario import config_path

ROOT = Path(__file__).parents[2]
pytestmark = [pytest.mark.network, pytest.mark.timeout(120)]


def cli(*args: str) -> subprocess.Popen[str]:
    return subprocess.Popen([sys.executable, "-m", "gcs_bridge.cli", *args], cwd=ROOT,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def stop(*procs: subprocess.Popen[str] | None) -> list[int]:
    """SIGTERM to each process still running; their exit codes (0: a clean stop)."""
    for p in procs:
        if p is not None and p.poll() is None:
            p.send_signal(signal.SIGTERM)
    return [p.wait(timeout=30) for p in procs if p is not None]


def test_bridge_flies_the_initial_mission_of_a_mock_vehicle() -> None:
    scenario = str(config_path("paper_4_2_2.yaml"))
    base = free_udp_base(range(1, 8))
    mock = cli("mock", scenario, "--json", "--base-port", str(base), "--speedup", "5")
    bridge = None
    try:
        assert mock.stdout is not None
        vehicles = json.loads(mock.stdout.readline())["vehicles"]
        conn = next(v["connect"] for v in vehicles if v["id"] == 1)
        bridge = cli("bridge", "--scenario", scenario, "--agent", f"1={conn}",
                     "--swarm-key", "00" * 32)
        assert bridge.stdout is not None
        seen: list[str] = []
        ready: dict[str, object] = {}
        deadline = time.monotonic() + 60
        while "started" not in seen and time.monotonic() < deadline:
            line = bridge.stdout.readline()
            if not line:
                break
            event = json.loads(line)
            seen.append(event["event"])
            ready = ready or event
        assert seen[:4] == ["ready", "link_up", "mission_acked", "started"], seen
        # what a launcher needs: the agents, their MAVLink links, the Zenoh session
        assert ready["agents"] == [1] and ready["mavlink"] == [conn]
        assert len(str(ready["zid"])) >= 16 and ready["zenoh_listen"] == ["tcp/127.0.0.1:0"]
    finally:
        codes = stop(bridge, mock)
    assert codes == [0, 0]


def test_bridge_refuses_an_unknown_uav() -> None:
    p = cli("bridge", "--scenario", str(config_path("paper_4_2_2.yaml")), "--agent",
            "42=udpin:127.0.0.1:1", "--swarm-key", "00" * 32)
    _, err = p.communicate(timeout=60)
    assert p.returncode == 2
    assert "UAV 42 is not in" in err and "Traceback" not in err


def test_bridge_started_long_before_its_vehicle_waits_for_it() -> None:
    """A link that was never up is not a fault: a bridge up for longer than the
    3 s heartbeat watchdog before its vehicle boots flies it all the same."""
    scenario = str(config_path("paper_4_2_2.yaml"))
    base = free_udp_base(range(1, 8))
    bridge = cli("bridge", "--scenario", scenario, "--agent", f"1=udpin:127.0.0.1:{base + 1}",
                 "--swarm-key", "00" * 32)
    mock = None
    try:
        assert bridge.stdout is not None
        assert json.loads(bridge.stdout.readline())["event"] == "ready"
        time.sleep(4.0)  # the vehicle boots after the watchdog's 3 s
        mock = cli("mock", scenario, "--json", "--base-port", str(base), "--speedup", "5")
        seen: list[dict[str, object]] = []
        deadline = time.monotonic() + 60
        while not any(e["event"] == "started" for e in seen) and time.monotonic() < deadline:
            line = bridge.stdout.readline()
            if not line:
                break
            seen.append(json.loads(line))
        names = [e["event"] for e in seen if e["event"] != "zenoh_links"]
        assert names[:3] == ["link_up", "mission_acked", "started"], names
        assert not any(e["event"] == "assessment" and e["fault"] for e in seen), seen
    finally:
        codes = stop(bridge, mock)
    assert codes == [0, 0]
