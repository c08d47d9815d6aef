"""The app interface on virtual time (demo protocol) and the peer monitor."""

from __future__ import annotations

import numpy as np

from gcs_bridge.mesh.app import BusHost, MeshApp
from gcs_bridge.mesh.liveliness import PeerMonitor, PeerState
from tests.support.beacons import NeighbourBeacons

from .helpers import build_bus
from .test_properties import two_hop_sets

CHAIN = [(0.0, 0.0), (100.0, 0.0), (200.0, 0.0), (300.0, 0.0), (400.0, 0.0)]


def host(positions: list[tuple[float, float]], radius: float, **kw: object) -> BusHost:
    bus = build_bus(positions, radius, **kw)  # type: ignore[arg-type]
    apps: dict[int, MeshApp] = {
        u: NeighbourBeacons(u, count=3, period_s=1.0) for u in bus.cores
    }
    h = BusHost(bus, apps, peer_timeout_s=2.5)
    h.start()
    return h


def test_demo_neighbour_tables_on_a_chain() -> None:
    h = host(CHAIN, 150.0)
    h.bus.run(until=10.0)
    tables = {u: a.table for u, a in h.apps.items()}  # type: ignore[attr-defined]
    assert tables[1] == {2: 0, 3: 1}
    assert tables[3] == {1: 1, 2: 0, 4: 0, 5: 1}
    assert tables[5] == {3: 1, 4: 0}
    # 3 beacons each, one relay per beacon per in-range neighbour at most.
    assert sum(1 for r in h.bus.air if r.hop == 0) == 15


def test_demo_tables_match_reference_on_random_topology() -> None:
    rng = np.random.default_rng(7)
    pos = [(float(x), float(y)) for x, y in rng.integers(0, 1000, size=(25, 2))]
    h = host(pos, 250.5)
    h.bus.run(until=10.0)
    expected = two_hop_sets([(int(x), int(y)) for x, y in pos], 250.5)
    for u, app in h.apps.items():
        assert set(app.table) == expected[u - 1]  # type: ignore[attr-defined]


def test_demo_with_loss_tables_within_reference() -> None:
    rng = np.random.default_rng(3)
    pos = [(float(x), float(y)) for x, y in rng.integers(0, 1000, size=(20, 2))]
    h = host(pos, 300.5, loss=0.3, seed=11)
    h.bus.run(until=10.0)
    expected = two_hop_sets([(int(x), int(y)) for x, y in pos], 300.5)
    sizes = []
    for u, app in h.apps.items():
        assert set(app.table) <= expected[u - 1]  # type: ignore[attr-defined]
        sizes.append(len(app.table))  # type: ignore[attr-defined]
    assert sum(sizes) > 0  # the lossy run is not vacuous


def test_killed_peer_reported_down_by_token_and_by_timeout() -> None:
    h = host(CHAIN[:3], 150.0)
    h.bus.run(until=0.5)
    h.kill(2, token=True)
    h.kill(3, token=False)  # frozen: no token deletion, the timeout must catch it
    h.bus.run(until=10.0)
    downs = [(e.peer, e.reason) for e in h.events[1] if e.state is PeerState.DOWN]
    assert (2, "token_deleted") in downs
    assert (3, "timeout") in downs
    assert h.apps[1].down == {2, 3}  # type: ignore[attr-defined]


def test_monitor_units() -> None:
    m = PeerMonitor(1, timeout_s=2.0)
    assert m.heard(1, 0.0) == []  # never about itself
    assert [e.state for e in m.heard(2, 0.0)] == [PeerState.UP]
    assert m.heard(2, 1.0) == []
    assert m.next_timer() == 3.0
    assert m.poll(2.9) == []
    (down,) = m.poll(3.1)
    assert (down.peer, down.state, down.reason) == (2, PeerState.DOWN, "timeout")
    assert [e.reason for e in m.heard(2, 4.0)] == ["heard"]  # timeout is not final
    (gone,) = m.token(2, False, 5.0)
    assert gone.reason == "token_deleted"
    assert m.heard(2, 5.1) == []  # a late frame does not revive a deleted token
    assert [e.reason for e in m.token(2, True, 6.0)] == ["token"]
    assert m.alive == frozenset({2})


def test_a_frozen_peer_whose_lease_runs_out_is_said_down_again_as_gone() -> None:
    """Silent first (the timeout: frozen, or out of range), then its token goes
    (the lease ran out: the process is gone): that is news, said once."""
    m = PeerMonitor(1, timeout_s=2.0)
    m.heard(2, 0.0)
    assert [e.reason for e in m.poll(2.5)] == ["timeout"]
    assert [(e.state, e.reason) for e in m.token(2, False, 10.0)] == [
        (PeerState.DOWN, "token_deleted")]
    assert m.token(2, False, 11.0) == []
    assert m.token(3, False, 11.0) == []  # never heard of: nothing to say
    assert m.alive == frozenset()


def test_a_peer_that_leaves_is_down_as_left_and_its_token_end_says_nothing() -> None:
    """Its leaving token first: DOWN "left" (also when silent already, so
    that what is known of it goes); the token's end after it is no news, a
    late frame does not revive it, its alive token seen late (history) does
    not either; a new process of that id, after the leaving token went, does."""
    m = PeerMonitor(1, timeout_s=2.0)
    m.heard(2, 0.0)
    m.heard(3, 0.0)
    assert [e.reason for e in m.poll(2.5)] == ["timeout", "timeout"]
    m.heard(2, 2.6)
    assert [(e.peer, e.state, e.reason) for e in m.leaving(2, True, 3.0)] == [
        (2, PeerState.DOWN, "left")]
    assert [(e.peer, e.reason) for e in m.leaving(3, True, 3.0)] == [(3, "left")]
    assert m.leaving(4, True, 3.0) == []  # never heard of
    assert m.token(2, False, 3.1) == [] and m.token(3, False, 3.1) == []
    assert m.heard(2, 3.2) == [] and m.token(2, True, 3.3) == []
    assert m.leaving(2, False, 3.4) == []
    assert [e.reason for e in m.token(2, True, 5.0)] == ["token"]
    assert m.alive == frozenset({2})


def test_stop_on_purpose_against_kill_on_the_bus() -> None:
    h = host(CHAIN[:3], 150.0)
    h.bus.run(until=0.5)
    h.stop(2)
    h.kill(3, token=True)
    h.bus.run(until=10.0)
    downs = [(e.peer, e.reason) for e in h.events[1] if e.state is PeerState.DOWN]
    assert downs == [(2, "left"), (3, "token_deleted")]


def test_hundred_agents_on_virtual_time() -> None:
    # Table 1 scale: 100 agents, 3 beacons each, tables equal the reference.
    rng = np.random.default_rng(100)
    pos = [(float(x), float(y)) for x, y in rng.integers(0, 5000, size=(100, 2))]
    h = host(pos, 600.5)
    h.bus.run(until=10.0)
    expected = two_hop_sets([(int(x), int(y)) for x, y in pos], 600.5)
    for u, app in h.apps.items():
        assert set(app.table) == expected[u - 1]  # type: ignore[attr-defined]
    assert all(r.hop <= 1 for r in h.bus.air)
    # After the last beacon everyone falls silent: all peers time out, once each.
    for u in h.apps:
        downs = [e.peer for e in h.events[u] if e.state is PeerState.DOWN]
        assert sorted(downs) == sorted(expected[u - 1])
