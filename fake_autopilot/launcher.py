"""Start a fake autopilot process on a free port and know when it is ready.

The process listens (``udpin``) on an ephemeral loopback port chosen by the kernel, so parallel
launches never race for a port; MAVSDK connects to it with ``udpout://127.0.0.1:PORT``. The
child dies with its parent (Linux PR_SET_PDEATHSIG) and also exits after a while without a GCS
heartbeat, so a killed harness leaves no stray simulator behind.
"""

from __future__ import annotations

import contextlib
import json
import logging
import os
import selectors
import signal
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, Any

from . import forkserver, standby
from .forkserver import Forked
from .proc import die_with_parent
from .standby import ForkedProcess

log = logging.getLogger(__name__)


class LaunchError(RuntimeError):
    """The fake autopilot did not start (its own error message is included)."""


@dataclass
class LaunchOptions:
    """How to start the fake: free-running at ``sim_speed``, or ``lockstep`` (a client that grants
    sim time, like the harness's ``Drone``; ``sim_speed`` is then unused)."""

    lockstep: bool = False
    sim_speed: float = 1.0
    seed: int = 0
    home: tuple[float, float, float] | None = None
    params: dict[str, float] = field(default_factory=dict)
    truth_log: Path | None = None
    tlog: Path | None = None
    # Where the fake's stderr goes (appended as it is written, so a killed run keeps it); None:
    # an unlinked temporary file, read only for the exit reason and a launch error.
    stderr_log: Path | None = None
    faults: list[dict[str, Any]] = field(default_factory=list)
    exit_after_gcs_loss_s: float = 10.0
    log_level: str = "warning"
    gcs: str | None = None  # a second link for a ground station (fake-autopilot --gcs URL)


@dataclass
class LaunchedAutopilot:
    # exec'd, a standby taken (``standby``), or forked by this process's fork server
    process: subprocess.Popen | ForkedProcess | Forked
    port: int
    stderr: IO[str]  # an unlinked temp file: nothing is left behind, even if we are killed
    faults_path: Path | None = None

    def stderr_text(self) -> str:
        self.stderr.seek(0)
        return self.stderr.read()

    def last_stderr_line(self) -> str:
        """The last non-empty line the process wrote to stderr ('' if none, or if the file is
        already closed): a traceback's or an error message's last line names the error."""
        try:
            lines = self.stderr_text().strip().splitlines()
        except (OSError, ValueError):  # stopped: the file is closed
            return ""
        return lines[-1] if lines else ""

    @property
    def mavsdk_url(self) -> str:
        return f"udpout://127.0.0.1:{self.port}"

    @property
    def pid(self) -> int:
        return self.process.pid

    def alive(self) -> bool:
        return self.process.poll() is None

    def exit_reason(self) -> str | None:
        """None while the process runs; else how it ended. An exit it made itself comes with
        its last line on stderr (a traceback's last line names the error); a signal's does
        not (what the process last logged says nothing about who killed it)."""
        code = self.process.poll()
        if code is None:
            return None
        if code < 0:
            try:
                return f"the fake autopilot exited (killed by {signal.Signals(-code).name})"
            except ValueError:
                return f"the fake autopilot exited (killed by signal {-code})"
        line = self.last_stderr_line()
        how = f"the fake autopilot exited (exit code {code})"
        return how + (f": {line}" if line else "")

    def stop(self, timeout: float = 5.0) -> int:
        """SIGTERM, then SIGKILL after ``timeout``; always reaps. Returns the exit code."""
        p = self.process
        if p.poll() is None:
            p.terminate()
            try:
                p.wait(timeout)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait()
        self.stderr.close()
        if self.faults_path:
            with contextlib.suppress(OSError):
                self.faults_path.unlink()
        return p.wait()  # reaped above: its exit code

    def __enter__(self) -> LaunchedAutopilot:
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()


def command_line(opts: LaunchOptions, faults_path: Path | None) -> list[str]:
    cmd = [sys.executable, "-m", "fake_autopilot", "--connect", "udpin:127.0.0.1:0",
           "--ready-json", "--seed", str(opts.seed),
           "--exit-after-gcs-loss", repr(opts.exit_after_gcs_loss_s),
           "--log-level", opts.log_level]  # fmt: skip
    cmd += ["--lockstep"] if opts.lockstep else ["--sim-speed", repr(opts.sim_speed)]
    if opts.home:
        cmd += ["--home=" + ",".join(repr(float(x)) for x in opts.home)]  # -33.9 is data
    for k, v in opts.params.items():
        cmd += ["--param", f"{k}={v!r}"]
    if opts.truth_log:
        cmd += ["--truth-log", str(opts.truth_log)]
    if opts.tlog:
        cmd += ["--tlog", str(opts.tlog)]
    if faults_path:
        cmd += ["--faults", str(faults_path)]
    if opts.gcs:
        cmd += ["--gcs", opts.gcs]
    return cmd


