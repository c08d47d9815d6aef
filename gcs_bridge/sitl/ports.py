"""Free loopback ports for the closed loop, its tests and its benchmarks.

The port is found by binding to port 0 and closing: another process may take
it before it is used again, so callers that can should retry on EADDRINUSE.
"""

from __future__ import annotations

import socket
from collections.abc import Sequence


def free_tcp_port() -> int:
    """A TCP port on 127.0.0.1 that was free a moment ago."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def free_udp_base(ids: Sequence[int], avoid: int | None = None) -> int:
    """A base port such that base + id is a free UDP port for every id
    (the PX4 SITL layout: vehicle I talks to the GCS at base + I), at least
    `max(ids)` away from `avoid`."""
    for _ in range(200):
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
            s.bind(("127.0.0.1", 0))
            base = int(s.getsockname()[1]) - min(ids)
        if base < 1024 or base + max(ids) > 65535:
            continue
        if avoid is not None and abs(base - avoid) <= max(ids):
            continue
        socks = []
        try:
            for i in ids:
                u = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
                socks.append(u)
                u.bind(("127.0.0.1", base + i))
            return base
        except OSError:
            continue
        finally:
            for u in socks:
                u.close()
    raise RuntimeError("no free block of UDP ports on loopback")
