"""A lossy, jittery UDP relay between each vehicle and its bridge (SITL faults).

For vehicle I the relay listens where the vehicle sends (the GCS port of the
PX4 layout) and forwards to the bridge's own port; the bridge's replies go
back to the vehicle's address. Each datagram is dropped with probability
`loss` and delayed by a uniform 0..`jitter_s` (so datagrams also reorder),
independently in both directions, from a seeded generator.
"""

from __future__ import annotations

import asyncio
import os
import random
import signal
import threading
import time
from collections.abc import Sequence
from typing import Any

Addr = tuple[str, int]


class _Side(asyncio.DatagramProtocol):
    def __init__(self, relay: LossyRelay, name: str) -> None:
        self.relay, self.name = relay, name
        self.transport: asyncio.DatagramTransport | None = None
        self.peer: Addr | None = None  # who last sent to this side

    def connection_made(self, transport: asyncio.BaseTransport) -> None:
        self.transport = transport  # type: ignore[assignment]

    def datagram_received(self, data: bytes, addr: Addr) -> None:
        self.peer = addr
        self.relay.forward(self, data)


class LossyRelay:
    """One vehicle's link: `vehicle_port` (where it sends) <-> `bridge_port`."""

    def __init__(self, loss: float, jitter_s: float, rng: random.Random) -> None:
        self.loss, self.jitter_s, self.rng = loss, jitter_s, rng
        self.vehicle_side = _Side(self, "vehicle")
        self.bridge_side = _Side(self, "bridge")
        self.bridge_addr: Addr = ("127.0.0.1", 0)
        self.forwarded = self.dropped = 0

    async def open(self, vehicle_port: int, bridge_port: int) -> None:
        loop = asyncio.get_running_loop()
        await loop.create_datagram_endpoint(lambda: self.vehicle_side,
                                            local_addr=("127.0.0.1", vehicle_port))
        await loop.create_datagram_endpoint(lambda: self.bridge_side,
                                            local_addr=("127.0.0.1", 0))
        self.bridge_addr = ("127.0.0.1", bridge_port)

    def forward(self, side: _Side, data: bytes) -> None:
        if self.rng.random() < self.loss:
            self.dropped += 1
            return
        out, to = ((self.bridge_side, self.bridge_addr) if side is self.vehicle_side
                   else (self.vehicle_side, self.vehicle_side.peer))
        if to is None or out.transport is None:
            return
        self.forwarded += 1
        delay = self.rng.uniform(0.0, self.jitter_s)
        asyncio.get_running_loop().call_later(delay, out.transport.sendto, data, to)

    def close(self) -> None:
        for s in (self.vehicle_side, self.bridge_side):
            if s.transport is not None:
                s.transport.close()


def relay_main(pairs: Sequence[tuple[int, int]], loss: float, jitter_s: float, seed: int,
               ready: Any, stop_evt: Any) -> None:
    """Process entry: relays for (vehicle_port, bridge_port) pairs until `stop_evt`."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)

    async def serve() -> None:
        loop = asyncio.get_running_loop()
        stop = asyncio.Event()

        def watch() -> None:
            parent = os.getppid()
            while not stop_evt.value and os.getppid() == parent:  # see sitl_cmd.wait_for_flag
                time.sleep(0.05)
            loop.call_soon_threadsafe(stop.set)

        threading.Thread(target=watch, daemon=True).start()
        relays = []
        try:
            for k, (vport, bport) in enumerate(pairs):
                r = LossyRelay(loss, jitter_s, random.Random(seed * 1000 + k))
                await r.open(vport, bport)
                relays.append(r)
            ready.set()
            await stop.wait()
        finally:
            for r in relays:
                r.close()

    asyncio.run(serve())
