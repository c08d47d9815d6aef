"""A tiny protocol on the mesh (neighbour discovery) for the mesh tests.

`NeighbourBeacons` is the example `MeshApp`: every agent floods a few beacons
and builds a table origin -> hop at which it first heard it (0: in radio
range, 1: through one relay). It runs unchanged on the virtual bus and on
Zenoh. `run_peer` is a process entry point (multiprocessing spawn) for
loopback tests.
"""

from __future__ import annotations

import asyncio
import json
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

from gcs_bridge.mesh.app import Outgoing, run_app
from gcs_bridge.mesh.core import Delivery, MeshConfig
from gcs_bridge.mesh.liveliness import PeerEvent, PeerState
from gcs_bridge.mesh.radio import OFF, Point, Radio, RangeRadio
from gcs_bridge.mesh.zenoh_adapter import AsyncMesh, ZenohSettings

BEACON = "beacon"


class NeighbourBeacons:
    """Send `count` beacons `period_s` apart; record who was heard, at what hop."""

    def __init__(self, uav_id: int, *, count: int = 3, period_s: float = 0.5) -> None:
        self.uav_id = uav_id
        self.count = count
        self.period_s = period_s
        self.sent = 0
        self.table: dict[int, int] = {}  # origin -> smallest hop heard
        self.down: set[int] = set()
        self._next: float | None = None

    def _beacon(self, now: float) -> list[Outgoing]:
        self.sent += 1
        self._next = now + self.period_s if self.sent < self.count else None
        body = json.dumps({"id": self.uav_id, "n": self.sent}).encode()
        return [Outgoing(BEACON, body)]

    def start(self, now: float) -> Sequence[Outgoing]:
        return self._beacon(now)

    def on_delivery(self, delivery: Delivery, now: float) -> Sequence[Outgoing]:
        if delivery.kind == BEACON:
            origin = json.loads(delivery.payload)["id"]
            hop = delivery.envelope.hop
            self.table[origin] = min(hop, self.table.get(origin, hop))
        return ()

    def on_peer_event(self, event: PeerEvent, now: float) -> Sequence[Outgoing]:
        if event.state is PeerState.DOWN:
            self.down.add(event.peer)
        else:
            self.down.discard(event.peer)
        return ()

    def on_timer(self, now: float) -> Sequence[Outgoing]:
        return self._beacon(now) if self._next is not None else ()

    def next_timer(self) -> float | None:
        return self._next


@dataclass(frozen=True)
class PeerSpec:
    """One process: a Zenoh session and the agents it hosts."""

    swarm: str
    key: bytes
    agents: dict[int, Point]
    listen: tuple[str, ...] = ()
    connect: tuple[str, ...] = ()
    radius_m: float | None = None
    expect_peers: int = 1
    peer_wait_s: float = 10.0
    beacons: int = 5
    period_s: float = 0.2
    linger_s: float = 1.0
    settings_extra: dict[str, Any] = field(default_factory=dict)
    usrpwd: tuple[str, str, str] | None = None  # user, password, dictionary file


async def _run_peer(spec: PeerSpec, out: Any = None) -> dict[str, Any]:
    cfg = MeshConfig(swarm=spec.swarm, key=spec.key)
    settings = ZenohSettings(
        listen=spec.listen,
        connect=spec.connect,
        extra=spec.settings_extra,
        usrpwd_user=spec.usrpwd[0] if spec.usrpwd else None,
        usrpwd_password=spec.usrpwd[1] if spec.usrpwd else None,
        usrpwd_dictionary=spec.usrpwd[2] if spec.usrpwd else None,
    )
    async with AsyncMesh(cfg, settings) as mesh:
        if out is not None:
            out.put(("ready", None))
        deadline = time.monotonic() + spec.peer_wait_s
        while len(mesh.peers()) < spec.expect_peers and time.monotonic() < deadline:
            await asyncio.sleep(0.05)
        peers = len(mesh.peers())
        await asyncio.sleep(0.5)  # let subscriptions propagate before the first beacon
        radio: Radio = OFF if spec.radius_m is None else RangeRadio(spec.radius_m)
        stop = asyncio.Event()
        apps: dict[int, NeighbourBeacons] = {}
        tasks = []
        for uav, pos in spec.agents.items():
            agent = mesh.add_agent(uav, (lambda p: lambda _t: p)(pos), radio=radio)
            apps[uav] = NeighbourBeacons(uav, count=spec.beacons, period_s=spec.period_s)
            tasks.append(asyncio.create_task(run_app(agent, apps[uav], stop)))
        await asyncio.sleep(spec.beacons * spec.period_s + spec.linger_s)
        stop.set()
        await asyncio.gather(*tasks)
        stats = {u: a.core.stats.as_dict() for u, a in mesh.agents.items()}
        return {
            "peers": peers,
            "tables": {u: dict(a.table) for u, a in apps.items()},
            "stats": stats,
            "puts": mesh.puts,
        }


def run_peer(spec: PeerSpec, out: Any) -> None:
    """Process entry point: puts ("ready", None) once its session is open,
    then ("ok", result) or ("error", repr)."""
    try:
        out.put(("ok", asyncio.run(_run_peer(spec, out))))
    except BaseException as exc:
        out.put(("error", repr(exc)))
        raise
