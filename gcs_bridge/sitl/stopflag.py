"""How the closed loop's child processes learn that they must stop.

The runner sets a plain shared byte (`ctx.Value("b", lock=False)`) that each
child polls: an mp.Event's set() waits for every waiter to wake up, which a
SIGSTOPped or SIGKILLed child never does. A child whose runner died (SIGKILL
leaves it no time to clean up) stops as well.
"""

from __future__ import annotations

import asyncio
import os
import threading
import time
from typing import Any


def wait_for_flag(flag: Any) -> None:
    """Block until `flag.value` is set or the parent process is gone."""
    parent = os.getppid()
    while not flag.value and os.getppid() == parent:  # an orphan stops too
        time.sleep(0.05)


def stop_on_flag(flag: Any) -> asyncio.Event:
    """An event of the running loop, set when `flag` is (from a watcher thread)."""
    loop = asyncio.get_running_loop()
    stop = asyncio.Event()

    def watch() -> None:
        wait_for_flag(flag)
        loop.call_soon_threadsafe(stop.set)

    threading.Thread(target=watch, daemon=True).start()
    return stop
