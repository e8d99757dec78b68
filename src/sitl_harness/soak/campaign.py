"""The soak campaign: the plan's runs flown on a Dask cluster (an embedded ``LocalCluster`` of
W worker threads in this process, or ``--scheduler``'s; ``dask_pool``), each result appended to
``results.jsonl`` as it arrives, a progress line on stderr, the soak process's own resources
logged, and at the end the campaign report. ``fly`` flies one run here, alone (``--replay``).

Interrupted (SIGINT, SIGTERM) it shuts its cluster down and says how to ``--resume``; killed
(SIGKILL) its embedded workers (threads) die with it, and their missions by their death signal.
"""

from __future__ import annotations

import contextlib
import hashlib
import itertools
import json
import math
import os
import queue
import shutil
import signal
import sys
import tempfile
import threading
import time
import uuid
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from fake_autopilot import simspeed

from .campaign_report import build_report, fmt_s, render_report, write_plots
from .matrix import Matrix, SoakError
from .plan import RunSpec, payload, plan
from .report_html import plot_kept_runs, write_html
from .store import LOCK_NAME, RESOURCES_NAME, ResultsStore, has_content, lock_out
from .supervisor import Supervisor, fly_attempt, fly_retrying_starved, proc_status
from .usage import EXIT_FAILED, EXIT_INTERRUPTED, EXIT_OK, PROG


def kept_tag(out: Path) -> str:
    """The folder of this campaign's passing runs kept on their workers (``--keep-passing
    worker``): ``--out``'s name and a digest of its path, the same on a resume."""
    digest = hashlib.sha1(str(out.resolve()).encode()).hexdigest()[:8]
    return f"{out.resolve().name}-{digest}"


class Interrupted(Exception):
    """SIGINT or SIGTERM during a soak."""


@dataclass
class SoakOptions:
    """What to fly and how (the command line's choices)."""

    matrix: Matrix
    out: Path
    seed: int = 0
    runs: int | None = None  # None and duration None: the full matrix
    duration_s: float | None = None
    workers: int = 2
    resume: bool = False
    keep_failures: int = 20
    quiet: bool = False
    fmt: str = "text"
    subreaper: bool = True
    keep_all: bool = False  # keep every run's records where it was flown (--replay)
    keep_passing: str = "none"  # a passing run's files: "none", "worker" or "client"
    work: Path | None = None  # where runs are flown (default OUT/work)
    scheduler: str | None = None  # a Dask scheduler (tcp://HOST:PORT): fly the runs there
    plots: bool = True  # the campaign's PNG plots and those of each failure kept (--no-plots)


