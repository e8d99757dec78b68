"""Flying a checked plan: each run in turn, signal-aware (SIGTERM, SIGINT: the vehicle is landed
and the records closed before the batch stops), its records exported, its summary printed."""

from __future__ import annotations

import asyncio
import contextlib
import datetime as _dt
import json
import re
import signal
from pathlib import Path
from typing import Any

from fake_autopilot.simspeed import format_speed

from .. import event_loop
from ..export import export_run
from ..mission import FlightOptions, fly, versions
from ..records import RelayError, TlogRelay, clear_run_files, write_json_atomic
from .mavsdk_log import MavsdkLog
from .plan import Plan, RunResult
from .rundirs import PlannedRun, lock_run_dirs, remove_run_dir, unplan
from .ui import summary_lines
from .usage import EXIT_FAILED, EXIT_INTERRUPTED, EXIT_OK, PROG, UsageError

__all__ = ["Plan", "RunResult", "execute"]


def _preliminary_summary(pr: PlannedRun, plan: Plan) -> dict[str, Any]:
    sc = pr.scenario
    return {
        "scenario": sc.name,
        "source": str(sc.source) if sc.source else None,
        "parameters": sc.to_dict(),
        "seed": sc.environment.seed if plan.seed is None else plan.seed,
        "sim_speed_requested": None if plan.connect else format_speed(plan.sim_speed),
        "connect_url": plan.connect.url if plan.connect else None,
        "versions": versions(),
        "outcome": "running",
        "ok": False,
        "failed_stage": None,
        "reason": "the mission has not ended (a run killed mid-flight keeps this summary)",
        "started": _dt.datetime.now().isoformat(timespec="seconds"),
        "command": [PROG, *plan.argv],
    }


async def _fly_one(pr: PlannedRun, plan: Plan, mlog: MavsdkLog) -> RunResult:
    run_dir, sc, ui = pr.run_dir, pr.scenario, plan.ui
    pr.started = True
    clear_run_files(run_dir)  # a previous run's: the lock says no live process writes them
    prelim = _preliminary_summary(pr, plan)
    write_json_atomic(run_dir / "summary.json", prelim)
    mlog.open(run_dir / "mavsdk.log")
    relay = None
    url = None
    if plan.connect:
        url = plan.connect.url
        if plan.relay:
            try:
                relay = TlogRelay(plan.connect.scheme, plan.connect.host, plan.connect.port,
                                  run_dir / "flight.tlog")  # fmt: skip
            except RelayError as e:
                remove_run_dir(pr)
                raise UsageError(f"--connect {plan.connect.url}: {e}") from None
            url = relay.mavsdk_url
    ui.name = sc.name
    opts = FlightOptions(
        sim_speed=plan.sim_speed, seed=plan.seed, connect_url=url, run_dir=run_dir,
        progress=ui.progress, gcs_url=plan.gcs, pipeline=plan.pipeline,
    )  # fmt: skip
    interrupted = False
    try:
        outcome = await fly(sc, opts)
        summary, ok, stage = dict(outcome.summary), outcome.ok, outcome.result.stage
    except asyncio.CancelledError:  # SIGTERM / Ctrl-C: fly() has landed and closed the records
        interrupted = True
        summary = _summary_after_interrupt(run_dir, prelim)
        ok, stage = False, None
    finally:
        ui.clear()
        if relay:
            relay.close()
        mlog.close()
    summary.update({k: prelim[k] for k in ("started", "command", "sim_speed_requested")})
    if plan.connect:
        summary["connect_url"] = plan.connect.url
        summary["mavsdk_url"] = url
        summary["tlog"] = "relay" if relay else None
        if url and summary.get("reason"):
            summary["reason"] = summary["reason"].replace(url, plan.connect.url)
    else:
        summary["tlog"] = "fake autopilot"
    summary["run_dir"] = str(run_dir)
    connect_failed = plan.connect is not None and stage is not None and stage.value == "connect"
    if connect_failed:
        remove_run_dir(pr)
        return RunResult(pr, summary, False, connect_failed=True)
    try:
        write_json_atomic(run_dir / "summary.json", summary)
    except OSError as e:  # a full disk: the flight is over and the vehicle safe; say so, go on
        summary.setdefault("unwritten", {})["summary.json"] = str(e)
        ui.err(f"{PROG}: warning: {run_dir}: summary.json not written: {e.strerror or e}")
        ok = False
    else:
        try:
            export_run(run_dir, sc, summary, plots=plan.plots)
            summary = json.loads((run_dir / "summary.json").read_text())
        except Exception as e:  # the flight is recorded: say what failed and go on
            ui.err(f"{PROG}: warning: {run_dir}: exporting table/plots failed: {e}")
    if interrupted:
        raise _Interrupted(run_dir)
    return RunResult(pr, summary, ok)


