"""A fork server: ``python -c CODE ARGS...`` programs forked from one long-lived process that
has already imported what they need, instead of each starting an interpreter and importing
it again (a fake autopilot ~0.2-0.3 s of CPU, a soak mission with MAVSDK ~0.5 s).

The server is a child of this process, exec'd fresh: single-threaded, so forking it is safe
(forking this process, with MAVSDK's or Dask's threads, would not be). Requests come on a
``SOCK_SEQPACKET`` socket pair with the program's stdin, stdout and stderr as file
descriptors (``SCM_RIGHTS``); the server forks, answers ``{"id", "pid"}``, and once it has
reaped the child ``{"id", "exit"}``. The child takes those descriptors as 0, 1 and 2, and the
caller's working directory and environment at the time of the request; it starts a session
of its own if asked (its pid is then its process group, as with
``Popen(start_new_session=True)``), dies with the server (``PR_SET_PDEATHSIG``, the signal
asked for), shows ``python -c CODE ARGS`` (or the title given) as its command line
(setproctitle) and runs ``CODE`` as ``python -c`` would. The server dies with the thread
that started it, a daemon thread of this module living as long as this process, and exits
when the socket closes. One server per process and preload (``shared``); a dead one is
started again.
"""

from __future__ import annotations

import contextlib
import itertools
import json
import os
import signal
import socket
import subprocess
import sys
import threading
from collections.abc import Callable, Sequence
from typing import Any, NoReturn

from . import proc

SERVE = (
    "import sys; from fake_autopilot.forkserver import serve; serve(int(sys.argv[1]), sys.argv[2:])"
)
"""``python -c SERVE FD MODULE...``: the server on socket ``FD``, importing the modules first."""

_MAX_REQUEST = 1 << 20


def serve(fd: int, preload: list[str]) -> None:
    """The server's main loop (in its own process): see the module."""
    import importlib
    import selectors

    for name in preload:
        importlib.import_module(name)
    me = os.getpid()
    sock = socket.socket(fileno=fd)
    devnull = os.open(os.devnull, os.O_RDWR)
    for std in (0, 1):
        os.dup2(devnull, std)  # nothing of ours reads or writes the caller's stdio
    os.close(devnull)
    wake_r, wake_w = os.pipe()
    os.set_blocking(wake_w, False)
    signal.set_wakeup_fd(wake_w)
    signal.signal(signal.SIGCHLD, lambda *_: None)  # wakes the select through wake_w
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # a ^C is for the caller's programs
    ids: dict[int, str] = {}
    sel = selectors.DefaultSelector()
    sel.register(sock, selectors.EVENT_READ)
    sel.register(wake_r, selectors.EVENT_READ)
    while True:
        for key, _ in sel.select():
            if key.fileobj is wake_r:
                with contextlib.suppress(BlockingIOError):
                    os.read(wake_r, 512)
                continue
            msg, fds, _, _ = socket.recv_fds(sock, _MAX_REQUEST, 3)
            if not msg:  # the caller closed the socket (or died): our children die with us
                os._exit(0)
            req = json.loads(msg)
            pid = os.fork()
            if pid == 0:
                _child(req, fds, me, (sel, sock, wake_r, wake_w))
            for f in fds:
                os.close(f)
            ids[pid] = req["id"]
            sock.send(json.dumps({"id": req["id"], "pid": pid}).encode())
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
                sock.send(json.dumps({"id": rid, "exit": code}).encode())


def _child(req: dict[str, Any], fds: list[int], server: int, own: tuple) -> NoReturn:
    """In the forked child: become the program of ``req`` and never return."""
    try:
        if req.get("new_session"):
            os.setsid()
        signal.set_wakeup_fd(-1)
        signal.signal(signal.SIGCHLD, signal.SIG_DFL)
        signal.signal(signal.SIGINT, signal.default_int_handler)
        proc.die_with_parent(int(req.get("death_signal", signal.SIGKILL)), parent_pid=server)
        for f in own:
            with contextlib.suppress(OSError):
                f.close() if hasattr(f, "close") else os.close(f)
    except BaseException:
        os._exit(1)
    sys.argv = ["-c", *req["args"]]

    def run() -> None:
        os.chdir(req["cwd"])  # the caller's, now, as a Popen child has (after the title:
        os.environ.clear()  # setproctitle takes its room from the original environment)
        os.environ.update(req["env"])
        exec(compile(req["code"], "<string>", "exec"), {"__name__": "__main__"})

    become(fds, req.get("title") or [sys.executable, "-c", req["code"], *req["args"]], run)


def become(fds: Sequence[int], title: list[str], run: Callable[[], int | None]) -> NoReturn:
    """In a forked child, be a program: ``fds`` as stdin, stdout and stderr (each closed after),
    ``title`` as the command line ps shows, then ``run()``; exit with its status as
    ``python`` would (a ``SystemExit``'s code, 1 and a traceback for an exception), never
    returning (``os._exit``: nothing of the parent's is flushed or finalised twice)."""
    code = 1
    try:
        for std, f in enumerate(fds):
            os.dup2(f, std)
            os.close(f)
        sys.stdin = open(0, closefd=False)  # noqa: SIM115 - lives until _exit
        sys.stdout = open(1, "w", buffering=1, closefd=False)  # noqa: SIM115
        sys.stderr = open(2, "w", buffering=1, closefd=False)  # noqa: SIM115
        _retitle(title)
        try:
            got = run()
            code = got if isinstance(got, int) else 0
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


