"""A fork server: ``python -c CODE ARGS...`` programs forked from one long-lived process that
has already imported what they need, instead of each starting an interpreter and importing
MAVSDK, numpy and the harness again (about 0.5 s of CPU per mission on this machine).

The server is a child of this process, exec'd fresh (single-threaded: forking it is safe, as
forking a Dask worker with its threads would not be). It reads one JSON request per line on
its stdin and forks; the child starts a session of its own (so its pid is its process group,
as ``Popen(start_new_session=True)`` gives), dies with the server (``PR_SET_PDEATHSIG``),
takes its stdin from the request and writes stdout and stderr to the files named in it, runs
``CODE`` as ``python -c`` would (``sys.argv = ["-c", *ARGS]``) and exits with its status. The
server reaps it and answers ``{"id", "exit"}``. The server dies with the thread that started
it, which is a daemon thread of this module living as long as this process, and exits when
its stdin closes. One server per process (``shared``); a dead one is started again.
"""

from __future__ import annotations

import contextlib
import itertools
import json
import os
import signal
import subprocess
import sys
import threading
from dataclasses import dataclass, field
from typing import Any

SERVE = "import sys; from sitl_harness.soak.forkserver import serve; serve(sys.argv[1:])"
"""``python -c SERVE MODULE...``: the server, with the modules it imports before serving."""


def serve(preload: list[str]) -> None:
    """The server's main loop (in its own process): see the module."""
    import importlib
    import selectors

    from fake_autopilot import proc

    for name in preload:
        importlib.import_module(name)
    me = os.getpid()
    requests = os.fdopen(os.dup(0), "rb", buffering=0)
    replies = os.fdopen(os.dup(1), "w", buffering=1)
    devnull = os.open(os.devnull, os.O_RDWR)
    for fd in (0, 1):
        os.dup2(devnull, fd)  # a child's stray output never reaches the reply pipe
    wake_r, wake_w = os.pipe()
    os.set_blocking(wake_w, False)
    signal.set_wakeup_fd(wake_w)
    signal.signal(signal.SIGCHLD, lambda *_: None)  # wakes the select through wake_w
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # the soak's ^C is for the soak
    ids: dict[int, str] = {}
    sel = selectors.DefaultSelector()
    sel.register(requests, selectors.EVENT_READ)
    sel.register(wake_r, selectors.EVENT_READ)
    buf = b""
    while True:
        for key, _ in sel.select():
            if key.fileobj is wake_r:
                with contextlib.suppress(BlockingIOError):
                    os.read(wake_r, 512)
                continue
            chunk = requests.read(65536)
            if not chunk:  # our parent closed the pipe (or died): children die with us
                os._exit(0)
            buf += chunk
            while b"\n" in buf:
                line, buf = buf.split(b"\n", 1)
                req = json.loads(line)
                pid = os.fork()
                if pid == 0:
                    _child(req, me, (sel, requests, replies, wake_r, wake_w, devnull), proc)
                ids[pid] = req["id"]
                replies.write(json.dumps({"id": req["id"], "pid": pid}) + "\n")
        while ids:
            try:
                pid, status = os.waitpid(-1, os.WNOHANG)
            except ChildProcessError:
                break
            if pid == 0:
                break
            rid = ids.pop(pid, None)
            if rid is not None:
                code = os.waitstatus_to_exitcode(status)
                replies.write(json.dumps({"id": rid, "exit": code}) + "\n")


