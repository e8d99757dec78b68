"""Process utilities (Linux): die with the parent, child subreaper, process-group members, who
owns a UDP port, killing and reaping a group.

Shared by the fake autopilot's launcher and the soak's process supervisor (the fake never
imports the harness, so this module lives here). Everything degrades to a no-op or an empty
answer where ``prctl`` or ``/proc`` is missing.
"""

from __future__ import annotations

import contextlib
import ctypes
import os
import signal
import time
from dataclasses import dataclass
from pathlib import Path

PR_SET_PDEATHSIG = 1
PR_SET_CHILD_SUBREAPER = 36


def _prctl(option: int, arg: int) -> bool:
    with contextlib.suppress(Exception):
        libc = ctypes.CDLL("libc.so.6", use_errno=True)
        return libc.prctl(option, arg, 0, 0, 0) == 0
    return False


def die_with_parent(sig: int = signal.SIGTERM, parent_pid: int | None = None) -> bool:
    """Have the kernel send ``sig`` to this process when its parent (the thread that started
    it) exits, also by SIGKILL. With ``parent_pid``: if that parent is already gone (it died
    before this call), send ``sig`` now. Safe in a ``preexec_fn``. Returns whether it is set."""
    ok = _prctl(PR_SET_PDEATHSIG, int(sig))
    if parent_pid is not None and os.getppid() != parent_pid:
        os.kill(os.getpid(), sig)
    return ok


def set_child_subreaper() -> bool:
    """Orphans of our descendants are re-parented to us, not to init."""
    return _prctl(PR_SET_CHILD_SUBREAPER, 1)


@dataclass(frozen=True)
class Member:
    """A live (or zombie) process: pid, state letter, command line (truncated)."""

    pid: int
    state: str
    cmdline: str


def _stat_fields(pid: int | str) -> list[str] | None:
    """Fields of ``/proc/PID/stat`` after the command name: state, ppid, pgrp, ..."""
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return None
    return stat[stat.rfind(")") + 2 :].split()


def _cmdline(pid: int | str) -> str:
    with contextlib.suppress(OSError):
        raw = Path(f"/proc/{pid}/cmdline").read_bytes()
        return raw.replace(b"\0", b" ").decode(errors="replace").strip()[:200]
    return ""


def processes() -> list[int]:
    """Every pid in ``/proc``."""
    with contextlib.suppress(OSError):
        return [int(d) for d in os.listdir("/proc") if d.isdigit()]
    return []


def parent_of(pid: int) -> int | None:
    """The parent pid of ``pid``, ``None`` if it is gone."""
    f = _stat_fields(pid)
    return int(f[1]) if f and len(f) > 1 else None


def pgid_of(pid: int) -> int | None:
    f = _stat_fields(pid)
    return int(f[2]) if f and len(f) > 2 else None


def group_members(pgid: int) -> list[Member]:
    """Processes in process group ``pgid`` (zombies with state ``Z`` and no command line)."""
    found = []
    for pid in processes():
        f = _stat_fields(pid)
        if f and len(f) > 2 and int(f[2]) == pgid:
            found.append(Member(pid, f[0], "" if f[0] == "Z" else _cmdline(pid)))
    return found


def _udp_inodes(port: int) -> set[str]:
    """Socket inodes bound to local UDP ``port`` (IPv4 and IPv6)."""
    hexport = f":{port:04X}"
    inodes = set()
    for table in ("/proc/net/udp", "/proc/net/udp6"):
        with contextlib.suppress(OSError):
            for line in Path(table).read_text().splitlines()[1:]:
                cols = line.split()
                if len(cols) > 9 and cols[1].endswith(hexport):
                    inodes.add(cols[9])
    return inodes


def udp_port_bound(port: int) -> bool:
    return bool(_udp_inodes(port))


def udp_port_owners(port: int) -> list[int]:
    """Pids of the processes holding a socket bound to local UDP ``port``. The kernel may give
    the same ephemeral port to another process as soon as it is free, so a bound port alone
    says nothing about who holds it."""
    wanted = {f"socket:[{i}]" for i in _udp_inodes(port)}
    owners: list[int] = []
    if not wanted:
        return owners
    for pid in processes():
        with contextlib.suppress(OSError):
            for fd in os.listdir(f"/proc/{pid}/fd"):
                with contextlib.suppress(OSError):
                    if os.readlink(f"/proc/{pid}/fd/{fd}") in wanted:
                        owners.append(pid)
                        break
    return owners


def kill_group(pgid: int, sig: int = signal.SIGKILL) -> None:
    with contextlib.suppress(ProcessLookupError, PermissionError):
        os.killpg(pgid, sig)


def kill(pid: int, sig: int = signal.SIGKILL) -> None:
    with contextlib.suppress(ProcessLookupError, PermissionError):
        os.kill(pid, sig)


def reap(pid: int) -> None:
    """Collect ``pid`` if it is our (adopted) child and has exited."""
    with contextlib.suppress(ChildProcessError, OSError):
        os.waitpid(pid, os.WNOHANG)


def reap_group(pgid: int, wait_s: float = 2.0) -> None:
    """After a SIGKILL to the group: wait until every member is gone, reaping the ones that
    came back to us (as their subreaper)."""
    end = time.monotonic() + wait_s
    while True:
        members = group_members(pgid)
        for m in members:
            reap(m.pid)
        if not members or time.monotonic() > end:
            return
        time.sleep(0.02)


def reap_orphans() -> None:
    """Reap whatever exited child is left (a subreaper's adopted orphans), without blocking."""
    while True:
        try:
            pid, _ = os.waitpid(-1, os.WNOHANG)
        except ChildProcessError:
            return
        if pid == 0:
            return


def alive(pid: int) -> bool:
    """Running (not a zombie, not gone)."""
    f = _stat_fields(pid)
    return bool(f and f[0] != "Z")


def cpu_seconds(pid: int | None, reaped_children: bool = False) -> float:
    """CPU seconds (user + system) of ``pid`` itself, or of the children it has reaped; 0 if
    it is gone (or None)."""
    f = _stat_fields(pid) if pid is not None else None
    if not f:
        return 0.0
    i = 13 if reaped_children else 11  # cutime, cstime / utime, stime
    return (int(f[i]) + int(f[i + 1])) / os.sysconf("SC_CLK_TCK")


def cmdline(pid: int | str) -> str:
    """The command line of ``pid`` (arguments joined by spaces; "" if it is gone)."""
    return _cmdline(pid)


def descendants(root: int) -> list[int]:
    """Live (not zombie) descendants of ``root``."""
    parent: dict[int, int] = {}
    for pid in processes():
        f = _stat_fields(pid)
        if f and len(f) > 1 and f[0] != "Z":
            parent[pid] = int(f[1])
    found: set[int] = set()
    frontier = {root}
    while frontier:
        frontier = {p for p, pp in parent.items() if pp in frontier and p not in found}
        found |= frontier
    return sorted(found)


class Signals:
    """``terminate`` and ``kill`` for a Popen-like handle of a forked child (``forkserver``,
    ``standby``): through its own ``send_signal``, which knows whether it has exited."""

    def send_signal(self, sig: int) -> None:
        raise NotImplementedError

    def terminate(self) -> None:
        self.send_signal(signal.SIGTERM)

    def kill(self) -> None:
        self.send_signal(signal.SIGKILL)
