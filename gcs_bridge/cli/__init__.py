"""`uav-replan` command line: one subcommand per module, imported lazily.

Each subcommand module provides `add_arguments(parser)` and `run(args) -> int`.
Lazy import keeps `uav-replan plan --help` fast and keeps optional heavy
dependencies (zenoh, ompl) out of commands that do not need them.
"""

from __future__ import annotations

import argparse
import importlib
import logging
import sys
from collections.abc import Sequence

# name -> (module, one-line help)
COMMANDS: dict[str, tuple[str, str]] = {
    "plan": ("gcs_bridge.cli.plan", "offline replanning of a scenario's fault snapshot"),
    "sitl": ("gcs_bridge.cli.sitl", "closed-loop run: mock fleet, bridges, faults, replanning"),
    "mock": ("sitl_mock.cli", "run mock vehicles only (attach QGC, MAVProxy or MAVSDK)"),
    "bridge": ("gcs_bridge.cli.bridge", "one bridge agent for one vehicle (real or mock)"),
    "upload": ("gcs_bridge.cli.mission", "upload a .plan / QGC WPL 110 mission to a vehicle"),
    "download": ("gcs_bridge.cli.mission", "download a vehicle's mission to a file"),
    "bench": ("gcs_bridge.cli.bench", "benchmarks, printing ratios measured in one run"),
}


def build_parser(argv: Sequence[str]) -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="uav-replan",
        description=(
            "Distributed multi-UAV mission replanning under pop-up faults: "
            "MAVLink bridges, Zenoh gossip, auctions, RRT* path costs."
        ),
    )
    parser.add_argument("-v", "--verbose", action="count", default=0, help="more log output")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    # Only the chosen subcommand's module is imported; the others are listed.
    chosen = next((a for a in argv if a in COMMANDS), None)
    for name, (module, help_text) in COMMANDS.items():
        p = sub.add_parser(name, help=help_text, description=help_text)
        if name == chosen:
            mod = importlib.import_module(module)
            add = getattr(mod, f"add_{name}_arguments", None) or mod.add_arguments
            add(p)
            p.set_defaults(_run=getattr(mod, f"run_{name}", None) or mod.run)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    args_list = list(sys.argv[1:] if argv is None else argv)
    parser = build_parser(args_list)
    args = parser.parse_args(args_list)
    logging.basicConfig(
        level=logging.WARNING - 10 * min(args.verbose, 2),
        format="%(asctime)s %(levelname)s %(name)s: %(message)s",
        stream=sys.stderr,
    )
    if args.command is None:
        parser.print_help()
        return 2
    try:
        return int(args._run(args))
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
