"""The asyncio host of bridge agents: one Zenoh session per process, any number of agents.

Each agent joins one MAVLink link (`gcs_bridge.mavlink`), one mesh identity
(`gcs_bridge.mesh`) and the protocol (`gcs_bridge.replan`) through a
`VehicleController`. One agent per process is the deployment on a companion
computer; many agents per process (repeat `--agent ID=CONN`) share one Zenoh
session and one event loop through the same code, for large SITL runs.

Status events (link up, fault assessed, subsystem formed, allocation, mission
acknowledged, reached, ...) go to a callback; the CLI prints them as JSON
lines on stdout, the SITL runner collects them through a queue.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from gcs_bridge.agent.controller import ControllerConfig, VehicleController
from gcs_bridge.mavlink.link import MavlinkAdapter
from gcs_bridge.mesh.app import run_app
from gcs_bridge.mesh.config import load_mesh_settings
from gcs_bridge.mesh.zenoh_adapter import AsyncMesh
from gcs_bridge.replan.protocol import ProtocolConfig, ReplanApp
from planners.estimation import path_estimator
from planners.model import Scenario

log = logging.getLogger(__name__)

StatusSink = Callable[[int, str, Mapping[str, Any]], None]
TICK_S = 0.05  # controller tick; MAVLink input is handled as it arrives


@dataclass(frozen=True)
class AgentSpec:
    uav_id: int
    mavlink: str  # pymavlink connection string


def read_key(text: str, what: str) -> bytes:
    """A swarm key given as hex or as @file (raw bytes or hex text)."""
    if text.startswith("@"):
        raw = Path(text[1:]).read_bytes().strip()
        try:
            return bytes.fromhex(raw.decode("ascii"))
        except (UnicodeDecodeError, ValueError):
            return raw
    try:
        return bytes.fromhex(text)
    except ValueError:
        raise ValueError(f"{what}: expected hexadecimal or @file") from None


async def run_bridges(
    scenario: Scenario,
    specs: Sequence[AgentSpec],
    mesh_section: Mapping[str, Any],
    *,
    stop: asyncio.Event,
    status: StatusSink,
    signing_key: bytes | None = None,
    estimator: str = "rrtstar",
    controller_config: ControllerConfig | None = None,
    protocol_config: ProtocolConfig | None = None,
    telemetry_period_s: float = 0.2,
    ready: Callable[[], None] | None = None,
) -> None:
    """Run the agents until `stop` is set; always closes links and the session.

    `ready` is called once every agent has its link and its mesh identity.
    """
    settings = load_mesh_settings(mesh_section, "bridge")
    estimate = path_estimator(scenario, estimator)  # type: ignore[arg-type]
    loop = asyncio.get_running_loop()
    adapters: list[MavlinkAdapter] = []
    controllers: list[VehicleController] = []
    tasks: list[asyncio.Task[None]] = []
    async with AsyncMesh(
        settings.mesh, settings.zenoh, peer_timeout_s=settings.peer_timeout_s
    ) as mesh:
        try:
            for spec in specs:

                def sink(event: str, data: Mapping[str, Any], uid: int = spec.uav_id) -> None:
                    status(uid, event, data)

                adapter = MavlinkAdapter(spec.mavlink, signing_key=signing_key)
                adapters.append(adapter)
                session = adapter.attach(spec.uav_id, origin=scenario.origin)
                ctl = VehicleController(
                    spec.uav_id, scenario, session, estimate, sink, controller_config
                )
                adapter.listeners.append(ctl.receive)
                app = ReplanApp(spec.uav_id, scenario, ctl.own_state, estimate, protocol_config)
                ctl.app = app
                controllers.append(ctl)
                radio = settings.make_radio(np.random.default_rng(spec.uav_id))
                # The radio range is judged at the predicted positions (SPEC 3).
                agent = mesh.add_agent(spec.uav_id, position=ctl.predicted, radio=radio)
                tasks.append(asyncio.create_task(run_app(agent, app, stop)))
                fd = adapter.fileno()
                if fd is not None:
                    loop.add_reader(fd, adapter.poll)
            tasks.append(
                asyncio.create_task(_drive(adapters, controllers, stop, status, telemetry_period_s))
            )
            if ready is not None:
                ready()
            await stop.wait()
        finally:
            for adapter in adapters:
                fd = adapter.fileno()
                if fd is not None:
                    loop.remove_reader(fd)
            stop.set()
            for t in tasks:
                t.cancel()
            for t in tasks:
                with contextlib.suppress(asyncio.CancelledError):
                    await t
            for adapter in adapters:
                adapter.close()


async def _drive(
    adapters: Sequence[MavlinkAdapter],
    controllers: Sequence[VehicleController],
    stop: asyncio.Event,
    status: StatusSink,
    telemetry_period_s: float,
) -> None:
    """Tick the controllers, forward protocol events, report positions."""
    seen = {c.uav_id: 0 for c in controllers}
    next_report = 0.0
    while not stop.is_set():
        now = time.monotonic()
        report = now >= next_report
        if report:
            next_report = now + telemetry_period_s
        for adapter, ctl in zip(adapters, controllers, strict=True):
            adapter.poll()
            ctl.tick(adapter.clock())
            app = ctl.app
            if app is not None:
                for ev in app.events[seen[ctl.uav_id] :]:
                    status(ctl.uav_id, ev.name, dict(ev.data))
                    if ev.name == "allocation_agreed" and app.last_inputs is not None:
                        status(ctl.uav_id, "inputs", app.last_inputs)
                seen[ctl.uav_id] = len(app.events)
            if report:
                pos = ctl.position()
                status(
                    ctl.uav_id,
                    "telemetry",
                    {
                        "position": list(pos) if pos else None,
                        "predicted": list(ctl.predicted(now)),
                        "phase": ctl.phase.value,
                        "task": ctl.task,
                    },
                )
        await asyncio.sleep(TICK_S)


def mesh_section(
    swarm: str,
    key: bytes,
    *,
    listen: Sequence[str],
    connect: Sequence[str],
    radio: Mapping[str, Any],
    relay: str = "flag",
) -> dict[str, Any]:
    """The `mesh` configuration section of a bridge process.

    Relaying follows the messages' own flag by default (the protocol relays
    everything but beacons). "never" suits a transport where everybody hears
    everybody (loopback without radio emulation): relays there only multiply
    the traffic by the fleet size.
    """
    return {
        "swarm": swarm,
        "key_hex": key.hex(),
        "relay": {"mode": relay},
        "radio": dict(radio),
        "zenoh": {"listen": list(listen), "connect": list(connect)},
    }
