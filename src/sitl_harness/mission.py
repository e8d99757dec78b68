"""Fly one scenario end to end: launch the bundled fake autopilot (or attach to a vehicle),
run the mission, score it from ground truth and from what the runner saw, write the summary.
"""

from __future__ import annotations

import asyncio
import functools
import math
import platform
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from importlib import metadata
from pathlib import Path
from typing import Any

import numpy as np

from fake_autopilot import simspeed
from fake_autopilot.launcher import LaunchedAutopilot, LaunchError, LaunchOptions, launch
from fake_autopilot.simspeed import format_speed

from .drone import Drone
from .fault_plan import LINK_KINDS, plan_faults, timeline_entries
from .faults import ScenarioFaults
from .metrics import FlightMetrics, compute_metrics
from .records import RunRecorder, read_csv_columns
from .runner import ExitStatus, MissionHooks, MissionResult, MissionRunner, Progress, Stage
from .scenario import ControlMode, Scenario
from .scenario import line_scenario as line_scenario  # its old home, still importable here


@dataclass
class FlightOptions:
    """How to fly: sim speed and seed for the bundled fake, or an external ``connect_url``."""

    sim_speed: float = simspeed.HARNESS_DEFAULT  # at most this x real time (lockstep)
    seed: int | None = None  # None: the scenario's environment.seed
    connect_url: str | None = None
    # The bundled fake in lockstep with the harness (the default); False: free-running at
    # ``sim_speed`` as before lockstep (for comparisons: its results depend on machine load).
    lockstep: bool = True
    # Lockstep one grant ahead (docs/lockstep.md): the vehicle flies the next control period
    # while the harness handles the last, so a setpoint computed from the state at t applies
    # from t + one period (the default); False: from t, the two processes taking turns.
    pipeline: bool = True
    run_dir: Path | None = None
    progress: Callable[[Progress], None] | None = None
    extra_params: dict[str, float] = field(default_factory=dict)
    # Builds the runner's hooks (e.g. stage-relative GPS faults); None = no hooks.
    hooks: Callable[[Scenario, Drone, RunRecorder], MissionHooks] | None = None
    # Where the bundled fake writes truth.csv and flight.tlog; None = the run directory.
    fake_logs_dir: Path | None = None
    # The bundled fake's second MAVLink link for a ground station (fake-autopilot --gcs URL).
    gcs_url: str | None = None


@dataclass
class FlightOutcome:
    scenario: Scenario
    result: MissionResult
    truth: FlightMetrics | None
    seen: FlightMetrics | None
    run_dir: Path | None
    summary: dict[str, Any]
    wall_s: float

    @property
    def ok(self) -> bool:
        return self.result.ok


def sim_params(sc: Scenario) -> dict[str, float]:
    """The fake autopilot's parameters a scenario's ``[environment]`` sets."""
    env = sc.environment
    return {
        "SIM_WIND_N": env.wind_north_m_s,
        "SIM_WIND_E": env.wind_east_m_s,
        "SIM_GUST_STD": env.gust_std_m_s,
        "SIM_GPS_NOISE": env.gps_noise_m,
        "SIM_GPS_TAU": env.gps_noise_tau_s,
        "SIM_GPS_RATE": env.gps_rate_hz,
    }


def link_may_delay(sc: Scenario, opts: FlightOptions) -> bool:
    """Whether the bundled fake's link may drop or delay a request (a link fault in the
    scenario, or a ``SIM_LINK_*`` parameter): then lockstep lets time flow while one waits."""
    if any(f.kind in LINK_KINDS for f in sc.faults):
        return True
    return any(k.startswith("SIM_LINK") and v for k, v in opts.extra_params.items())


def pipelined(sc: Scenario, opts: FlightOptions) -> bool:
    """Whether the flight keeps a grant ahead: asked for, and not the mission baseline, whose
    runner asks MAVSDK's Mission plugin whether the mission has finished. That answer is
    MAVSDK's own state, updated as messages arrive, not the harness's inbox, so with the
    vehicle a period ahead it would depend on the threads' timing."""
    return opts.lockstep and opts.pipeline and sc.mission.control != ControlMode.MISSION


def launch_options(sc: Scenario, opts: FlightOptions, recorder: RunRecorder) -> LaunchOptions:
    seed = sc.environment.seed if opts.seed is None else opts.seed
    timeline = timeline_entries(sc)  # the at_s faults; the fake runs them in sim time
    return LaunchOptions(
        lockstep=opts.lockstep,
        sim_speed=opts.sim_speed if not opts.lockstep else 1.0,
        seed=seed,
        home=(sc.a1.lat_deg, sc.a1.lon_deg, sc.a1.alt_m),
        params={**sim_params(sc), **opts.extra_params},
        truth_log=recorder.truth_path,
        tlog=recorder.tlog_path,
        stderr_log=recorder.fake_log_path,
        faults=timeline,
        gcs=opts.gcs_url,
    )


