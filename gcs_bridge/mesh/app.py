"""The interface for protocols above the gossip layer, and two hosts for them.

A protocol (beacons, replan requests, allocation) is written once as a sans-IO
`MeshApp`: it reacts to deliveries, peer events and its own timer, and
returns `Outgoing` messages. The same object then runs
- on virtual time, many agents in one `VirtualBus` (`BusHost`), for tests and
  fast simulation with scripted loss, delay and kills; or
- on Zenoh, one asyncio task per agent (`run_app`), any number of agents per
  process and session.

Apps never see frames, keys, hops limits or sockets; they choose relaying per
message with `Outgoing.relay` (honoured when the swarm's `RelayPolicy` is
`RelayMode.FLAG`) or per kind (`RelayMode.KINDS`). Retries are the app's job:
a lost message is re-sent as a new message (a new sequence number), which
keeps the once-delivery rule simple for everyone.
"""

from __future__ import annotations

import asyncio
import logging
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Protocol

from gcs_bridge.mesh.bus import VirtualBus
from gcs_bridge.mesh.core import Delivery
from gcs_bridge.mesh.liveliness import PeerEvent, PeerMonitor

if TYPE_CHECKING:
    from gcs_bridge.mesh.zenoh_adapter import MeshAgent

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class Outgoing:
    kind: str
    payload: bytes
    relay: bool = False


class MeshApp(Protocol):
    def start(self, now: float) -> Sequence[Outgoing]: ...

    def on_delivery(self, delivery: Delivery, now: float) -> Sequence[Outgoing]: ...

    def on_peer_event(self, event: PeerEvent, now: float) -> Sequence[Outgoing]: ...

    def on_timer(self, now: float) -> Sequence[Outgoing]: ...

    def next_timer(self) -> float | None:
        """Absolute time of the next `on_timer` call wanted, or None."""
        ...


class BusHost:
    """Runs one app per agent of a VirtualBus, with a PeerMonitor each.

    `kill(uav)` removes an agent as a crash would: it stops transmitting and
    receiving; with `token=True` the others also get an immediate DOWN, as
    Zenoh's liveliness would give them. Otherwise (a frozen process) they
    notice by timeout, and its token goes when Zenoh's lease runs out,
    `lease_s` later (None: never). `stop(uav)` is a stop on purpose: its
    leaving token first, then its token's end, as `AsyncMesh.leave` and
    `remove_agent` give them.
    `emit(uav, out)` sends an output the harness got from an app some other
    way (a vehicle's frame, say) and re-arms its timer; `after(uav)` runs
    after every emit.
    """

    def __init__(
        self,
        bus: VirtualBus,
        apps: dict[int, MeshApp],
        *,
        peer_timeout_s: float = 3.0,
        lease_s: float | None = 10.0,
        after: Callable[[int], None] | None = None,
    ) -> None:
        if set(apps) != set(bus.cores):
            raise ValueError("one app per joined core")
        self.bus = bus
        self.apps = apps
        self.monitors = {u: PeerMonitor(u, peer_timeout_s) for u in apps}
        self.events: dict[int, list[PeerEvent]] = {u: [] for u in apps}
        self._armed: dict[int, float | None] = {}
        self._mon_armed: dict[int, float | None] = {}
        self.after = after
        self.lease_s = lease_s
        bus.on_delivery = self._on_delivery

    def start(self) -> None:
        for uav, app in self.apps.items():
            self.emit(uav, app.start(self.bus.now))

    def kill(self, uav: int, *, token: bool = True) -> None:
        del self.bus.cores[uav]
        del self.apps[uav]
        del self.monitors[uav]
        if token:
            self._token_gone(uav)
        elif self.lease_s is not None:
            self.bus.at(self.bus.now + self.lease_s, lambda: self._token_gone(uav))

    def stop(self, uav: int) -> None:
        for other in self.apps:
            if other != uav:
                self._peer(other, self.monitors[other].leaving(uav, True, self.bus.now))
        self.kill(uav, token=True)

    def _token_gone(self, uav: int) -> None:
        for other in list(self.apps):
            self._peer(other, self.monitors[other].token(uav, False, self.bus.now))

    def _on_delivery(self, uav: int, d: Delivery, bus: VirtualBus) -> None:
        if uav not in self.apps:
            return
        mon = self.monitors[uav]
        heard = mon.heard(d.envelope.origin, bus.now) + mon.heard(d.envelope.sender, bus.now)
        self._peer(uav, heard)
        if uav in self.apps:
            self.emit(uav, self.apps[uav].on_delivery(d, bus.now))
        self._arm_monitor(uav)

    def _peer(self, uav: int, events: list[PeerEvent]) -> None:
        for ev in events:
            self.events[uav].append(ev)
            if uav in self.apps:
                self.emit(uav, self.apps[uav].on_peer_event(ev, self.bus.now))

    def emit(self, uav: int, out: Sequence[Outgoing]) -> None:
        if uav not in self.apps:
            return
        for msg in out:
            self.bus.send(uav, msg.kind, msg.payload, relay=msg.relay)
        if self.after is not None:
            self.after(uav)
        self._arm(uav)

    def _arm(self, uav: int) -> None:
        t = self.apps[uav].next_timer()
        if t is None or self._armed.get(uav) == t:
            return
        self._armed[uav] = t

        def fire() -> None:
            if uav not in self.apps or self._armed.get(uav) != t:
                return  # superseded or dead
            self._armed[uav] = None
            self.emit(uav, self.apps[uav].on_timer(self.bus.now))

        self.bus.at(t, fire)

    def _arm_monitor(self, uav: int) -> None:
        t = self.monitors[uav].next_timer()
        pending = self._mon_armed.get(uav)
        # One pending poll per agent: a poll due earlier re-arms itself when it fires.
        if t is None or (pending is not None and pending <= t):
            return
        self._mon_armed[uav] = t

        def poll() -> None:
            if self._mon_armed.get(uav) == t:
                self._mon_armed[uav] = None
            if uav in self.monitors:
                self._peer(uav, self.monitors[uav].poll(self.bus.now))
                self._arm_monitor(uav)

        self.bus.at(t + 1e-9, poll)


