"""The process supervisor: each mission's worker runs as its own process in its own session,
with a wall-clock timeout (then its whole process group is killed: a *hang*); after it exits,
its group must be empty and its fake's UDP port held by nobody (else a *leak*, killed and
reaped). The soak process is a child subreaper, so nothing a worker leaves behind escapes it.
Process mechanics come from ``fake_autopilot.proc`` (shared with the fake's launcher).
"""

from __future__ import annotations

import contextlib
import json
import os
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from fake_autopilot import forkserver, proc

WORKER_BOOT = "import sys; from sitl_harness.soak.mission import main; sys.exit(main())"
"""``python -c WORKER_BOOT SOAK_PID RUN_DIR``: one mission (``soak.mission``); ``SOAK_PID`` 0
when it is forked (the fork server has set its death signal)."""
RESULT_PREFIX = "SOAK-RESULT "
"""The worker's one line of result on stdout: this prefix, then JSON."""


PRELOAD = (
    "sitl_harness.soak.mission",
    "sitl_harness.mission",
    "fake_autopilot.__main__",
    "numpy.ma",  # numpy's percentile imports it on first use: 20 ms a mission
    "concurrent.futures.thread",  # asyncio's default executor: 10 ms a mission
)
"""What the fork server imports once, so a mission process starts with it loaded (every module
a flight, its metrics and its outcome import, as listed by flying one after these)."""

PYTHON_HELPERS = (
    "multiprocessing.resource_tracker",
    "multiprocessing.forkserver",
    "fake_autopilot.forkserver",
)
"""Command lines of helper processes that live as long as their parent (Dask's resource
tracker, our fork server): a direct child running one of them is not a stray descendant."""


def _helper(pid: int) -> bool:
    """``pid`` runs a helper and was not forked by one."""

    def runs_helper(p: int | None) -> bool:
        return p is not None and any(h in proc.cmdline(p) for h in PYTHON_HELPERS)

    return runs_helper(pid) and not runs_helper(proc.parent_of(pid))


