"""`uav-replan sitl [SCENARIO]`: the closed loop, fault to new mission on every autopilot."""

from __future__ import annotations

import argparse
import json
import signal
import sys
from dataclasses import replace
from pathlib import Path

from gcs_bridge.sitl.report import format_summary
from gcs_bridge.sitl.runner import DEFAULT_SCENARIO, closed_loop
from planners.paths import METHODS
from planners.scenario import ScenarioError, config_path, load_scenario


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.description = (
        "Closed-loop SITL: start mock vehicles and one bridge agent per UAV as separate "
        "processes, fly the initial missions, apply the scenario's faults, let the fleet "
        "replan over Zenoh, upload the new missions over MAVLink and fly them to the end. "
        "Without SCENARIO the paper's 4.2.2 case runs."
    )
    parser.add_argument(
        "scenario", nargs="?", help=f"scenario YAML (default: built-in {DEFAULT_SCENARIO})"
    )
    parser.add_argument(
        "--speedup",
        type=float,
        help="simulated seconds per wall second (default: the scenario's sitl.speedup)",
    )
    parser.add_argument(
        "--time-limit",
        type=float,
        help="simulated seconds (default: the scenario's sitl.time_limit_s)",
    )
    parser.add_argument(
        "--out",
        type=Path,
        default=Path("out/sitl"),
        help="output folder for report, picture and missions (default: %(default)s)",
    )
    parser.add_argument("--report", type=Path, help="also write the JSON report here")
    parser.add_argument("--tlog", action="store_true", help="write a .tlog per vehicle")
    parser.add_argument(
        "--processes",
        type=int,
        default=None,
        help="bridge processes (default: one per UAV up to 8, else 4)",
    )
    parser.add_argument(
        "--estimator",
        choices=METHODS,
        default="rrtstar",
        help="path estimator of the bridges, for the costs and the flown paths "
        "(default: %(default)s)",
    )
    parser.add_argument(
        "--radio-loss",
        type=float,
        help="emulated radio loss (default: the scenario's sitl.radio_loss)",
    )
    parser.add_argument("--quiet", action="store_true", help="no live progress line")
    parser.add_argument(
        "--mavlink-loss",
        type=float,
        default=0.0,
        help="drop this share of MAVLink datagrams each way (a relay)",
    )
    parser.add_argument(
        "--mavlink-jitter",
        type=float,
        default=0.0,
        metavar="S",
        help="delay MAVLink datagrams by up to S seconds (reorders)",
    )
    parser.add_argument(
        "--signing-key",
        metavar="HEX|@FILE",
        help="MAVLink 2 signing on every vehicle and bridge (32 bytes)",
    )


def run(args: argparse.Namespace) -> int:
    path = Path(args.scenario) if args.scenario else config_path(DEFAULT_SCENARIO)
    try:
        sc = load_scenario(path)
    except ScenarioError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    sitl = sc.sitl
    if args.speedup is not None:
        sitl = replace(sitl, speedup=args.speedup)
    if args.time_limit is not None:
        sitl = replace(sitl, time_limit_s=args.time_limit)
    if args.radio_loss is not None:
        sitl = replace(sitl, radio_loss=args.radio_loss)
    signing = None
    if args.signing_key:
        from gcs_bridge.mavlink.codec import parse_signing_key

        try:
            signing = parse_signing_key(args.signing_key)
        except (ValueError, OSError) as exc:
            print(f"error: --signing-key: {exc}", file=sys.stderr)
            return 2
    if sc.path_estimates_m:
        print(
            "note: path_estimates_m is ignored in the closed loop; agents estimate live",
            file=sys.stderr,
        )

    def on_term(_sig: int, _frame: object) -> None:
        raise KeyboardInterrupt  # the same clean shutdown as Ctrl-C

    signal.signal(signal.SIGTERM, on_term)
    try:
        report = closed_loop(
            path,
            sitl,
            out=args.out,
            tlog=args.tlog,
            processes=args.processes,
            estimator=args.estimator,
            progress=not args.quiet,
            signing_key=signing,
            mavlink_loss=args.mavlink_loss,
            mavlink_jitter_s=args.mavlink_jitter,
        )
    except KeyboardInterrupt:
        print("\ninterrupted; everything stopped", file=sys.stderr)
        return 130
    except RuntimeError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 1
    print(format_summary(report))
    if args.report:
        args.report.parent.mkdir(parents=True, exist_ok=True)
        args.report.write_text(json.dumps(report, indent=2))
    return 0 if report["ok"] else 1
