"""What a test leaves behind: its processes and their inet sockets, from /proc.

The README and docs/closed-loop.md promise that an end-to-end run leaves no
process or port behind. `Leftovers` checks it on Linux without psutil:

- every process the test starts carries a marker in its environment
  (`MARK_VAR`, a fresh value per test, set before anything starts;
  subprocesses and multiprocessing's spawned children inherit it, and keep it
  after their parent is gone), and descendants of this process are found by
  parent pid as well;
- a socket is a `socket:[inode]` link under /proc/<pid>/fd; its protocol,
  local address and state come from /proc/<pid>/net/{tcp,tcp6,udp,udp6}
  (read per network namespace, so bridges run in namespaces of their own are
  seen too);
- before the test the inet sockets and descendants of this process are
  recorded; afterwards any other marked or descendant process still alive
  (multiprocessing's resource tracker aside, which lives as long as this
  interpreter), and any inet socket
  (bound UDP, TCP in any state but TIME_WAIT, which no process owns) of this
  process or of such a process that was not there before, is a leftover.
  Sockets close when their process exits, which may take a moment after a
  kill, so a process still alive is waited for (a bounded time) first.
"""

from __future__ import annotations

import contextlib
import ipaddress
import os
import select
import time
import uuid
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path

MARK_VAR = "UAV_REPLAN_TEST_MARK"
PROC = Path("/proc")
# multiprocessing's resource tracker: one per interpreter, started by the first
# spawned child and alive until the interpreter exits; it holds no socket
INFRASTRUCTURE = ("from multiprocessing.resource_tracker import main",)
TCP_STATES = {
    "01": "ESTABLISHED", "02": "SYN_SENT", "03": "SYN_RECV", "04": "FIN_WAIT1",
    "05": "FIN_WAIT2", "06": "TIME_WAIT", "07": "CLOSE", "08": "CLOSE_WAIT",
    "09": "LAST_ACK", "0A": "LISTEN", "0B": "CLOSING",
}


def supported() -> bool:
    return (PROC / "self" / "net" / "tcp").is_file() and (PROC / "self" / "fd").is_dir()


@dataclass(frozen=True)
class InetSocket:
    inode: int
    proto: str  # tcp, tcp6, udp, udp6
    local: str  # address:port
    state: str  # TCP state name; UDP: "bound" (07 in the table, "unconnected")
    pid: int
    cmdline: str

    def __str__(self) -> str:
        return f"{self.proto} {self.local} {self.state} (pid {self.pid}: {self.cmdline})"


def _address(hexaddr: str) -> str:
    """/proc/net's `0100007F:1F90` (IPv4, or 32 hex digits of IPv6) as address:port."""
    host, port = hexaddr.split(":")
    raw = bytes.fromhex(host)
    if len(raw) == 4:
        addr = ".".join(str(b) for b in raw[::-1])
    else:  # four 32-bit words, each in host (little-endian) order
        flat = b"".join(raw[i : i + 4][::-1] for i in range(0, 16, 4))
        addr = f"[{ipaddress.IPv6Address(flat)}]"
    return f"{addr}:{int(port, 16)}"


def _read(path: Path) -> str:
    try:
        return path.read_text()
    except OSError:  # the process is gone, or not ours to read
        return ""


def _cmdline(pid: int) -> str:
    try:
        raw = (PROC / str(pid) / "cmdline").read_bytes()
    except OSError:
        return "?"
    return raw.replace(b"\0", b" ").decode(errors="replace").strip()[:160]


def _ppid(pid: int) -> int | None:
    stat = _read(PROC / str(pid) / "stat")
    if not stat:
        return None
    # pid (comm) state ppid ...: comm may hold spaces and parentheses
    fields = stat[stat.rfind(")") + 2 :].split()
    if len(fields) < 2 or fields[0] == "Z":  # a zombie holds no socket and is reaped soon
        return None
    return int(fields[1])


def _marked(pid: int, mark: str) -> bool:
    try:
        env = (PROC / str(pid) / "environ").read_bytes()
    except OSError:
        return False
    return f"{MARK_VAR}={mark}".encode() in env.split(b"\0")