async def fly(sc: Scenario, opts: FlightOptions) -> FlightOutcome:
    """Fly ``sc``; never raises for a mission failure (see ``outcome.result``). A fault the
    fault engine cannot fire raises ``ScenarioError`` before anything is launched."""
    plan_faults(sc)
    wall0 = time.monotonic()
    rec = RunRecorder(opts.run_dir, opts.fake_logs_dir)
    ap: LaunchedAutopilot | None = None
    if opts.connect_url is None:
        try:
            ap = launch(launch_options(sc, opts, rec))
        except LaunchError as e:
            rec.close()
            result = MissionResult(ExitStatus.STAGE_FAILED, Stage.CONNECT, f"fake autopilot: {e}")
            return _finish(sc, opts, rec, result, None, time.monotonic() - wall0)
        url = ap.mavsdk_url
    else:
        url = opts.connect_url
    lockstep = ap is not None and opts.lockstep
    drone = Drone(
        opts.sim_speed if ap else 1.0,
        on_status=lambda t, text: rec.event(t, "status", text=text),
        lockstep=lockstep,
        pipeline=pipelined(sc, opts),
    )
    drone.requests_need_time = lockstep and link_may_delay(sc, opts)
    if ap is not None:
        drone.vehicle_exit = ap.exit_reason
    drone.on_command_retry = lambda t, what: rec.event(t, "command_retry", request=what)
    if opts.hooks:
        hooks = opts.hooks(sc, drone, rec)
    elif any(f.at_s is None or ap is None for f in sc.faults):
        # Stage/along-track faults (and, on an external vehicle, timed ones) go through MAVSDK.
        hooks = ScenarioFaults(sc, drone, rec, timed=ap is None)
    else:
        hooks = None
    runner = MissionRunner(sc, drone, url, rec, opts.progress, hooks)
    cancelled = False
    try:
        result = await runner.run()
    except asyncio.CancelledError:
        result, cancelled = runner.result, True
    finally:
        await drone.close()
        if ap:
            ap.stop()
        rec.close()
    outcome = _finish(
        sc, opts, rec, result, ap, time.monotonic() - wall0, drone.request_timeout_wall_s
    )
    if cancelled:
        raise asyncio.CancelledError
    return outcome


METRIC_COLUMNS = {
    False: ("t", "lat", "lon", "alt", "roll", "pitch"),  # truth.csv
    True: ("t", "lat", "lon", "alt", "roll_deg", "pitch_deg"),  # telemetry.csv, in degrees
}
"""The columns ``_metrics`` reads (by ``deg``): only they are parsed, and only junk in them
makes a row skipped."""


def _metrics(sc: Scenario, path: Path, result: MissionResult, deg: bool) -> FlightMetrics | None:
    """The metrics of truth.csv (``deg`` False) or telemetry.csv (True) at ``path``."""
    data = read_csv_columns(path, columns=METRIC_COLUMNS[deg])
    st = result.stage_times
    if not data or "track" not in st or "t" not in data:
        return None
    t = data["t"]
    t0, t1 = st["track"]
    if not math.isfinite(t1):
        t1 = float(t[-1])
    mask = (t >= t0) & (t <= t1) & np.isfinite(data["lat"])
    if not mask.any():
        return None
    # Where the vehicle came to rest after tracking: the end of the hold at A2.
    rest_t = st.get("hold", [t1, t1])[1]
    rest_t = rest_t if math.isfinite(rest_t) else t1
    valid = np.isfinite(data["lat"]) & (t <= rest_t)
    i = int(np.nonzero(valid)[0][-1])
    scale = math.pi / 180.0 if deg else 1.0
    roll = data["roll_deg" if deg else "roll"] * scale
    pitch = data["pitch_deg" if deg else "pitch"] * scale
    alt = data["alt"]
    return compute_metrics(
        sc.frame, t, data["lat"], data["lon"], alt, roll, pitch, mask,
        float(data["lat"][i]), float(data["lon"][i]),
        {k: v[0] for k, v in st.items()}, speed_m_s=sc.mission.speed_m_s,
    )  # fmt: skip


def versions() -> dict[str, str]:
    """The versions a run's summary records (a copy: looked up once a process, 10 ms)."""
    return dict(_versions())


@functools.cache
def _versions() -> dict[str, str]:
    out = {"python": platform.python_version()}
    for pkg in ("sitl-harness", "mavsdk", "pymavlink", "numpy", "pymap3d"):
        try:
            out[pkg] = metadata.version(pkg)
        except metadata.PackageNotFoundError:
            out[pkg] = "?"
    return out


def _finish(sc, opts, rec, result, ap, wall_s, request_timeout_s=None) -> FlightOutcome:
    if rec.errors and result.ok:  # the flight went well, its records did not
        result.status, result.reason = ExitStatus.RECORDS_FAILED, f"records: {rec.unwritten()}"
    truth = seen = None
    if rec.dir is not None:
        if rec.truth_path and rec.truth_path.exists():
            truth = _metrics(sc, rec.truth_path, result, deg=False)
        tel = rec.dir / "telemetry.csv"
        if tel.exists():
            seen = _metrics(sc, tel, result, deg=True)
    summary = {
        "scenario": sc.name,
        "source": str(sc.source) if sc.source else None,
        "parameters": sc.to_dict(),
        "seed": sc.environment.seed if opts.seed is None else opts.seed,
        "sim_speed_requested": format_speed(opts.sim_speed) if opts.connect_url is None else None,
        "lockstep": ap is not None and opts.lockstep,
        "pipeline": ap is not None and pipelined(sc, opts),
        "connect_url": opts.connect_url,
        "versions": versions(),
        "outcome": result.status.value,
        "ok": result.ok,
        "failed_stage": result.stage.value if result.stage else None,
        "reason": result.reason,
        "stage_times": result.stage_times,
        "achieved_speed_factor": result.achieved_speed,
        "mavsdk_request_timeout_wall_s": request_timeout_s,  # per send (Drone.connect)
        "wall_time_s": wall_s,
        "gps_transitions": result.gps_transitions,
        "metrics_truth": truth.to_dict() if truth else None,
        "metrics_seen": seen.to_dict() if seen else None,
    }
    summary["unwritten"] = dict(rec.errors)
    if not rec.write_summary(summary):
        summary["unwritten"] = dict(rec.errors)
    return FlightOutcome(sc, result, truth, seen, rec.dir, summary, wall_s)