class _Interrupted(Exception):
    """The run in ``run_dir`` was cancelled (SIGTERM / Ctrl-C); the batch stops."""

    def __init__(self, run_dir: Path) -> None:
        super().__init__(str(run_dir))
        self.run_dir = run_dir


def _summary_after_interrupt(run_dir: Path, prelim: dict[str, Any]) -> dict[str, Any]:
    """The summary ``fly`` wrote on cancellation (outcome ``cancelled``), or the preliminary
    one marked cancelled if it had no chance to."""
    try:
        s = json.loads((run_dir / "summary.json").read_text())
    except (OSError, json.JSONDecodeError):
        s = dict(prelim)
    if s.get("outcome") == "running":
        s.update({"outcome": "cancelled", "reason": "interrupted"})
    return s


def _connect_error(plan: Plan, summary: dict[str, Any]) -> UsageError:
    url = plan.connect.url if plan.connect else "?"
    reason = str(summary.get("reason") or "")
    if "BIND_ERROR" in reason:
        port = plan.connect.port if plan.connect else "?"
        return UsageError(f"--connect {url}: port {port} is already in use")
    m = re.search(r"within (\d+) s", reason)
    if "no autopilot answered" in reason or "no first attitude" in reason:
        wait = f" within {m[1]} s" if m else ""
        return UsageError(
            f"--connect {url}: timed out: no MAVLink autopilot answered{wait} "
            "(is the vehicle running and sending to this address?)"
        )
    return UsageError(f"--connect {url}: {reason}")


async def _fly_all(plan: Plan) -> tuple[list[RunResult], bool]:
    """Fly every planned run in order; SIGTERM / Ctrl-C cancel the current one (the vehicle is
    landed, the records are closed) and stop the batch."""
    loop = asyncio.get_running_loop()
    task = asyncio.current_task()
    assert task is not None  # run by event_loop.run
    with contextlib.suppress(NotImplementedError, RuntimeError):
        loop.add_signal_handler(signal.SIGTERM, task.cancel)
    mlog = MavsdkLog()
    results: list[RunResult] = []
    try:
        for pr in plan.runs:
            try:
                r = await _fly_one(pr, plan, mlog)
            except _Interrupted as e:
                plan.ui.err(f"{PROG}: interrupted; partial records in {e.run_dir}")
                return results, True
            results.append(r)
            if r.connect_failed:
                raise _connect_error(plan, r.summary)
            plan.ui.out("\n".join(summary_lines(r.summary, pr.run_dir)))
            if not r.ok:
                plan.ui.err(
                    f"{PROG}: {r.summary.get('scenario')}: mission failed at stage "
                    f"{r.summary.get('failed_stage')}: {r.summary.get('reason')}"
                )
    except asyncio.CancelledError:
        return results, True
    finally:
        mlog.unsubscribe()
        with contextlib.suppress(Exception):
            loop.remove_signal_handler(signal.SIGTERM)
    return results, False


def _mark_interrupted(plan: Plan, results: list[RunResult]) -> None:
    """After a second Ctrl-C (event_loop.run raised KeyboardInterrupt): a run whose summary still
    says ``running`` is marked cancelled."""

    done = {r.run.run_dir for r in results}
    for pr in plan.runs:
        path = pr.run_dir / "summary.json"
        if pr.run_dir in done or not path.exists():
            continue
        with contextlib.suppress(Exception):
            s = json.loads(path.read_text())
            if s.get("outcome") == "running":
                s.update({"outcome": "cancelled", "reason": "interrupted"})
                write_json_atomic(path, s)
                plan.ui.err(f"{PROG}: interrupted; partial records in {pr.run_dir}")


def execute(plan: Plan) -> tuple[list[RunResult], int]:
    # Ctrl-C / kill -INT cancel the flight (the vehicle is landed first), also when this process
    # was started with SIGINT ignored (a background job of a non-interactive shell).
    lock_run_dirs(plan.runs)
    old_sigint = signal.signal(signal.SIGINT, signal.default_int_handler)
    try:
        results, interrupted = event_loop.run(_fly_all(plan))
    except KeyboardInterrupt:
        _mark_interrupted(plan, [])
        return [], EXIT_INTERRUPTED
    finally:
        if old_sigint is not None:
            signal.signal(signal.SIGINT, old_sigint)
        for pr in plan.runs:
            if not pr.started:
                unplan(pr)
            elif pr.lock is not None:
                pr.lock.release()  # the lock file stays: removing it could race a waiter
                pr.lock = None
    if interrupted:
        return results, EXIT_INTERRUPTED
    code = EXIT_OK if all(r.ok for r in results) else EXIT_FAILED
    return results, code