def _child(req: dict[str, Any], server: int, server_fds: tuple, proc: Any) -> None:
    """In the forked child: become the program of ``req`` and never return."""
    code = 1
    try:
        os.setsid()
        signal.set_wakeup_fd(-1)
        signal.signal(signal.SIGCHLD, signal.SIG_DFL)
        signal.signal(signal.SIGINT, signal.default_int_handler)
        proc.die_with_parent(signal.SIGKILL, parent_pid=server)
        for f in server_fds:
            with contextlib.suppress(OSError, AttributeError):
                f.close() if hasattr(f, "close") else os.close(f)
        out = os.open(req["stdout"], os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
        err = os.open(req["stderr"], os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
        os.dup2(out, 1)
        os.dup2(err, 2)
        os.close(out)
        os.close(err)
        import io

        sys.stdin = io.TextIOWrapper(io.BytesIO(req["stdin"].encode("latin-1")), "utf-8")
        sys.stdout = open(1, "w", buffering=1, closefd=False)  # noqa: SIM115 - lives until _exit
        sys.stderr = open(2, "w", buffering=1, closefd=False)  # noqa: SIM115
        sys.argv = ["-c", *req["args"]]
        _retitle([sys.executable, "-c", req["code"], *req["args"]])
        try:
            exec(compile(req["code"], "<string>", "exec"), {"__name__": "__main__"})
            code = 0
        except SystemExit as e:
            code = e.code if isinstance(e.code, int) else (0 if e.code is None else 1)
            if e.code is not None and not isinstance(e.code, int):
                print(e.code, file=sys.stderr)
        except BaseException:
            import traceback

            traceback.print_exc()
            code = 1
    finally:
        with contextlib.suppress(Exception):
            sys.stdout.flush()
            sys.stderr.flush()
        os._exit(code & 0xFF)


def _retitle(argv: list[str]) -> None:
    """Show ``argv`` as this process's command line (``ps``, ``/proc/PID/cmdline``), as an
    exec'd program would, rather than the server's."""
    with contextlib.suppress(ImportError):
        from setproctitle import setproctitle

        setproctitle(" ".join(argv))


@dataclass
class Forked:
    """A program the server forked: its pid (and process group) once started, its exit code
    (negative: the signal that killed it) once reaped."""

    pid: int = 0
    returncode: int | None = None
    started: threading.Event = field(default_factory=threading.Event)
    done: threading.Event = field(default_factory=threading.Event)

    def wait(self, timeout_s: float | None) -> bool:
        """Wait (wall) until it has exited; whether it has."""
        return self.done.wait(timeout_s)


class ForkServer:
    """This process's fork server (see the module); thread-safe."""

    def __init__(self, preload: tuple[str, ...]) -> None:
        self.preload = preload
        self._lock = threading.Lock()
        self._proc: subprocess.Popen | None = None
        self._pending: dict[str, Forked] = {}
        self._ids = itertools.count()
        self._ready = threading.Event()

    def start(self, code: str, args: list[str], stdin: bytes, stdout: str, stderr: str) -> Forked:
        """Fork ``python -c code *args`` with ``stdin``, its output to the files ``stdout`` and
        ``stderr``; ``OSError`` if the server cannot be started or has died."""
        with self._lock:
            server = self._server()
            rid = str(next(self._ids))
            child = self._pending[rid] = Forked()
            req = {"id": rid, "code": code, "args": args, "stdin": stdin.decode("latin-1"),
                   "stdout": stdout, "stderr": stderr}  # fmt: skip
            try:
                assert server.stdin is not None
                server.stdin.write((json.dumps(req) + "\n").encode())
                server.stdin.flush()
            except (OSError, ValueError) as e:
                self._pending.pop(rid, None)
                raise OSError(f"fork server gone: {e}") from None
        if not child.started.wait(30.0):
            raise OSError("fork server did not answer within 30 s")
        if child.pid <= 0:
            raise OSError("fork server died before starting the program")
        return child

    def _server(self) -> subprocess.Popen:
        if self._proc is not None and self._proc.poll() is None:
            return self._proc
        self._ready.clear()
        threading.Thread(target=self._keep, name="forkserver", daemon=True).start()
        if not self._ready.wait(30.0) or self._proc is None:
            raise OSError("cannot start the fork server")
        return self._proc

    def _keep(self) -> None:
        """The server's thread: starts it (its death signal is tied to this thread, which lives
        as long as the process) and reads its answers until it exits."""
        from fake_autopilot import proc

        try:
            p = subprocess.Popen(
                [sys.executable, "-c", SERVE, *self.preload],
                stdin=subprocess.PIPE,
                stdout=subprocess.PIPE,
                preexec_fn=proc.die_with_parent,  # SIGTERM when this process exits
                close_fds=True,
            )
        except OSError:
            self._ready.set()
            return
        self._proc = p
        self._ready.set()
        assert p.stdout is not None
        for line in p.stdout:
            with contextlib.suppress(ValueError, KeyError):
                msg = json.loads(line)
                child = self._pending.get(msg["id"])
                if child is None:
                    continue
                if "pid" in msg:
                    child.pid = int(msg["pid"])
                    child.started.set()
                elif "exit" in msg:
                    child.returncode = int(msg["exit"])
                    self._pending.pop(msg["id"], None)
                    child.done.set()
        p.wait()
        with self._lock:  # the server died: nothing it started will be reported
            for child in self._pending.values():
                child.started.set()
                child.done.set()
            self._pending.clear()


_shared: dict[tuple[str, ...], ForkServer] = {}
_shared_lock = threading.Lock()


def shared(preload: tuple[str, ...]) -> ForkServer:
    """This process's one fork server for ``preload`` (started on first use)."""
    with _shared_lock:
        if preload not in _shared:
            _shared[preload] = ForkServer(preload)
        return _shared[preload]
