"""A page that only counts: a WebSocket reader on a thread of its own.

`bench sitl --web` connects one while the loop runs, so the server does all
the work a browser would make it do (every snapshot serialised and sent),
and reports how many snapshots a second arrived.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import threading
import time

import aiohttp

log = logging.getLogger(__name__)


class PageProbe:
    def __init__(self, url: str) -> None:
        self.ws_url = url.rstrip("/").replace("http://", "ws://", 1) + "/ws"
        self.snapshots = 0
        self.bytes = 0
        self.first: float | None = None
        self.last: float | None = None
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._main, name="page-probe", daemon=True)

    def start(self) -> PageProbe:
        self._thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        self._thread.join(timeout=10)

    @property
    def rate_hz(self) -> float | None:
        """Snapshots a second while connected."""
        if self.first is None or self.last is None or self.last <= self.first:
            return None
        return (self.snapshots - 1) / (self.last - self.first)

    def _main(self) -> None:
        with contextlib.suppress(Exception):
            asyncio.run(self._read())

    async def _read(self) -> None:
        async with aiohttp.ClientSession() as session, session.ws_connect(self.ws_url) as ws:
            while not self._stop.is_set():
                try:
                    msg = await ws.receive(timeout=0.2)
                except TimeoutError:
                    continue
                if msg.type != aiohttp.WSMsgType.TEXT:
                    break
                if '"kind":"snapshot"' in msg.data[:40]:
                    now = time.monotonic()
                    self.first = self.first or now
                    self.last = now
                    self.snapshots += 1
                    self.bytes += len(msg.data)