FAKE_BOOT = "import sys; from fake_autopilot.__main__ import main; sys.exit(main())"
FAKE_PRELOAD = ("fake_autopilot.__main__",)


def _fork(args: list[str], stdout_fd: int, stderr_fd: int) -> Forked | None:
    """``fake-autopilot ARGS`` forked from this process's fork server; ``None`` if it cannot
    be (then it is exec'd)."""
    null = os.open(os.devnull, os.O_RDONLY)
    try:
        return forkserver.shared(FAKE_PRELOAD).start(
            FAKE_BOOT,
            args,
            (null, stdout_fd, stderr_fd),
            death_signal=signal.SIGTERM,
            title=[sys.executable, "-m", "fake_autopilot", *args],  # what ps shows, as exec'd
        )
    except OSError:
        return None
    finally:
        os.close(null)


def _stderr_file(path: Path | None) -> IO[str]:
    """The fake's stderr: ``path`` opened to append (the fake's writes land at the end while
    this process seeks to read it), or an unlinked temporary file (also when ``path`` cannot
    be opened: records come second, the flight first)."""
    if path is not None:
        try:
            return open(path, "a+")  # owned by the handle, closed in stop()
        except OSError as e:
            log.warning("%s: %s: the fake's stderr is not kept", path, e.strerror or e)
    return tempfile.TemporaryFile("w+")  # owned by the handle, closed in stop()


def launch(opts: LaunchOptions | None = None, timeout_s: float = 15.0) -> LaunchedAutopilot:
    """Start the process and wait (wall time) for its ready line."""
    opts = opts or LaunchOptions()
    faults_path = None
    if opts.faults:
        fd, name = tempfile.mkstemp(prefix="fake-ap-faults-", suffix=".json")
        with os.fdopen(fd, "w") as f:
            json.dump(opts.faults, f)
        faults_path = Path(name)
    err = _stderr_file(opts.stderr_log)
    cmd = command_line(opts, faults_path)
    proc: subprocess.Popen | ForkedProcess | Forked | None = None
    out: IO[str] | None = None
    ready = standby.take()
    if cmd[1:3] == ["-m", "fake_autopilot"]:  # (a profiler may wrap it: then it is exec'd)
        r, w = os.pipe()
        try:
            if ready is not None:  # forked in advance by this process (``standby``)
                with contextlib.suppress(OSError):  # it died: the fork server, or exec
                    proc = ready.start(cmd[3:], w, err.fileno())
            if proc is None:  # forked by this process's fork server, its modules loaded
                proc = _fork(cmd[3:], w, err.fileno())
        finally:
            os.close(w)
            if proc is None:
                os.close(r)
        if proc is not None:
            out = os.fdopen(r, "r")
    if proc is None or out is None:
        proc = subprocess.Popen(
            cmd,
            stdout=subprocess.PIPE,
            stderr=err,
            stdin=subprocess.DEVNULL,
            env=dict(os.environ, PYTHONUNBUFFERED="1"),
            preexec_fn=die_with_parent,  # SIGTERM when we exit
            text=True,
        )
        assert proc.stdout is not None  # stdout=PIPE
        out = proc.stdout
    handle = LaunchedAutopilot(proc, 0, err, faults_path)
    sel = selectors.DefaultSelector()
    sel.register(out, selectors.EVENT_READ)
    deadline = time.monotonic() + timeout_s
    try:
        while True:
            left = deadline - time.monotonic()
            if left <= 0:
                raise LaunchError(f"fake autopilot not ready within {timeout_s:.0f} s")
            if not sel.select(left):
                continue
            line = out.readline()
            if not line:
                proc.wait(5)
                line = handle.last_stderr_line()
                raise LaunchError(line or f"fake autopilot exited ({proc.returncode})")
            with contextlib.suppress(json.JSONDecodeError):
                info = json.loads(line)
                if info.get("ready"):
                    handle.port = int(info["port"])
                    return handle
    except BaseException:
        handle.stop()
        raise
    finally:
        sel.close()
        out.close()
