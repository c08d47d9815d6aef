"""`uav-replan view OUT_DIR`: replay a finished closed loop in the live page, with a time slider."""

from __future__ import annotations

import argparse
import json
import logging
import signal
import sys
from pathlib import Path
from typing import Any

from gcs_bridge.cli.common import (
    EXIT_FAILED,
    EXIT_INTERRUPTED,
    EXIT_OK,
    fail,
    wait_for_signal,
)

log = logging.getLogger(__name__)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.description = (
        "Replay a finished closed loop in the browser: the same page as the live run, "
        "with a time slider and play. OUT_DIR is the run's --out folder. A run made with "
        "'uav-replan sitl --web' left every event in events.jsonl and replays in full; "
        "any other is rebuilt from report.json's timeline, snapshot.yaml, the missions and "
        "(with --tlog) the vehicles' tlogs, with less detail (docs/web.md). Serves until "
        "Ctrl-C."
    )
    parser.add_argument("out_dir", type=Path, metavar="OUT_DIR",
                        help="the run's folder (default of sitl: out/sitl)")
    parser.add_argument(
        "--listen", default="", metavar="HOST:PORT",
        help="where to serve the page (default 127.0.0.1 and a free port; the URL is "
        "printed on stderr)",
    )


def run(args: argparse.Namespace) -> int:
    from gcs_bridge.web.feeds import ReplayFeed
    from gcs_bridge.web.record import EVENTS_FILE, RecordError, read_events
    from gcs_bridge.web.server import PageServer, WebError, parse_address
    from planners.scenario import ScenarioError, load_scenario

    out: Path = args.out_dir
    events_path, scenario_path = out / EVENTS_FILE, out / "scenario.yaml"
    if not out.is_dir():
        return fail(args, f"OUT_DIR {out}: no such folder")
    report_path = out / "report.json"
    if not events_path.is_file() and not report_path.is_file():
        return fail(args, f"OUT_DIR {out}: neither {EVENTS_FILE} (written by 'uav-replan "
                    "sitl --web') nor report.json: not a closed loop's folder")
    if not scenario_path.is_file():
        return fail(args, f"OUT_DIR {out}: no scenario.yaml (the runner writes it)")
    try:
        host, port = parse_address(args.listen)
    except ValueError as exc:
        return fail(args, f"--listen {args.listen}: {exc}")
    note = None
    try:
        scenario = load_scenario(scenario_path)
        report: dict[str, Any] | None = None
        if report_path.is_file():
            report = json.loads(report_path.read_text(encoding="utf-8"))
        if events_path.is_file():
            events = read_events(events_path)
        else:
            from gcs_bridge.web.fromreport import load_run

            assert report is not None
            events = load_run(out, scenario, report)
            tlogs = (out / "tlogs").is_dir()
            note = ("replayed from report.json (no events.jsonl: the run was made without "
                    "--web): " + ("positions from the tlogs" if tlogs else "no tlogs, so the "
                    "UAVs stand at their launch points, then at the snapshot's positions") +
                    "; faults as the report's final ones")
    except (ScenarioError, RecordError, ValueError, KeyError) as exc:
        return fail(args, exc)
    except OSError as exc:
        return fail(args, exc)
    if not events:
        return fail(args, f"{out}: no events to replay")
    server = PageServer(ReplayFeed(scenario, events, report, note=note), host, port,
                        title="uav-replan view")
    try:
        url = server.start()
    except WebError as exc:
        return fail(args, f"--listen: {exc}", EXIT_FAILED)
    feed_span = events[-1][1].at - events[0][1].at
    print(f"uav-replan view: {len(events)} events over {feed_span:.1f} s of {scenario.name}; "
          f"replay at {url} (Ctrl-C stops)", file=sys.stderr, flush=True)
    try:
        got = wait_for_signal()
    finally:
        server.stop(flush_s=0.0)
    return EXIT_INTERRUPTED if got == signal.SIGINT else EXIT_OK
