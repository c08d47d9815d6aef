"""Settings every test module shares.

pymavlink's `mavutil` speaks MAVLink 1 unless MAVLINK20 is set before it is
first imported; the tests that use it as an independent ground station need
MAVLink 2, whichever module imports it first.

`uav-replan`'s `main()` configures the process's logging, as a command line
does; tests that call it in-process get pytest's logging back afterwards.
"""

from __future__ import annotations

import logging
import os
from collections.abc import Iterator

import pytest

os.environ["MAVLINK20"] = "1"


@pytest.fixture(autouse=True)
def _restore_logging() -> Iterator[None]:
    root = logging.getLogger()
    handlers, level = root.handlers[:], root.level
    yield
    for h in root.handlers:
        if h not in handlers:
            h.close()
    root.handlers[:] = handlers
    root.setLevel(level)
