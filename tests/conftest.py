"""Settings every test module shares.

pymavlink's `mavutil` speaks MAVLink 1 unless MAVLINK20 is set before it is
first imported; the tests that use it as an independent ground station need
MAVLink 2, whichever module imports it first.

`no_leftovers` (used by the end-to-end tests): the test fails if a process
it started, or an inet socket it or its processes opened, is still there at
its end (tests/support/leftovers.py says how that is found).

Commands started in the background by a non-interactive shell (`cmd &`, as
a script or CI may run pytest) inherit SIGINT ignored, and a Python child then
never turns SIGINT into KeyboardInterrupt: the tests that interrupt a command
would fail. So the test process handles SIGINT as an interactive one does, and
its children start with the default disposition.

`uav-replan`'s `main()` configures the process's logging, as a command line
does; tests that call it in-process get pytest's logging back afterwards.
"""

from __future__ import annotations

import logging
import os
import signal
from collections.abc import Iterator

import pytest

from tests.support.leftovers import MARK_VAR, Leftovers, supported

os.environ["MAVLINK20"] = "1"
if signal.getsignal(signal.SIGINT) is signal.SIG_IGN:
    signal.signal(signal.SIGINT, signal.default_int_handler)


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
