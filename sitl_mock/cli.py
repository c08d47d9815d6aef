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
SIGINT or SIGTERM stop it cleanly (exit 0).
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import json
import logging
import signal
import sys
from pathlib import Path

from sitl_mock.adapter import DEFAULT_BASE_PORT, Fleet, signing_timestamp_now
from sitl_mock.core import VehicleConfig, scenario_vehicles
from sitl_mock.vehicle import VehicleParams

logger = logging.getLogger(__name__)


class CliError(ValueError):
    pass


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("scenario", nargs="?", help="scenario YAML (default: --count vehicles)")
    parser.add_argument("--count", type=int, default=None,
                        help="without a scenario: this many vehicles (default 3)")
    parser.add_argument("--spacing", type=float, default=50.0,
                        help="metres between --count vehicles (default 50)")
    parser.add_argument("--base-port", type=int, default=DEFAULT_BASE_PORT,
                        help="vehicle I sends to UDP base+I (default 14540, PX4 SITL)")
    parser.add_argument("--local-base-port", type=int, default=None,
                        help="bind vehicle I to base+I (PX4: 14580); default a free port")
    parser.add_argument("--host", default="127.0.0.1", help="address to bind and send to")
    parser.add_argument("--speedup", type=float, default=1.0,
                        help="simulated seconds per wall second (default 1)")
    parser.add_argument("--signing-key", default=None,
                        help="MAVLink 2 signing key: 64 hex digits or @file (32 raw bytes or hex)")
    parser.add_argument("--tlog-dir", type=Path, default=None,
                        help="write vehicle_<id>.tlog files there")
    parser.add_argument("--cruise-speed", type=float, default=None,
                        help="cruise speed m/s, also the time_remaining divisor (default: the "
                             "scenario's sitl.cruise_speed_mps, else 10)")
    parser.add_argument("--nf-heartbeat", choices=("keep", "stop"), default="keep",
                        help="scheduled NF faults keep the heartbeat or go silent (default keep)")
    parser.add_argument("--duration", type=float, default=None,
                        help="stop after this many wall seconds (default: until interrupted)")
    parser.add_argument("--json", action="store_true", help="print one JSON line of vehicles")


def parse_key(text: str) -> bytes:
    """A 32-byte signing key from 64 hex digits or @file (raw 32 bytes or hex text)."""
    if text.startswith("@"):
        data = Path(text[1:]).read_bytes()
        if len(data) == 32:
            return data
        text = data.decode("ascii", errors="replace").strip()
    try:
        key = bytes.fromhex(text)
    except ValueError as exc:
        raise CliError(f"--signing-key: not hex: {exc}") from None
    if len(key) != 32:
        raise CliError(f"--signing-key: need 32 bytes (64 hex digits), got {len(key)}")
    return key


def build_configs(args: argparse.Namespace) -> list[VehicleConfig]:
    key = parse_key(args.signing_key) if args.signing_key else None
    ts = signing_timestamp_now()
    hb = args.nf_heartbeat == "keep"
    if args.scenario:
        if args.count is not None:
            raise CliError("give a scenario or --count, not both")
        from planners.scenario import load_scenario

        sc = load_scenario(args.scenario)
        # The same vehicles as `uav-replan sitl` flies.
        try:
            return scenario_vehicles(
                sc, cruise_speed_mps=args.cruise_speed, signing_key=key, signing_timestamp=ts,
                nf_heartbeat=hb,
            )
        except ValueError as exc:
            raise CliError(str(exc)) from None
    params = VehicleParams(cruise_speed_mps=args.cruise_speed or 10.0)
    n = 3 if args.count is None else args.count
    if not 1 <= n <= 255:
        raise CliError(f"--count must be 1..255 (system ids), got {n}")
    return [
        VehicleConfig(uav_id=i, position=((i - 1) * args.spacing, 0.0), params=params,
                      signing_key=key, signing_timestamp=ts, nf_heartbeat=hb)
        for i in range(1, n + 1)
    ]


async def serve(args: argparse.Namespace, configs: list[VehicleConfig]) -> int:
    stop = asyncio.Event()
    loop = asyncio.get_running_loop()
    for sig in (signal.SIGINT, signal.SIGTERM):
        loop.add_signal_handler(sig, stop.set)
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
    return 0


def run(args: argparse.Namespace) -> int:
    try:
        configs = build_configs(args)
    except (CliError, ValueError, OSError) as exc:
        print(f"uav-replan mock: {exc}", file=sys.stderr)
        return 2
    try:
        return asyncio.run(serve(args, configs))
    except OSError as exc:
        print(f"uav-replan mock: {exc}", file=sys.stderr)
        return 1
