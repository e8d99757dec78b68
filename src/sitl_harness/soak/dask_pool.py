"""Missions on a Dask distributed cluster (``--scheduler tcp://HOST:PORT`` or Dask's own
``DASK_SCHEDULER_ADDRESS``): the client submits each run as a task, appends each verdict as it
arrives, and a worker lost mid-mission (SIGKILL, a host gone) has its task flown again
elsewhere by the scheduler; the client records a run once, when its one result arrives.

On the worker (``fly_remote``) each mission is isolated exactly as on one machine: the
supervisor's worker process with its own fake autopilot, wall timeout, leak check; the
mission process dies with the Dask worker (its death signal). The scenario file travels in
the task (workers need ``sitl-harness`` installed, not the client's files). A failed, hung or
crashed run's whole run directory comes back with its result (a ``tar.gz`` in memory) and is
unpacked into the client's ``--out/failures/RUN_ID``. A passing run's files go by
``--keep-passing``: ``none`` (the default) deletes them on the worker, ``worker`` keeps them
there (``kept_dir``: ``$TMPDIR/sitl-soak-kept/TAG/RUN_ID`` on the worker host, named in its
record), ``client`` ships them back like a failure's, into ``--out/passed/RUN_ID``. Start
workers with one thread each (``dask worker --nthreads 1``): one mission per worker at a time.
"""

from __future__ import annotations

import contextlib
import io
import logging
import os
import re
import shutil
import socket
import tarfile
import tempfile
import threading
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

from .matrix import SoakError
from .supervisor import Supervisor, fly_attempt, fly_retrying_starved

CONNECT_TIMEOUT_S = 10.0
ARTIFACTS = "artifacts_tgz"  # the key of a run directory shipped back with its result
KEPT_ROOT = "sitl-soak-kept"
QUIET_DASK = {
    "distributed.admin.tick.interval": "200ms",
    "distributed.worker.profile.enabled": False,
    "distributed.admin.system-monitor.interval": "2s",
}
"""Dask settings for tasks that each wait seconds on a mission process: the event-loop tick
(blocked-loop detection, default 20 ms), the statistical profiler (it samples every thread
every 10 ms, here only a wait on a subprocess) and the system monitor (500 ms) wake the client,
the scheduler and every worker all the time. Measured on an idle 2-worker ``LocalCluster``:
1.3 s of CPU per 10 s wall with Dask's defaults, 0.5 s with these. The soak applies them to its
client and embedded cluster; for external processes ``dask_env()`` gives them as variables."""


def dask_env() -> dict[str, str]:
    """``QUIET_DASK`` as Dask's environment variables (``DASK_DISTRIBUTED__ADMIN__...``), for
    an external ``dask scheduler`` / ``dask worker`` started for the soak."""
    return {
        "DASK_" + k.upper().replace(".", "__").replace("-", "_"): str(v)
        for k, v in QUIET_DASK.items()
    }


def _probe(address: str) -> None:
    """For a ``tcp://HOST:PORT`` address, one TCP connection attempt (``OSError`` if refused or
    unreachable within ``CONNECT_TIMEOUT_S``); other schemes are left to Dask."""
    m = re.fullmatch(r"tcp://\[?([^\]]+?)\]?:(\d+)/?", address)
    if m:
        socket.create_connection((m.group(1), int(m.group(2))), CONNECT_TIMEOUT_S).close()


def kept_dir(tag: str, run_id: str) -> Path:
    """Where ``--keep-passing worker`` keeps a passing run on its worker host: under the
    host's temporary directory, one folder per campaign (``tag``)."""
    return Path(tempfile.gettempdir()) / KEPT_ROOT / tag / run_id


def parse_address(text: str) -> str:
    """``tcp://HOST:PORT`` (``SoakError`` naming the value otherwise)."""
    m = re.fullmatch(r"tcp://(\[[0-9A-Fa-f:.]+\]|[A-Za-z0-9.-]+):(\d{1,5})", text.strip())
    if not m or not 0 < int(m.group(2)) < 65536:
        raise SoakError(f"--scheduler: expected tcp://HOST:PORT, got {text!r}")
    return text.strip()


def pack(run_dir: Path) -> bytes:
    buf = io.BytesIO()
    with tarfile.open(fileobj=buf, mode="w:gz") as tar:
        for p in sorted(run_dir.iterdir()):
            tar.add(p, arcname=p.name)
    return buf.getvalue()


def unpack(data: bytes, dest: Path) -> None:
    """Into ``dest`` (created); member names are confined to it (tarfile's data filter)."""
    dest.mkdir(parents=True, exist_ok=True)
    with tarfile.open(fileobj=io.BytesIO(data), mode="r:gz") as tar:
        tar.extractall(dest, filter="data")