class SoakRunner:
    """Runs a soak (see the module docstring); ``run()`` returns the exit code."""

    def __init__(self, opts: SoakOptions) -> None:
        self.o = opts
        self.m = opts.matrix
        self.out = opts.out
        self.store = ResultsStore(self.out)
        self.results_path = self.store.results_path
        self.manifest_path = self.store.manifest_path
        self.resources_path = self.out / RESOURCES_NAME
        self.work = opts.work or self.out / "work"
        self._stop = threading.Event()
        self._lock = threading.Lock()
        self.supervisor = Supervisor()
        # (record, this process's resources when the feeder had it): see ``_dask_thread``
        self._results: queue.Queue[tuple[dict[str, Any], dict[str, int]]] = queue.Queue()
        self.done_ids: set[str] = set()
        self.passed = self.failed = self.crashed = self.hung = 0
        self.kept_failures = 0
        self.session_done = 0
        self.elapsed_before = 0.0
        self._lock_fd: int | None = None
        self.pool: Any = None  # the DaskPool the runs fly on
        self.lost_cluster: str | None = None  # why the cluster was lost mid-soak

    # -- setup ------------------------------------------------------------------------------------
    def _manifest(self) -> dict[str, Any]:
        return {
            "version": 1,
            "matrix": str(self.m.path),
            "matrix_name": self.m.name,
            "matrix_digest": self.m.digest,
            "seed": self.o.seed,
            "runs": self.o.runs,
            "duration_s": self.o.duration_s,
            "cells": len(self.m.cells),
            "sim_speed": simspeed.format_speed(self.m.sim_speed),
            "elapsed_s": 0.0,
        }

    def prepare(self) -> None:
        """Take the output directory (new, or a resume of the same soak) under an exclusive
        lock; read what is done."""
        if self.o.resume:
            if not self.manifest_path.is_file():
                raise SoakError(f"{self.out}: nothing to resume (no soak.json); drop --resume")
            self._take_lock()
            old = self.store.read_manifest()
            if old.get("matrix_digest") != self.m.digest:
                raise SoakError(
                    f"{self.out}: was a soak of another matrix (or the file changed); "
                    "resume with the same matrix file, or use another --out"
                )
            if old.get("seed") != self.o.seed:
                raise SoakError(
                    f"{self.out}: was run with --seed {old.get('seed')}, not {self.o.seed}"
                )
            if self.o.runs is None and self.o.duration_s is None:
                self.o.runs, self.o.duration_s = old.get("runs"), old.get("duration_s")
            self.elapsed_before = float(old.get("elapsed_s", 0.0))
            self._load_results()
        else:
            if has_content(self.out):
                if (self.out / LOCK_NAME).exists():
                    os.close(lock_out(self.out))  # in use: says so; else: not empty
                raise SoakError(
                    f"{self.out}: exists and is not empty; use --resume or another --out"
                )
            self.out.mkdir(parents=True, exist_ok=True)
            self._take_lock()
            if has_content(self.out):  # another soak took it between the check and the lock
                raise SoakError(
                    f"{self.out}: exists and is not empty; use --resume or another --out"
                )
        if self.o.runs is None and self.o.duration_s is None:
            self.o.runs = self.m.full_runs
        man = self._manifest()
        man["elapsed_s"] = self.elapsed_before
        self.store.write_manifest(man)
        self.work.mkdir(exist_ok=True)

    def _take_lock(self) -> None:
        self._lock_fd = lock_out(self.out)

    def _load_results(self) -> None:
        """Read finished runs. A torn or corrupt line is skipped and reported, never a reason
        to drop the lines after it; a torn last line is closed with a newline so the next
        record starts on a line of its own. A run id seen twice counts once."""
        skipped: list[int] = []
        for rec in self.store.records(skipped):
            self._count(rec)
        if skipped:
            where = ", ".join(str(x) for x in skipped[:5]) + (" ..." if len(skipped) > 5 else "")
            print(
                f"{PROG}: warning: {self.results_path}: skipped {len(skipped)} unreadable "
                f"line(s) (line {where}); those runs are flown again",
                file=sys.stderr,
            )
        self.store.close_torn_tail()

    def _count(self, rec: dict[str, Any]) -> None:
        self.done_ids.add(rec["run_id"])
        st = rec.get("status")
        if st == "pass":
            self.passed += 1
        elif st == "hang":
            self.hung += 1
        elif st == "crash":
            self.crashed += 1
        else:
            self.failed += 1

    # -- one run ----------------------------------------------------------------------------------
    def fly(self, spec: RunSpec) -> dict[str, Any]:
        """Fly a run here (``fly_retrying_starved`` of ``fly_attempt``); its record."""
        return fly_retrying_starved(
            lambda: self._fly_once(spec), self.m.starvation_retries, self._stop.is_set
        )

    def _fly_once(self, spec: RunSpec) -> dict[str, Any]:
        # A fresh directory of its own per attempt: never one an earlier attempt (or a killed
        # soak's dying worker) may still write into.
        run_dir = Path(tempfile.mkdtemp(prefix=f"{spec.run_id}-", dir=self.work))
        rec = fly_attempt(self.supervisor, payload(self.m, spec, run_dir), self.m.run_timeout_s)
        return self._record(spec, rec, run_dir)

    def _record(self, spec: RunSpec, rec: dict[str, Any], run_dir: Path | None = None) -> dict:
        """The run's record as stored; its records kept (``failures/RUN_ID``) or deleted."""
        rec = {
            "run_id": spec.run_id,
            "k": spec.k,
            "rep": spec.rep,
            "seed": spec.seed,
            **spec.cell.to_dict(),
            **{k: v for k, v in rec.items() if k != "run_id"},
            "worker_wall_s": rec.get("worker_wall_s", 0.0),
            "finished_unix": round(time.time(), 3),
        }
        if run_dir is not None and self.o.keep_all:
            rec["records"] = str(run_dir)
        elif run_dir is not None and run_dir.exists():
            failed = rec.get("status") != "pass"
            with self._lock:
                keep = failed and self.kept_failures < self.o.keep_failures
                self.kept_failures += keep
            shipped = not failed and self.o.keep_passing == "client"
            if keep or shipped:
                dest = self.out / ("failures" if failed else "passed") / spec.run_id
                dest.parent.mkdir(exist_ok=True)
                shutil.rmtree(dest, ignore_errors=True)
                shutil.move(str(run_dir), dest)
                rec["records"] = str(dest)
            else:
                shutil.rmtree(run_dir, ignore_errors=True)
        return rec

    # -- the loop ---------------------------------------------------------------------------------
    def _dask_thread(self, specs: Iterator[RunSpec], deadline: float | None) -> None:
        from .dask_pool import ARTIFACTS, unpack

        toml: dict[str, bytes] = {}
        tag = kept_tag(self.out)

        def task(spec: RunSpec) -> tuple[tuple[Any, ...], str]:
            name = spec.cell.scenario
            if name not in toml:
                toml[name] = self.m.scenario_paths[name].read_bytes()
            p = payload(self.m, spec, Path("."))  # the worker gives it a directory of its own
            work = str(self.work)  # used where this host's directory exists (embedded)
            args = (p, toml[name], self.m.run_timeout_s, self.m.starvation_retries, work,
                    self.o.keep_passing, tag)  # fmt: skip
            return args, f"soak-{spec.run_id}-{uuid.uuid4().hex[:12]}"

        def past() -> bool:
            return deadline is not None and time.monotonic() >= deadline

        try:
            for spec, rec in self.pool.results(specs, task, self._stop, past):
                data = rec.pop(ARTIFACTS, None)
                run_dir = None
                if data is not None:
                    run_dir = Path(tempfile.mkdtemp(prefix=f"{spec.run_id}-", dir=self.work))
                    try:
                        unpack(data, run_dir)
                    except Exception as e:  # the verdict stands without its files
                        rec.setdefault("reasons", []).append(f"soak: records not unpacked: {e}")
                # The resources are sampled here, with the cluster's results generator held at
                # its yield: the same point of every run's cycle. Sampled by the main thread
                # instead, the last run's sample could catch the generator winding down.
                record = self._record(spec, rec, run_dir)
                self._results.put((record, proc_status()))
        except Exception as e:  # the client lost its scheduler: the soak stops, resumable
            if not self._stop.is_set():
                self.lost_cluster = f"{type(e).__name__}: {e}"

    def run(self) -> int:
        try:
            return self._run()
        finally:
            if self._lock_fd is not None:
                os.close(self._lock_fd)
                self._lock_fd = None

    def _run(self) -> int:
        if self.o.scheduler:  # reach it (or fail in one line) before anything is written
            from .dask_pool import DaskPool

            self.pool = DaskPool(self.o.scheduler)
        try:
            return self._campaign()
        finally:
            if self.pool is not None:
                self.pool.close()

    def _campaign(self) -> int:
        self.prepare()
        total = self.o.runs
        remaining = None
        if self.o.duration_s is not None:
            remaining = max(0.0, self.o.duration_s - self.elapsed_before)
        todo = (s for s in plan(self.m, self.o.seed, total) if s.run_id not in self.done_ids)
        first = next(todo, None) if remaining != 0.0 else None
        if first is None:  # a finished campaign resumed: no cluster, only the report
            return self._finish(proc_status())  # (an external scheduler's client: _run closes it)
        pending = itertools.chain([first], todo)
        if self.o.subreaper:  # before the cluster starts: its orphans come back to us
            self.supervisor.become_subreaper()
        if self.pool is None:  # no --scheduler: a cluster of W worker threads here
            from .dask_pool import DaskPool

            self.pool = DaskPool(None, max(1, self.o.workers), self.work)
        t0 = time.monotonic()
        deadline = t0 + remaining if remaining is not None else None
        base = proc_status()
        self._workers_seen: set[str] = set()  # the workers this session has had a result from
        self.pool.refresh()
        self._log_resources(0, base, workers=max(1, self.pool.workers()))
        # One feeder: submits the plan's runs to the cluster, queues their records for us.
        workers = [
            threading.Thread(target=self._dask_thread, args=(pending, deadline), daemon=True)
        ]
        # Both stop the soak the same way, also when it was started with SIGINT ignored (a
        # background job of a non-interactive shell): an explicit kill -INT still stops it.
        old_handlers = {sig: signal.getsignal(sig) for sig in (signal.SIGINT, signal.SIGTERM)}

        def _on_term(signum: int, frame: Any) -> None:
            raise Interrupted()

        for sig in old_handlers:
            signal.signal(sig, _on_term)
        interrupted = False
        try:
            for w in workers:
                w.start()
            while any(w.is_alive() for w in workers) or not self._results.empty():
                try:
                    rec, status = self._results.get(timeout=0.2)
                except queue.Empty:
                    continue
                self.store.append(rec)
                self._count(rec)
                self.session_done += 1
                self._workers_seen.add(str(rec.get("worker_address") or rec.get("worker_pid")))
                seen = len(self._workers_seen)
                self._log_resources(self.session_done, status, workers_seen=seen)
                self._progress(t0, total, deadline)
                if self.session_done % 10 == 0:
                    self._save_elapsed(t0)
        except (KeyboardInterrupt, Interrupted):
            interrupted = True
            self._stop.set()
            self.supervisor.kill_all()
            if self.pool is not None:
                self.pool.close()  # its runs are cancelled; their results would be dropped
                self.pool = None
            for w in workers:
                w.join(timeout=10)
            if not any(w.is_alive() for w in workers):
                self.supervisor.wait_descendants_gone()
        finally:
            for sig, handler in old_handlers.items():
                signal.signal(sig, handler)
            self._save_elapsed(t0)
        if not self.o.quiet:
            sys.stderr.write("\n" if sys.stderr.isatty() else "")
        if interrupted:
            print(
                f"{PROG}: interrupted after {len(self.done_ids)} finished runs (all saved in "
                f"{self.results_path}); continue with --resume --out {self.out}",
                file=sys.stderr,
            )
            return EXIT_INTERRUPTED
        if self.lost_cluster:
            print(
                f"{PROG}: error: the Dask cluster was lost ({self.lost_cluster}) after "
                f"{len(self.done_ids)} finished runs (all saved in {self.results_path}); "
                f"continue with --resume --out {self.out}",
                file=sys.stderr,
            )
            return EXIT_FAILED
        if self.pool is not None:  # its workers are gone before their directories are
            self.pool.close()
            self.pool = None
        self.supervisor.wait_descendants_gone()
        return self._finish(base)

    def _finish(self, base: dict[str, int]) -> int:
        """The report (markdown, plots, HTML) of every run on record, and the exit code."""
        with contextlib.suppress(OSError):
            shutil.rmtree(self.work)
        end = proc_status()
        rep = build_report(self.out, self.m, self.o.seed, base, end)
        text = render_report(rep, "markdown")
        (self.out / "report.md").write_text(text)
        if self.o.plots:
            try:
                write_plots(rep, self.out / "plots")
            except Exception as e:  # the report stands without its pictures
                print(f"{PROG}: warning: plots not written: {e}", file=sys.stderr)
            for warning in plot_kept_runs(rep, self.out):
                print(f"{PROG}: warning: {warning}", file=sys.stderr)
        try:
            write_html(rep, self.out)
        except OSError as e:
            print(f"{PROG}: warning: report.html not written: {e}", file=sys.stderr)
        self._log_resources(-1, proc_status())  # after the report and plots (runs = -1)
        if not self.o.quiet:
            print(render_report(rep, self.o.fmt))
        return EXIT_OK if rep["totals"]["failed_runs"] == 0 else EXIT_FAILED

    def _save_elapsed(self, t0: float) -> None:
        man = self._manifest()
        man["elapsed_s"] = round(self.elapsed_before + time.monotonic() - t0, 3)
        with contextlib.suppress(OSError):
            self.store.write_manifest(man)

    def _log_resources(self, n: int, st: dict[str, int], **extra: Any) -> None:
        with contextlib.suppress(OSError), open(self.resources_path, "a") as f:
            f.write(json.dumps({"runs": n, "t": round(time.time(), 3), **st, **extra}) + "\n")

    def _progress(self, t0: float, total: int | None, deadline: float | None) -> None:
        if self.o.quiet:
            return
        done = len(self.done_ids)
        ok = self.passed
        elapsed = time.monotonic() - t0
        rate = self.session_done / elapsed * 3600 if elapsed > 0 else 0.0
        running, workers = (self.pool.running(), self.pool.workers()) if self.pool else (0, 0)
        if total is not None:
            left = total - done
            eta = left / (self.session_done / elapsed) if self.session_done else math.nan
            head = f"{done}/{total} done"
        else:
            eta = max(0.0, deadline - time.monotonic()) if deadline else math.nan
            head = f"{done} done"
        line = (
            f"[soak] {head}, pass {ok / done:.0%} ({ok}), crash {self.crashed}, "
            f"hang {self.hung}, {running} running, {workers} workers, {rate:.0f}/h, "
            f"ETA {fmt_s(eta)}"
        )
        if sys.stderr.isatty():
            sys.stderr.write("\r" + line.ljust(100))
        else:
            sys.stderr.write(line + "\n")
        sys.stderr.flush()