def started_processes(mark: str) -> set[int]:
    """Live processes other than this one that the test started: marked, or
    descendants of this process (zombies left out)."""
    me = os.getpid()
    parents: dict[int, int] = {}
    for d in PROC.iterdir():
        if d.name.isdigit() and int(d.name) != me:
            ppid = _ppid(int(d.name))
            if ppid is not None:
                parents[int(d.name)] = ppid
    found = {p for p in parents if _marked(p, mark)}
    for pid in parents:
        chain, p = [], pid
        while p in parents and p not in found and p not in chain:
            chain.append(p)
            p = parents[p]
        if p == me or p in found:
            found.update(chain)
    return found


def _inodes(pid: int) -> set[int]:
    fd = PROC / str(pid) / "fd"
    out: set[int] = set()
    try:
        entries = list(fd.iterdir())
    except OSError:
        return out
    for e in entries:
        try:
            target = os.readlink(e)
        except OSError:
            continue
        if target.startswith("socket:["):
            out.add(int(target[8:-1]))
    return out


def inet_sockets(pids: Iterable[int]) -> list[InetSocket]:
    """The inet sockets these processes hold, TIME_WAIT aside."""
    owned: dict[int, int] = {}
    by_netns: dict[str, int] = {}  # one pid per network namespace to read its tables
    for pid in pids:
        for inode in _inodes(pid):
            owned.setdefault(inode, pid)
        try:
            by_netns.setdefault(os.readlink(PROC / str(pid) / "ns" / "net"), pid)
        except OSError:
            continue
    found: list[InetSocket] = []
    for reader in by_netns.values():
        for proto in ("tcp", "tcp6", "udp", "udp6"):
            for line in _read(PROC / str(reader) / "net" / proto).splitlines()[1:]:
                f = line.split()
                if len(f) < 10:
                    continue
                inode = int(f[9])
                if inode not in owned:
                    continue
                state = TCP_STATES.get(f[3], f[3]) if proto.startswith("tcp") else "bound"
                pid = owned[inode]
                found.append(InetSocket(inode, proto, _address(f[1]), state, pid, _cmdline(pid)))
    return found


class Leftovers:
    """Set `MARK_VAR` and record this process's sockets; `check()` afterwards."""

    def __init__(self) -> None:
        self.mark = uuid.uuid4().hex
        self.before = {s.inode for s in inet_sockets([os.getpid()])}
        self.procs_before = started_processes(self.mark)  # descendants from earlier tests

    def find(self) -> tuple[set[int], list[InetSocket]]:
        procs = {
            p for p in started_processes(self.mark) - self.procs_before
            if not any(k in _cmdline(p) for k in INFRASTRUCTURE)
        }
        socks = [
            s for s in inet_sockets([os.getpid(), *procs]) if s.inode not in self.before
        ]
        return procs, socks

    def check(self, timeout_s: float = 10.0) -> str | None:
        """None once nothing is left; else what is. A process still alive is
        waited for (it may be on its way out after a kill) until `timeout_s`."""
        procs, socks = self.find()
        if procs:
            wait_for_exit(procs, timeout_s)
            procs, socks = self.find()
        if not procs and not socks:
            return None
        lines = [f"process {p}: {_cmdline(p)}" for p in sorted(procs)]
        lines += [f"socket {s}" for s in socks]
        return "left behind:\n  " + "\n  ".join(lines)


def wait_for_exit(pids: Iterable[int], timeout_s: float) -> None:
    """Until every one of these processes has exited, or `timeout_s` (pidfds:
    readable once the process is gone; no polling)."""
    fds: list[int] = []
    try:
        for pid in pids:
            with contextlib.suppress(OSError):  # gone already
                fds.append(os.pidfd_open(pid))
        deadline = time.monotonic() + timeout_s
        while fds and (left := deadline - time.monotonic()) > 0:
            ready, _, _ = select.select(fds, [], [], left)
            for fd in ready:
                fds.remove(fd)
                os.close(fd)
    finally:
        for fd in fds:
            os.close(fd)