class AppRunner:
    """Drive one app on one Zenoh-backed agent, on the event loop thread.

    Deliveries and peer events go straight to the app (the agent's queues
    are bypassed while it runs); what the app returns is sent and its timer
    re-armed with `loop.call_later`, as aioquic's asyncio adapter does.
    `emit(out)` does the same for an output the host got from the app some
    other way (a MAVLink frame, say), and `after` runs after every emit.
    """

    def __init__(
        self, agent: MeshAgent, app: MeshApp, *, after: Callable[[], None] | None = None
    ) -> None:
        self.agent = agent
        self.app = app
        self.after = after
        self.clock = agent.clock
        self._loop = asyncio.get_running_loop()
        self._timer: asyncio.TimerHandle | None = None

    def start(self) -> None:
        self.agent.set_handlers(
            lambda d: self.emit(self.app.on_delivery(d, self.clock())),
            lambda ev: self.emit(self.app.on_peer_event(ev, self.clock())),
        )
        self.emit(self.app.start(self.clock()))

    def emit(self, out: Sequence[Outgoing]) -> None:
        for msg in out:
            self.agent.send(msg.kind, msg.payload, relay=msg.relay)
        if self.after is not None:
            self.after()
        if self._timer is not None:
            self._timer.cancel()
            self._timer = None
        t = self.app.next_timer()
        if t is not None:
            self._timer = self._loop.call_later(max(0.0, t - self.clock()), self._fire)

    def _fire(self) -> None:
        t = self.app.next_timer()
        if t is not None and self.clock() < t:
            self.emit(())  # woke early against the app's clock: re-arm
        else:
            self.emit(self.app.on_timer(self.clock()))

    def close(self) -> None:
        self.agent.set_handlers(None, None)
        if self._timer is not None:
            self._timer.cancel()
            self._timer = None


async def run_app(agent: MeshAgent, app: MeshApp, stop: asyncio.Event) -> None:
    """Drive one app on one Zenoh-backed agent until `stop` is set."""
    runner = AppRunner(agent, app)
    try:
        runner.start()
        await stop.wait()
    finally:
        runner.close()
