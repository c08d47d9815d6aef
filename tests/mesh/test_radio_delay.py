"""The emulated radio's delay runs from a frame's arrival, as a real radio's
time in the air does, not from when a busy event loop gets to it."""

from __future__ import annotations

from collections.abc import Callable
from types import SimpleNamespace
from typing import Any

import pytest

from gcs_bridge.mesh.core import MeshConfig
from gcs_bridge.mesh.radio import DelayedRadio
from gcs_bridge.mesh.zenoh_adapter import AsyncMesh, ZenohSettings


class StubLoop:
    """The loop calls the adapter makes, on a clock the test sets."""

    def __init__(self, now: float) -> None:
        self.now = now
        self.calls: list[tuple[str, float]] = []

    def time(self) -> float:
        return self.now

    def is_closed(self) -> bool:
        return False

    def call_at(self, when: float, fn: Callable[..., None], *args: Any) -> None:
        self.calls.append(("at", when))

    def call_soon(self, fn: Callable[..., None], *args: Any) -> None:
        self.calls.append(("soon", self.now))

    def call_soon_threadsafe(self, fn: Callable[..., None], *args: Any) -> None:
        self.calls.append(("handed over", self.now))


def _mesh(loop: StubLoop) -> AsyncMesh:
    mesh = AsyncMesh(MeshConfig(swarm="s", key=bytes(32)), ZenohSettings())
    mesh._loop = loop  # type: ignore[assignment]
    mesh.agents = {1: SimpleNamespace(core=SimpleNamespace(radio=DelayedRadio(0.01)))}  # type: ignore[dict-item]
    return mesh


def test_a_frame_is_heard_its_delay_after_it_came() -> None:
    loop = StubLoop(100.0)
    mesh = _mesh(loop)
    mesh._on_sample(SimpleNamespace(payload=SimpleNamespace(to_bytes=lambda: b"frame")))
    assert mesh._inbox == [(100.0, b"frame")] and loop.calls == [("handed over", 100.0)]
    loop.now = 100.004  # the loop drains it 4 ms later: 6 ms of the delay are left
    mesh._drain()
    assert loop.calls[-1] == ("at", 100.01)


def test_a_frame_that_waited_out_its_delay_in_a_busy_loop_is_heard_at_once() -> None:
    loop = StubLoop(100.0)
    mesh = _mesh(loop)
    mesh._inbox = [(100.0, b"frame")]
    loop.now = 100.025  # a 25 ms path estimate held the loop
    mesh._drain()
    assert loop.calls == [("soon", 100.025)]


def test_a_frame_sent_here_is_heard_a_delay_from_now() -> None:
    loop = StubLoop(50.0)
    _mesh(loop)._schedule(b"frame")
    assert loop.calls == [("at", 50.01)]


def test_a_frame_heard_late_says_how_late() -> None:
    """A busy loop runs the hearing after the frame was due: the agent is told
    by how much, and its deliveries carry the time it was due."""
    from gcs_bridge.mesh.zenoh_adapter import _hear_all

    heard: list[tuple[bytes, float]] = []
    agent = SimpleNamespace(_hear=lambda data, late: heard.append((data, late)))
    _hear_all([agent], b"frame", 100.01, StubLoop(100.035))  # type: ignore[list-item]
    _hear_all([agent], b"frame", 100.05, StubLoop(100.04))  # type: ignore[list-item]
    assert heard[0][0] == b"frame" and heard[0][1] == pytest.approx(0.025)
    assert heard[1] == (b"frame", 0.0)
