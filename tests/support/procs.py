"""A command-line process under test: its pipes drained, its stop bounded.

`Proc` starts a command with stdout and stderr piped and reads both on
threads from the start, so a child that writes a lot never blocks on a full
pipe, and what it wrote is kept for the assertion messages. Its stdout lines
come one at a time with a deadline (`line`, `lines_until`); stderr can be
waited on for a line that contains some text (`wait_stderr`). `stop()` sends
SIGTERM (or another signal), waits a bounded time, then kills: a process
never outlives the test, whatever it does with the signal. Use it as a
context manager, or call `stop()` in a `finally`.

Ports: `udp_sink()` holds a UDP port from the OS for the block; a child that
has to bind a port it is given is started with `bound_or_retry`, which starts
it again on another port if that one was taken in between (EADDRINUSE).
"""

from __future__ import annotations

import contextlib
import queue
import signal
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Iterator, Sequence
from pathlib import Path
from types import TracebackType
from typing import IO

ROOT = Path(__file__).resolve().parents[2]


class ProcTimeout(AssertionError):
    pass


class Proc:
    def __init__(self, argv: Sequence[str], *, cwd: Path = ROOT,
                 env: dict[str, str] | None = None) -> None:
        self.argv = list(argv)
        self.popen = subprocess.Popen(
            self.argv, cwd=cwd, env=env, stdin=subprocess.DEVNULL,
            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
        )
        self._out: queue.Queue[str | None] = queue.Queue()
        self.out_lines: list[str] = []  # every stdout line read so far, by `line`
        self.err_lines: list[str] = []
        self._err_changed = threading.Condition()
        self._err_done = False
        self.killed = False  # it had to be killed after the signal's grace time
        assert self.popen.stdout is not None and self.popen.stderr is not None
        self._threads = [
            threading.Thread(target=self._pump, args=(self.popen.stdout, self._out.put),
                             daemon=True),
            threading.Thread(target=self._pump, args=(self.popen.stderr, self._err),
                             daemon=True),
        ]
        for t in self._threads:
            t.start()

    @classmethod
    def cli(cls, *args: str, env: dict[str, str] | None = None) -> Proc:
        """`uav-replan ARGS` (python -m gcs_bridge.cli) from the repository root."""
        return cls([sys.executable, "-m", "gcs_bridge.cli", *args], env=env)

    @staticmethod
    def _pump(stream: IO[str], sink: Callable[[str | None], None]) -> None:
        try:
            for line in stream:
                sink(line)
        finally:
            sink(None)

    def _err(self, line: str | None) -> None:
        with self._err_changed:
            if line is None:
                self._err_done = True
            else:
                self.err_lines.append(line)
            self._err_changed.notify_all()

    @property
    def stderr(self) -> str:
        with self._err_changed:
            return "".join(self.err_lines)

    def line(self, timeout_s: float) -> str | None:
        """The next stdout line; None at end of output. ProcTimeout past the deadline."""
        try:
            got = self._out.get(timeout=max(0.0, timeout_s))
        except queue.Empty:
            raise ProcTimeout(f"no output from {self.argv[:4]} in {timeout_s:.0f} s; "
                              f"stderr:\n{self.stderr[-3000:]}") from None
        if got is None:
            self._out.put(None)  # stays at the end for later calls
            return None
        self.out_lines.append(got)
        return got

    def lines_until(self, done: Callable[[str], bool], timeout_s: float) -> list[str]:
        """stdout lines up to and including the first for which `done` is true
        (or to the end of output), within `timeout_s` in all."""
        deadline = time.monotonic() + timeout_s
        got: list[str] = []
        while (line := self.line(deadline - time.monotonic())) is not None:
            got.append(line)
            if done(line):
                break
        return got

    def wait_stderr(self, match: str | Callable[[str], bool], timeout_s: float) -> str:
        """The first stderr line containing `match` (or for which it is true),
        waited for until `timeout_s`."""
        found = (lambda line: match in line) if isinstance(match, str) else match
        deadline = time.monotonic() + timeout_s
        seen = 0
        with self._err_changed:
            while True:
                for line in self.err_lines[seen:]:
                    if found(line):
                        return line
                seen = len(self.err_lines)
                left = deadline - time.monotonic()
                if left <= 0 or self._err_done:
                    raise ProcTimeout(f"{match!r} not on stderr within {timeout_s:.0f} s:\n"
                                      f"{''.join(self.err_lines)[-3000:]}")
                self._err_changed.wait(left)

    def stdout(self) -> str:
        """All of stdout, once the process has ended (after `stop`)."""
        assert self.popen.poll() is not None and not self._threads[0].is_alive()
        while (line := self._out.get_nowait()) is not None:
            self.out_lines.append(line)
        self._out.put(None)
        return "".join(self.out_lines)

    def stop(self, sig: int = signal.SIGTERM, grace_s: float = 30.0, *,
             signal_it: bool = True) -> int:
        """Signal it if it still runs, wait up to `grace_s`, else kill it; its exit
        code (negative: the signal that ended it). The pipes are read to their end."""
        if signal_it and self.popen.poll() is None:
            self.popen.send_signal(sig)
        try:
            code = self.popen.wait(timeout=grace_s)
        except subprocess.TimeoutExpired:
            self.killed = True
            self.popen.kill()
            code = self.popen.wait(timeout=30)
        for t in self._threads:
            t.join(timeout=10)
        return code

    def __enter__(self) -> Proc:
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        self.stop()


def stop_all(procs: Sequence[Proc | None], sig: int = signal.SIGTERM,
             grace_s: float = 30.0) -> list[int]:
    """Signal every process first, then wait for each (killing it after the
    grace time): their exit codes, for those that were started."""
    for p in procs:
        if p is not None and p.popen.poll() is None:
            p.popen.send_signal(sig)
    return [p.stop(sig, grace_s, signal_it=False) for p in procs if p is not None]


IN_USE = "Address already in use"


def free_udp_port() -> int:
    """A UDP port on 127.0.0.1 that was free a moment ago, for a child that
    must bind it itself: the caller retries when the child says `IN_USE`
    (see `bound_or_retry`). Where the test can hold the socket, it should."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def bound_or_retry(start: Callable[[int], Proc], procs: list[Proc], *, tries: int = 5,
                   timeout_s: float = 60.0) -> tuple[Proc, int, str]:
    """Start a child that binds a UDP port chosen here and prints a first line
    once it is up: (the child, its port, that line). A child that could not bind
    (another process took the port in between) is stopped and started again on
    another port. Every child started is appended to `procs`, for the caller's
    `finally`."""
    for _ in range(tries):
        port = free_udp_port()
        p = start(port)
        procs.append(p)
        first = p.line(timeout_s)
        if first is not None:
            return p, port, first
        p.stop()
        if IN_USE not in p.stderr:
            raise AssertionError(f"{p.argv[:4]} exited {p.popen.returncode}:\n{p.stderr}")
    raise AssertionError(f"no free UDP port in {tries} tries")


@contextlib.contextmanager
def udp_sink() -> Iterator[int]:
    """A UDP port on 127.0.0.1, bound here from the OS and held for the block:
    a destination for datagrams nobody needs (vehicles no bridge flies)."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        yield int(s.getsockname()[1])