def proc_status() -> dict[str, int]:
    """This process's RSS and peak RSS (kB), threads, open fds and sockets (Linux /proc). The
    embedded cluster talks within the process (``inproc://``): its connections hold no socket."""
    out = {"rss_kb": 0, "hwm_kb": 0, "threads": 0, "fds": 0, "sockets": 0}
    with contextlib.suppress(OSError):
        for line in Path("/proc/self/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                out["rss_kb"] = int(line.split()[1])
            elif line.startswith("VmHWM:"):
                out["hwm_kb"] = int(line.split()[1])
            elif line.startswith("Threads:"):
                out["threads"] = int(line.split()[1])
    with contextlib.suppress(OSError):
        fds = os.listdir("/proc/self/fd")
        n = socks = 0
        for fd in fds:
            with contextlib.suppress(OSError):
                link = os.readlink(f"/proc/self/fd/{fd}")
                if link.startswith("socket:"):
                    socks += 1
            n += 1
        out["fds"] = n
        out["sockets"] = socks
    return out


@dataclass(frozen=True)
class Finished:
    """How a supervised process ended."""

    pid: int  # also its process group
    stdout: bytes
    stderr_tail: str  # its last lines of stderr
    returncode: int | None
    hung: bool  # killed at the wall timeout
    wall_s: float

    def result(self) -> dict[str, Any]:
        """The last ``SOAK-RESULT`` record printed, or ``{}``."""
        rec: dict[str, Any] = {}
        for line in self.stdout.decode(errors="replace").splitlines():
            if line.startswith(RESULT_PREFIX):
                with contextlib.suppress(ValueError):
                    got = json.loads(line[len(RESULT_PREFIX) :])
                    rec = got if isinstance(got, dict) else rec
        return rec


class Supervisor:
    """Runs processes isolated and checks what they leave behind (thread-safe)."""

    def __init__(self, fork: bool = True) -> None:
        """``fork``: a ``python -c`` program is forked from this process's fork server
        (``forkserver.shared(PRELOAD)``), which has imported the mission's modules already;
        else (and any other program) it is exec'd. Both give the same isolation."""
        self.fork = fork
        self._lock = threading.Lock()
        self._running: set[int] = set()
        self.subreaper = False

    def become_subreaper(self) -> bool:
        self.subreaper = proc.set_child_subreaper()
        return self.subreaper

    @property
    def running(self) -> int:
        with self._lock:
            return len(self._running)

    def run(self, argv: Sequence[str], stdin: bytes, timeout_s: float) -> Finished:
        """Start ``argv`` in a new session, feed it ``stdin``, wait (wall) up to ``timeout_s``;
        at the timeout its whole group is killed. ``OSError`` if it cannot start."""
        argv = list(argv)
        if self.fork and argv[:2] == [sys.executable, "-c"] and len(argv) > 2:
            return self._run_forked(argv[2], argv[3:], stdin, timeout_s)
        return self._run_exec(argv, stdin, timeout_s)

    def _run_forked(self, code: str, args: list[str], stdin: bytes, timeout_s: float) -> Finished:
        t0 = time.monotonic()
        with tempfile.TemporaryFile() as inp, tempfile.TemporaryFile() as out, \
                tempfile.TemporaryFile() as err:  # fmt: skip
            inp.write(stdin)
            inp.seek(0)
            fds = (inp.fileno(), out.fileno(), err.fileno())
            child = forkserver.shared(PRELOAD).start(code, args, fds, new_session=True)
            with self._lock:
                self._running.add(child.pid)
            hung = False
            try:
                child.wait(timeout_s)
            except subprocess.TimeoutExpired:
                hung = True
                proc.kill_group(child.pid)
                child.kill()  # in case it had not yet made its own session
                with contextlib.suppress(subprocess.TimeoutExpired):
                    child.wait(5.0)
            finally:
                with self._lock:
                    self._running.discard(child.pid)
            out.seek(0)
            stdout = out.read()
            err.seek(0)
            tail = err.read().decode(errors="replace").strip().splitlines()[-5:]
        wall = time.monotonic() - t0
        return Finished(child.pid, stdout, " | ".join(tail), child.returncode, hung, wall)

    def _run_exec(self, argv: list[str], stdin: bytes, timeout_s: float) -> Finished:
        t0 = time.monotonic()
        with tempfile.TemporaryFile() as err:
            child = subprocess.Popen(
                argv,
                stdin=subprocess.PIPE,
                stdout=subprocess.PIPE,
                stderr=err,
                start_new_session=True,
                env=dict(os.environ, PYTHONUNBUFFERED="1"),
                close_fds=True,
            )
            with self._lock:
                self._running.add(child.pid)
            hung = False
            try:
                stdout, _ = child.communicate(stdin, timeout=timeout_s)
            except subprocess.TimeoutExpired:
                proc.kill_group(child.pid)
                try:
                    stdout, _ = child.communicate(timeout=5)
                except subprocess.TimeoutExpired:  # something outside its group holds stdout
                    child.kill()
                    child.wait()
                    stdout = b""
                hung = True
            finally:
                with self._lock:
                    self._running.discard(child.pid)
            err.seek(0)
            tail = err.read().decode(errors="replace").strip().splitlines()[-5:]
        return Finished(
            child.pid, stdout, " | ".join(tail), child.returncode, hung, time.monotonic() - t0
        )

    def leaks(self, pgid: int, port: Any = None) -> list[str]:
        """What the finished process ``pgid`` left behind: processes in its group, a process
        still holding UDP ``port``; each killed and reaped. A port the kernel has since given to
        a process of another running group (another worker's fake) is not a leak."""
        leaks = []
        survivors = [m for m in proc.group_members(pgid) if m.state != "Z"]
        if survivors:
            leaks.append(f"processes left running: {[(m.pid, m.cmdline[:60]) for m in survivors]}")
        proc.kill_group(pgid)
        proc.reap_group(pgid)
        if isinstance(port, int) and not isinstance(port, bool):
            holders: list[int] = []
            for _ in range(2):  # a socket closes with its process: give the kernel a moment
                with self._lock:
                    others = set(self._running)
                holders = [p for p in proc.udp_port_owners(port) if proc.pgid_of(p) not in others]
                if not holders:
                    break
                time.sleep(0.2)
            if holders:
                leaks.append(f"UDP port {port} still bound by {holders}")
                for pid in holders:
                    proc.kill(pid)
                    proc.reap(pid)
        return leaks

    def kill_all(self) -> None:
        """SIGKILL every running process group (an interrupted soak)."""
        with self._lock:
            pids = list(self._running)
        for pid in pids:
            proc.kill_group(pid)

    def reap_orphans(self) -> None:
        if self.subreaper:
            proc.reap_orphans()

    def wait_descendants_gone(self, timeout_s: float = 5.0) -> list[int]:
        """Wait (wall) until this process has no live descendant (processes that die on
        their own, e.g. by a death signal), reaping them; the pids still alive after that.
        Helper processes that live as long as their parent (``PYTHON_HELPERS``) are not
        waited for; what a fork server forked (its command line is the server's) is."""
        end = time.monotonic() + timeout_s
        while True:
            self.reap_orphans()
            left = [pid for pid in proc.descendants(os.getpid()) if not _helper(pid)]
            if not left or time.monotonic() > end:
                return left
            time.sleep(0.05)


def fly_attempt(sup: Supervisor, payload: dict[str, Any], timeout_s: float) -> dict[str, Any]:
    """One attempt of one run: its mission task in a worker process (``WORKER_BOOT``) in
    ``payload["run_dir"]``, under ``sup``; the record (a *hang* past ``timeout_s``, a *crash*
    without a result, a *leak* fails it) with ``worker_wall_s``."""
    parent = 0 if sup.fork else os.getpid()  # forked: the server set its death signal
    argv = [sys.executable, "-c", WORKER_BOOT, str(parent), str(payload["run_dir"])]
    try:
        fin = sup.run(argv, json.dumps(payload).encode(), timeout_s)
    except OSError as e:
        return {"status": "crash", "reasons": [f"cannot start: {e}"], "worker_wall_s": 0.0}
    rec = fin.result()
    if fin.hung:
        rec = {**rec, "status": "hang"}
        rec["reasons"] = [f"no result within the {timeout_s:g} s wall timeout"]
    elif not rec:
        why = f"worker exited {fin.returncode} without a result: {fin.stderr_tail[-300:]}"
        rec = {"status": "crash", "reasons": [why]}
    leaks = sup.leaks(fin.pid, rec.get("fake_port"))
    if leaks and not fin.hung:
        rec["leaks"] = leaks
        rec["reasons"] = [*rec.get("reasons", []), *(f"leak: {x}" for x in leaks)]
        if rec.get("status") == "pass":
            rec["status"] = "fail"
    rec["worker_wall_s"] = round(fin.wall_s, 3)
    return rec


def fly_retrying_starved(
    attempt: Callable[[], dict[str, Any]], retries: int, stopped: Callable[[], bool]
) -> dict[str, Any]:
    """``attempt()``, again while it was lost to harness starvation (the setpoints stopped
    with no link fault: the machine, not the system under test), up to ``retries`` times; the
    last record says so (``starvation_retries``, ``first_attempt``)."""
    rec = attempt()
    tries = 0
    first = None
    while (
        rec.get("status") == "fail"
        and (rec.get("metrics") or {}).get("setpoint_starvation")
        and not (rec.get("metrics") or {}).get("starved_in_lockstep")  # a bug: never re-flown
        and tries < retries
        and not stopped()
    ):
        tries += 1
        keys = ("reasons", "outcome", "achieved_speed", "records")
        first = first or {k: rec.get(k) for k in keys}
        rec = attempt()
    if tries:
        rec["starvation_retries"] = tries
        rec["first_attempt"] = first
    return rec
