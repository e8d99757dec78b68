"""A fake autopilot process forked in advance, with its modules already imported, waiting for
its command line: ``launcher.launch`` takes it instead of starting an interpreter
(``python -m fake_autopilot`` costs ~0.2-0.3 s of CPU in imports; a fork a few ms).

Only a process that is still clean may fork one: single-threaded, before any event loop, open
record or signal handler of its own (a soak mission calls ``prepare()`` first thing; its
process is itself forked from the soak's fork server). The standby child dies with its parent
(``PR_SET_PDEATHSIG``, as a launched fake does) and exits if the parent closes the channel
without using it. It is taken once; the next ``launch`` starts an interpreter again.
"""

from __future__ import annotations

import contextlib
import json
import os
import socket
import sys
import time

from . import forkserver
from .proc import Signals, die_with_parent

_standby: Standby | None = None


class ForkedProcess(Signals):
    """What ``subprocess.Popen`` offers the launcher, for a child forked by this process."""

    def __init__(self, pid: int) -> None:
        self.pid = pid
        self.returncode: int | None = None
        self.stdout = None

    def poll(self) -> int | None:
        if self.returncode is None:
            with contextlib.suppress(ChildProcessError):
                pid, status = os.waitpid(self.pid, os.WNOHANG)
                if pid == 0:
                    return None
                self.returncode = os.waitstatus_to_exitcode(status)
        return self.returncode

    def wait(self, timeout: float | None = None) -> int:
        import subprocess

        end = None if timeout is None else time.monotonic() + timeout
        delay = 0.0005
        while self.poll() is None:
            if end is not None and time.monotonic() >= end:
                raise subprocess.TimeoutExpired(f"pid {self.pid}", timeout or 0.0)
            time.sleep(delay)
            delay = min(delay * 2, 0.05)
        assert self.returncode is not None
        return self.returncode

    def send_signal(self, sig: int) -> None:
        if self.poll() is None:
            with contextlib.suppress(ProcessLookupError):
                os.kill(self.pid, sig)


class Standby:
    """The parent's end of a standby child."""

    def __init__(self, pid: int, channel: socket.socket) -> None:
        self.pid, self.channel = pid, channel

    def start(self, args: list[str], stdout_fd: int, stderr_fd: int) -> ForkedProcess:
        """Hand it ``fake-autopilot ARGS`` with these stdout and stderr (stdin: /dev/null)."""
        try:
            socket.send_fds(self.channel, [json.dumps(args).encode()], [stdout_fd, stderr_fd])
        finally:
            self.channel.close()
        return ForkedProcess(self.pid)


def prepare() -> bool:
    """Fork one standby fake from this (clean) process; whether it was."""
    global _standby
    if _standby is not None:
        return True
    from . import __main__  # noqa: F401 - what the child will run, imported before the fork

    parent, child = socket.socketpair(socket.AF_UNIX, socket.SOCK_STREAM)
    me = os.getpid()
    pid = os.fork()
    if pid == 0:
        parent.close()
        _serve(child, me)  # never returns
    child.close()
    _standby = Standby(pid, parent)
    return True


def take() -> Standby | None:
    """The standby fake, once (``None`` if there is none)."""
    global _standby
    s, _standby = _standby, None
    return s


def _serve(channel: socket.socket, parent: int) -> None:
    try:
        die_with_parent(parent_pid=parent)  # SIGTERM when our parent exits, as a launched fake
        msg, fds, _, _ = socket.recv_fds(channel, 1 << 16, 2)
        channel.close()
    except BaseException:
        os._exit(1)
    if not msg or len(fds) != 2:
        os._exit(0)  # not wanted
    args = json.loads(msg)
    sys.argv = ["fake-autopilot", *args]

    def run() -> int:
        from .__main__ import main

        return main(args)

    devnull = os.open(os.devnull, os.O_RDONLY)
    title = [sys.executable, "-m", "fake_autopilot", *args]  # what ps shows for an exec'd fake
    forkserver.become((devnull, fds[0], fds[1]), title, run)