class Forked(proc.Signals):
    """A program the server forked, with what ``subprocess.Popen`` offers for it: ``pid``
    (also its process group with ``new_session``), ``returncode`` once the server reaped it
    (negative: the signal that killed it; if the server died first, minus the death signal
    the kernel then sent it), ``poll``, ``wait``, ``send_signal``, ``terminate``, ``kill``."""

    def __init__(self, death_signal: int = signal.SIGKILL) -> None:
        self.death_signal = death_signal
        self.pid = 0
        self.returncode: int | None = None
        self.stdout = None  # as Popen without pipes: the caller owns the descriptors
        self.started = threading.Event()
        self.done = threading.Event()

    def poll(self) -> int | None:
        return self.returncode

    def wait(self, timeout: float | None = None) -> int:
        """Wait (wall) until it has exited; ``subprocess.TimeoutExpired`` after ``timeout``."""
        if not self.done.wait(timeout):
            raise subprocess.TimeoutExpired(f"pid {self.pid}", timeout or 0.0)
        assert self.returncode is not None  # set before done, also when the server died
        return self.returncode

    def send_signal(self, sig: int) -> None:
        if self.pid > 0 and not self.done.is_set():
            with contextlib.suppress(ProcessLookupError):
                os.kill(self.pid, sig)


class ForkServer:
    """This process's fork server for one preload (see the module); thread-safe."""

    def __init__(self, preload: tuple[str, ...]) -> None:
        self.preload = preload
        self._lock = threading.Lock()
        self._proc: subprocess.Popen | None = None
        self._sock: socket.socket | None = None
        self._pending: dict[str, Forked] = {}
        self._ids = itertools.count()
        self._ready = threading.Event()

    @property
    def pid(self) -> int | None:
        """The server's pid, if it is running."""
        p = self._proc
        return p.pid if p is not None and p.poll() is None else None

    def start(
        self,
        code: str,
        args: list[str],
        fds: tuple[int, int, int],
        new_session: bool = False,
        death_signal: int = signal.SIGKILL,
        title: list[str] | None = None,
    ) -> Forked:
        """Fork ``python -c code *args`` with ``fds`` as its stdin, stdout and stderr (this
        process keeps its own copies), shown in ps as ``title`` (default: that command line).
        ``OSError`` if the server cannot be started or died."""
        with self._lock:
            sock = self._server()
            rid = str(next(self._ids))
            child = self._pending[rid] = Forked(death_signal)
            req = {"id": rid, "code": code, "args": args, "new_session": new_session,
                   "death_signal": int(death_signal), "title": title,
                   "cwd": os.getcwd(), "env": dict(os.environ)}  # fmt: skip
            try:
                socket.send_fds(sock, [json.dumps(req).encode()], list(fds))
            except OSError as e:
                self._pending.pop(rid, None)
                raise OSError(f"fork server gone: {e}") from None
        if not child.started.wait(30.0):
            raise OSError("fork server did not answer within 30 s")
        if child.pid <= 0:
            raise OSError("fork server died before starting the program")
        return child

    def _server(self) -> socket.socket:
        if self._proc is not None and self._proc.poll() is None and self._sock is not None:
            return self._sock
        self._ready.clear()
        threading.Thread(target=self._keep, name="forkserver", daemon=True).start()
        if not self._ready.wait(30.0) or self._sock is None:
            raise OSError("cannot start the fork server")
        return self._sock

    def _keep(self) -> None:
        """The server's thread: starts it (its death signal is tied to this thread, which lives
        as long as the process) and reads its answers until it exits."""
        ours, theirs = socket.socketpair(socket.AF_UNIX, socket.SOCK_SEQPACKET)
        try:
            p = subprocess.Popen(
                [sys.executable, "-c", SERVE, str(theirs.fileno()), *self.preload],
                stdin=subprocess.DEVNULL,
                pass_fds=[theirs.fileno()],
                preexec_fn=proc.die_with_parent,  # SIGTERM when this process exits
            )
        except OSError:
            self._ready.set()
            return
        finally:
            theirs.close()
        self._proc, self._sock = p, ours
        self._ready.set()
        while True:
            try:
                msg = ours.recv(65536)
            except OSError:
                msg = b""
            if not msg:
                break
            with contextlib.suppress(ValueError, KeyError):
                got = json.loads(msg)
                child = self._pending.get(got["id"])
                if child is None:
                    continue
                if "pid" in got:
                    child.pid = int(got["pid"])
                    child.started.set()
                elif "exit" in got:
                    child.returncode = int(got["exit"])
                    self._pending.pop(got["id"], None)
                    child.done.set()
        p.wait()
        with self._lock:  # the server died: nothing it started will be reported
            for child in self._pending.values():
                child.returncode = -int(child.death_signal)
                child.started.set()
                child.done.set()
            self._pending.clear()
            ours.close()
            if self._sock is ours:
                self._sock = None


_shared: dict[tuple[str, ...], ForkServer] = {}
_shared_lock = threading.Lock()


def shared(preload: tuple[str, ...]) -> ForkServer:
    """This process's one fork server for ``preload`` (started on first use)."""
    with _shared_lock:
        if preload not in _shared:
            _shared[preload] = ForkServer(preload)
        return _shared[preload]
