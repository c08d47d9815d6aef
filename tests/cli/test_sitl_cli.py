"""`uav-replan sitl` as a user runs it: the report survives an interruption, --json."""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from gcs_bridge.sitl.state import RunState, UavRecord

ROOT = Path(__file__).resolve().parents[2]
pytestmark = [pytest.mark.network, pytest.mark.timeout(180)]


def sitl(*args: str) -> subprocess.Popen[str]:
    return subprocess.Popen(
        [sys.executable, "-m", "gcs_bridge.cli", "sitl", *args], cwd=ROOT,
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )


def test_ctrl_c_writes_the_report_so_far(tmp_path: Path) -> None:
    p = sitl("--out", str(tmp_path), "-q")
    try:
        time.sleep(9.0)  # the fault (20 s simulated at x10) has come and gone
        p.send_signal(signal.SIGINT)
        out, err = p.communicate(timeout=90)
    finally:
        if p.poll() is None:
            p.kill()
            p.wait(10)
    assert p.returncode == 130, err
    report = json.loads((tmp_path / "report.json").read_text())
    assert report["outcome"] == "interrupted" and not report["ok"]
    assert report["files"]["report"] == str(tmp_path / "report.json")
    assert (tmp_path / "field.png").is_file() and (tmp_path / "snapshot.yaml").is_file()
    assert "closed loop paper_4_2_2: interrupted" in out  # the table of what happened so far


def test_json_summary_at_the_time_limit(tmp_path: Path) -> None:
    p = sitl("--out", str(tmp_path), "--time-limit", "30", "--json", "-q")
    out, err = p.communicate(timeout=120)
    assert p.returncode == 1, err  # not completed: a failure, with its report
    summary = json.loads(out)
    assert summary["outcome"] == "time_limit" and "timeline_ms" not in summary
    assert set(summary["uavs"]["1"]) >= {"initial_task", "final_task", "fault", "level", "note"}
    assert (tmp_path / "mission_uav1.plan").is_file()
    assert (tmp_path / "mission_uav1.waypoints").read_text().startswith("QGC WPL 110")
    plan = json.loads((tmp_path / "mission_uav1.plan").read_text())
    assert plan["mission"]["hoverSpeed"] == plan["mission"]["cruiseSpeed"] == 10


def test_progress_counts_each_uav_once() -> None:
    recs = {i: UavRecord(i, i) for i in range(1, 6)}
    recs[1].phase = "fly"
    recs[2].phase, recs[2].exited = "fly", True  # flying home: exited, not flying
    recs[3].reached = True
    recs[4].phase, recs[4].fault = "fly", "NF"  # crashed
    state = RunState(recs, [0.0])
    line = state.progress(0.0)
    assert "flying 1 | reached 1 | exited 2 | failed 0 | waiting 1 / 5" in line


@pytest.mark.parametrize(
    ("argv", "expected", "code"),
    [
        (["--netns"], "uav-replan sitl: error: --netns: network namespaces need root", 1),
        (["--netns-loss", "0.2"], "uav-replan sitl: error: --netns-loss needs --netns", 2),
    ],
)
def test_netns_refusals_are_one_line(
    argv: list[str], expected: str, code: int,
    monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str],
) -> None:
    """Without root (or with options that do not go together) --netns refuses
    with one line before anything starts."""
    from gcs_bridge.cli import main

    monkeypatch.setattr("os.geteuid", lambda: 1000)
    assert main(["sitl", *argv]) == code
    out, err = capsys.readouterr()
    assert out == "" and err.startswith(expected) and err.count("\n") == 1
