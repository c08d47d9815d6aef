"""Settings every test module shares.

pymavlink's `mavutil` speaks MAVLink 1 unless MAVLINK20 is set before it is
first imported; the tests that use it as an independent ground station need
MAVLink 2, whichever module imports it first.

`no_leftovers` (used by the end-to-end tests): the test fails if a process
it started, or an inet socket it or its processes opened, is still there at
its end (tests/support/leftovers.py says how that is found).

`uav-replan`'s `main()` configures the process's logging, as a command line
does; tests that call it in-process get pytest's logging back afterwards.
"""

from __future__ import annotations

import logging
import os
from collections.abc import Iterator

import pytest

from tests.support.leftovers import MARK_VAR, Leftovers, supported

os.environ["MAVLINK20"] = "1"


@pytest.fixture
def no_leftovers(monkeypatch: pytest.MonkeyPatch) -> Iterator[Leftovers | None]:
    """Fails the test if it leaves a process or a port behind (Linux /proc;
    elsewhere nothing is checked)."""
    if not supported():
        yield None
        return
    left = Leftovers()
    monkeypatch.setenv(MARK_VAR, left.mark)
    yield left
    problem = left.check()
    if problem is not None:
        pytest.fail(problem)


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
