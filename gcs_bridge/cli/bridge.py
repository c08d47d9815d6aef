"""`uav-replan bridge`: bridge agents for vehicles, one Zenoh session per process.

One agent per process is the deployment on a companion computer; many agents
per process (repeat `--agent ID=CONN`) share one Zenoh session and one event
loop through the same code. Status events are printed as JSON lines on stdout.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import signal
import sys

from gcs_bridge.agent.config import BridgeConfig, mesh_section, scenario_radio
from gcs_bridge.agent.host import AgentSpec, run_bridges
from gcs_bridge.events import Event, Telemetry
from gcs_bridge.keys import read_key
from gcs_bridge.mavlink.codec import parse_signing_key
from gcs_bridge.mavlink.link import LinkError
from gcs_bridge.mesh.config import MeshConfigError
from planners.paths import METHODS
from planners.scenario import ScenarioError, load_scenario


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.description = (
        "Run bridge agents: each connects to one vehicle over MAVLink, assesses its "
        "faults from telemetry, replans with its peers over Zenoh and uploads new "
        "missions. Prints status events as JSON lines until interrupted."
    )
    parser.add_argument(
        "--scenario",
        required=True,
        help="mission definition (tasks, obstacles, parameters, origin)",
    )
    parser.add_argument("--uav-id", type=int, help="the vehicle's UAV id (= system id)")
    parser.add_argument("--mavlink", help="pymavlink connection string, e.g. udpin:127.0.0.1:14541")
    parser.add_argument(
        "--agent",
        action="append",
        default=[],
        metavar="ID=CONN",
        help="more agents in this process (repeatable)",
    )
    parser.add_argument("--swarm", default="uavr", help="swarm name (default: %(default)s)")
    parser.add_argument(
        "--swarm-key",
        required=True,
        metavar="HEX|@FILE",
        help="shared swarm key (at least 16 bytes)",
    )
    parser.add_argument(
        "--zenoh-listen",
        action="append",
        default=[],
        metavar="ENDPOINT",
        help="Zenoh endpoint to listen on (default: an ephemeral loopback port)",
    )
    parser.add_argument(
        "--zenoh-connect",
        action="append",
        default=[],
        metavar="ENDPOINT",
        help="Zenoh endpoint to connect to, e.g. tcp/127.0.0.1:7447",
    )
    parser.add_argument(
        "--radio-range",
        type=float,
        default=None,
        help="emulate the radio with this range in metres (SITL); "
        "default: the scenario's comm_radius_m; 0 turns emulation off",
    )
    parser.add_argument(
        "--radio-loss",
        type=float,
        default=None,
        help="emulated loss probability (default: the scenario's sitl.radio_loss)",
    )
    parser.add_argument(
        "--radio-delay",
        type=float,
        default=None,
        metavar="S",
        help="emulated per-hop delay in seconds (default: the scenario's sitl.radio_delay_s)",
    )
    parser.add_argument(
        "--signing-key", metavar="HEX|@FILE", help="MAVLink 2 signing key (32 bytes)"
    )
    parser.add_argument(
        "--estimator",
        choices=METHODS,
        default="rrtstar",
        help="path estimator for the costs and the flown paths (default: %(default)s)",
    )


def run(args: argparse.Namespace) -> int:
    try:
        scenario = load_scenario(args.scenario)
        specs = [AgentSpec(args.uav_id, args.mavlink)] if args.uav_id is not None else []
        if (args.uav_id is None) != (args.mavlink is None):
            raise ValueError("--uav-id and --mavlink go together")
        for a in args.agent:
            uid, _, conn = a.partition("=")
            if not conn or not uid.isdigit():
                raise ValueError(f"--agent {a!r}: expected ID=CONNECTION")
            specs.append(AgentSpec(int(uid), conn))
        if not specs:
            raise ValueError("give --uav-id and --mavlink, or --agent ID=CONN")
        known = {u.id for u in scenario.uavs}
        for s in specs:
            if s.uav_id not in known:
                raise ValueError(f"UAV {s.uav_id} is not in {scenario.source}")
        key = read_key(args.swarm_key, "--swarm-key", min_size=16)
        signing = parse_signing_key(args.signing_key) if args.signing_key else None
        radio = scenario_radio(
            scenario, range_m=args.radio_range, loss=args.radio_loss, delay_s=args.radio_delay
        )
        section = mesh_section(
            args.swarm, key, listen=args.zenoh_listen, connect=args.zenoh_connect, radio=radio
        )
        config = BridgeConfig.from_scenario(scenario, section, estimator=args.estimator)
    except (ScenarioError, ValueError, OSError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2

    def printer(uid: int, event: Event) -> None:
        if not isinstance(event, Telemetry):
            line = {"t": round(event.at, 3), "uav": uid, **event.to_json()}
            print(json.dumps(line), flush=True)

    async def main() -> None:
        stop = asyncio.Event()
        loop = asyncio.get_running_loop()
        for sig in (signal.SIGINT, signal.SIGTERM):
            loop.add_signal_handler(sig, stop.set)
        await run_bridges(
            scenario, specs, config, stop=stop, status=printer, signing_key=signing
        )

    try:
        asyncio.run(main())
    except (LinkError, MeshConfigError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 1
    return 0
