"""`uav-replan mock [SCENARIO]`: run mock vehicles until interrupted.

Vehicles come from the scenario (its `starts` launch points, else the UAV
positions, on its local plane through its origin; cruise speed and take-off
altitude from its `sitl` section, as `uav-replan sitl` uses them; faults
applied at their `at_s` in simulated time) or, without one, from
`--count N` (on a line along x, `--spacing` metres apart). Each vehicle I has
system id I and talks to the ground station at udp host:(base_port + I), PX4
SITL style; the printed connection string is what pymavlink (MAVProxy
`--master`) takes; MAVSDK writes the same as `udpin://host:port`.

With `--json` one line is printed: {"vehicles": [{"id", "sysid", "connect"}]}.
SIGTERM stops it cleanly (exit 0, a service asked to stop); SIGINT too, with
exit 130 (interrupted), as every long-running command.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import json
import signal
from pathlib import Path

from gcs_bridge.cli.common import (
    EXIT_FAILED,
    EXIT_INTERRUPTED,
    EXIT_OK,
    count,
    fail,
    non_negative,
    port,
    positive,
)
from gcs_bridge.mavlink.codec import parse_signing_key
from planners.scenario import ScenarioError, load_scenario
from sitl_mock.adapter import DEFAULT_BASE_PORT, Fleet, signing_timestamp_now
from sitl_mock.core import VehicleConfig, scenario_vehicles
from sitl_mock.vehicle import VehicleParams

MAX_VEHICLES = 255  # MAVLink system ids


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "scenario", nargs="?", help="scenario YAML (default: --count vehicles on a line)"
    )
    parser.add_argument(
        "--count", type=count(1, MAX_VEHICLES), default=None,
        help="without a scenario: this many vehicles, 1-255 (default 3)",
    )
    parser.add_argument(
        "--spacing", type=positive, default=50.0, metavar="M",
        help="metres between --count vehicles (default %(default)g)",
    )
    parser.add_argument(
        "--base-port", type=port, default=DEFAULT_BASE_PORT,
        help="vehicle I sends to UDP base+I (default %(default)s, PX4 SITL)",
    )
    parser.add_argument(
        "--local-base-port", type=port, default=None,
        help="bind vehicle I to UDP base+I (PX4: 14580; default: a free port each)",
    )
    parser.add_argument(
        "--host", default="127.0.0.1",
        help="address to bind and send to (default %(default)s)",
    )
    parser.add_argument(
        "--speedup", type=positive, default=1.0,
        help="simulated seconds per wall second (default %(default)g)",
    )
    parser.add_argument(
        "--signing-key", default=None, metavar="HEX|@FILE",
        help="MAVLink 2 signing key: 64 hex digits or @file (32 raw bytes or hex)",
    )
    parser.add_argument(
        "--tlog-dir", type=Path, default=None, metavar="DIR",
        help="write vehicle_<id>.tlog files there (default: none)",
    )
    parser.add_argument(
        "--cruise-speed", type=positive, default=None, metavar="M/S",
        help="cruise speed in m/s, also the time_remaining divisor (default: the "
        "scenario's sitl.cruise_speed_mps, else 10)",
    )
    parser.add_argument(
        "--nf-heartbeat", choices=("keep", "stop"), default="keep",
        help="scheduled NF faults keep the heartbeat or go silent (default %(default)s)",
    )
    parser.add_argument(
        "--duration", type=non_negative, default=None, metavar="S",
        help="stop after this many wall seconds (default: until interrupted)",
    )
    parser.add_argument("--json", action="store_true", help="print one JSON line of vehicles")


def build_configs(args: argparse.Namespace) -> list[VehicleConfig]:
    """The vehicles; raises ValueError (naming the option or the file) for bad input."""
    key = parse_signing_key(args.signing_key) if args.signing_key else None
    ts = signing_timestamp_now()
    hb = args.nf_heartbeat == "keep"
    if args.scenario:
        if args.count is not None:
            raise ValueError("give a scenario or --count, not both")
        # The same vehicles as `uav-replan sitl` flies.
        return scenario_vehicles(
            load_scenario(args.scenario), cruise_speed_mps=args.cruise_speed,
            signing_key=key, signing_timestamp=ts, nf_heartbeat=hb,
        )
    params = VehicleParams(cruise_speed_mps=args.cruise_speed or 10.0)
    n = 3 if args.count is None else args.count
    return [
        VehicleConfig(uav_id=i, position=((i - 1) * args.spacing, 0.0), params=params,
                      signing_key=key, signing_timestamp=ts, nf_heartbeat=hb)
        for i in range(1, n + 1)
    ]


async def serve(args: argparse.Namespace, configs: list[VehicleConfig]) -> int:
    stop = asyncio.Event()
    got: list[int] = []

    def on_signal(sig: int) -> None:
        got.append(sig)
        stop.set()

    loop = asyncio.get_running_loop()
    for sig in (signal.SIGINT, signal.SIGTERM):
        loop.add_signal_handler(sig, on_signal, sig)
    try:
        fleet = await Fleet.start(
            configs, base_port=args.base_port, local_base_port=args.local_base_port,
            host=args.host, speedup=args.speedup, tlog_dir=args.tlog_dir,
        )
        try:
            if args.json:
                vehicles = [{"id": i.uav_id, "sysid": i.sysid, "connect": i.connect}
                            for i in fleet.infos]
                print(json.dumps({"vehicles": vehicles}), flush=True)
            else:
                for i in fleet.infos:
                    print(f"vehicle {i.uav_id}: sysid {i.sysid}, connect {i.connect} "
                          f"(vehicle port {i.local_port})", flush=True)
                print(f"{len(fleet.infos)} vehicles at x{args.speedup:g} speed; "
                      "Ctrl-C to stop", flush=True)
            with contextlib.suppress(TimeoutError):
                await asyncio.wait_for(stop.wait(), args.duration)
        finally:
            fleet.close()
            await asyncio.sleep(0)
    finally:
        for sig in (signal.SIGINT, signal.SIGTERM):
            loop.remove_signal_handler(sig)
    return EXIT_INTERRUPTED if signal.SIGINT in got else EXIT_OK


def run(args: argparse.Namespace) -> int:
    try:
        configs = build_configs(args)
    except (ScenarioError, ValueError, OSError) as exc:
        return fail(args, exc)
    try:
        return asyncio.run(serve(args, configs))
    except OSError as exc:
        return fail(args, exc, EXIT_FAILED)