def fly_remote(
    payload: dict[str, Any],
    scenario_toml: bytes,
    timeout_s: float,
    retries: int,
    work_dir: str | None = None,
    keep_passing: str = "none",
    tag: str = "soak",
) -> dict[str, Any]:
    """The Dask task: fly one run on this worker (see the module); its record, with the
    worker's host, pid and address, and the run directory if it did not pass (or if it passed
    and ``keep_passing`` is "client"; "worker": kept at ``kept_dir(tag, RUN_ID)``). Runs fly
    in ``work_dir`` if this host has it (the embedded cluster), else in the temp directory."""
    sup = Supervisor()
    base = work_dir if work_dir and os.path.isdir(work_dir) else None

    def attempt() -> dict[str, Any]:
        run_dir = Path(tempfile.mkdtemp(prefix=f"soak-{payload['run_id']}-", dir=base))
        scenario = run_dir.parent / f"{run_dir.name}.scenario.toml"
        try:
            scenario.write_bytes(scenario_toml)
            p = {**payload, "run_dir": str(run_dir), "scenario_path": str(scenario)}
            rec = fly_attempt(sup, p, timeout_s)
            if rec.get("status") != "pass" or keep_passing == "client":
                rec[ARTIFACTS] = pack(run_dir)
            elif keep_passing == "worker":
                dest = kept_dir(tag, payload["run_id"])
                dest.parent.mkdir(parents=True, exist_ok=True)
                shutil.rmtree(dest, ignore_errors=True)  # an earlier flight of the same run
                shutil.move(str(run_dir), dest)
                rec["records"], rec["records_host"] = str(dest), socket.gethostname()
            return rec
        finally:
            shutil.rmtree(run_dir, ignore_errors=True)
            scenario.unlink(missing_ok=True)

    rec = fly_retrying_starved(attempt, retries, lambda: False)
    rec["worker_host"] = socket.gethostname()
    rec["worker_pid"] = os.getpid()
    try:
        from distributed import get_worker

        rec["worker_address"] = get_worker().address
    except (ImportError, ValueError):
        rec["worker_address"] = None
    return rec


class DaskPool:
    """A connection to a Dask scheduler, feeding it runs and handing back their records."""

    def __init__(
        self,
        address: str | None,
        workers: int = 1,
        work_dir: Path | None = None,
    ) -> None:
        """Connect to the scheduler at ``address``, or (``None``) start an embedded
        ``LocalCluster`` of ``workers`` single-threaded workers, one mission each at a time,
        whose runs fly in ``work_dir``. They are threads of this process, so they end with it
        (``store.lock_out`` has none to wait for): a worker only supervises its mission's own
        process (``supervisor``), and a worker process each cost ~1.5 s of CPU to start (a
        nanny and a worker importing Dask), more than a mission of the CI soak."""
        try:
            import dask
            from distributed import Client, LocalCluster
        except ImportError:
            raise SoakError("the soak needs Dask: pip install 'dask[distributed]'") from None
        dask.config.set(QUIET_DASK)  # before the cluster (its workers read it)
        self.cluster = None
        self.work_dir = work_dir
        self._threads: dict[str, int] = {}
        self._running = 0
        if address is None:
            self.cluster = LocalCluster(
                n_workers=workers,
                threads_per_worker=1,
                processes=False,  # threads here; every mission is still its own process
                dashboard_address=None,
                memory_limit=0,  # the missions' memory is their own processes'
                silence_logs=logging.ERROR,
                local_directory=str(work_dir) if work_dir else None,
            )
            self.client = Client(self.cluster, set_as_default=False)
            return
        try:
            _probe(address)  # nobody listening: say so at once, not after Dask's 10 s of retries
            self.client = Client(address, timeout=CONNECT_TIMEOUT_S, set_as_default=False)
        except (OSError, TimeoutError) as e:
            why = f"{type(e).__name__}: {e}".replace("\n", " ")
            msg = f"--scheduler {address}: cannot reach the Dask scheduler ({why})"
            raise SoakError(msg) from None

    def workers(self) -> int:
        """Workers connected, as of the last ``refresh``."""
        return len(self._threads)

    def running(self) -> int:
        """Runs being flown on the workers, as of the last ``refresh``."""
        return self._running

    def refresh(self) -> None:
        """Ask the scheduler for its workers and what they fly (two calls, made from the one
        thread that feeds the cluster: the client then keeps a fixed set of connections)."""
        try:
            self._threads = self.client.nthreads()
            busy = self.client.processing()  # a worker's running task and any queued on it
            self._running = sum(min(len(keys), self._threads.get(w, 1)) for w, keys in busy.items())
        except Exception:  # a scheduler gone: nothing
            self._threads, self._running = {}, 0

    def _capacity(self) -> int:
        # One queued behind each running: no worker waits for the client.
        return 2 * max(1, sum(self._threads.values()))

    def results(
        self,
        specs: Iterator[Any],
        task: Callable[[Any], tuple[tuple[Any, ...], str]],
        stopped: threading.Event,
        past_deadline: Callable[[], bool],
    ) -> Iterator[tuple[Any, dict[str, Any]]]:
        """(spec, record) as runs finish. ``task(spec)`` gives ``fly_remote``'s arguments and
        a unique task key. A task whose workers all died (Dask gives up after its allowed
        failures) comes back as a crash record."""
        from distributed import as_completed

        running: dict[Any, Any] = {}
        done = as_completed(loop=self.client.loop)
        exhausted = False

        def top_up() -> None:
            nonlocal exhausted
            while not exhausted and len(running) < self._capacity():
                if stopped.is_set() or past_deadline():
                    return
                spec = next(specs, None)
                if spec is None:
                    exhausted = True
                    return
                args, key = task(spec)
                fut = self.client.submit(fly_remote, *args, key=key, pure=False)
                running[fut] = spec
                done.add(fut)

        self.refresh()
        top_up()
        try:
            for fut in done:
                spec = running.pop(fut)
                try:
                    rec = fut.result()
                except Exception as e:  # lost with every worker it was given to
                    rec = {"status": "crash", "reasons": [f"dask: {type(e).__name__}: {e}"]}
                if stopped.is_set():
                    return
                self.refresh()
                yield spec, rec
                top_up()
        finally:
            if running:
                self.client.cancel(list(running))

    def close(self) -> None:
        """Disconnect; an embedded cluster is shut down (its workers, and so their missions,
        are gone when this returns, or soon after: their death signals)."""
        with contextlib.suppress(Exception):
            self.client.close()
        if self.cluster is not None:
            with contextlib.suppress(Exception):
                self.cluster.close()
