"""``sitl-harness``: fly a mission at any coordinates, run scenario files, report Table I.

Commands (``--help`` on each; full reference in ``docs/cli.md``)::

    sitl-harness fly --from LAT,LON --to LAT,LON [--alt M] [--speed-mps V] [--law L]
                     [--control attitude|velocity] [--sim-speed X] [--seed N] [--wind VN,VE[,G]]
                     [--connect URL] [--connect-timeout S] [--out DIR] [--quiet] [--json]
    sitl-harness scenario list [--json]
    sitl-harness scenario run NAME|FILE... | --all   [the same overrides] [--format F]
    sitl-harness report RUN_DIR... [--format text|markdown|json] [--metrics truth|seen]
    sitl-harness export RUN_DIR... [--no-plots]

Exit codes: 0 success, 1 a mission failed (stage and reason printed), 2 bad input (one line on
stderr, nothing launched), 130 interrupted. Every input is validated before the fake autopilot
is launched or a run directory is created.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import datetime as _dt
import errno
import json
import math
import os
import re
import signal
import socket
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from fake_autopilot import simspeed

from . import argtypes

EXIT_OK, EXIT_FAILED, EXIT_USAGE, EXIT_INTERRUPTED = 0, 1, 2, 130
PROG = "sitl-harness"

MIN_LINE_LENGTH_M = 1.0
DEFAULT_SIM_SPEED = simspeed.HARNESS_DEFAULT

# Battery range (see battery_range_m and docs/cli.md).
BATTERY_RESERVE = 0.20  # land with >= 20 % of the usable capacity left (PX4 BAT_LOW_THR 15 %)
TAKEOFF_SPEED_M_S = 1.5  # MPC_TKO_SPEED
LAND_SPEED_M_S = 0.7  # MPC_LAND_SPEED (the whole descent, conservatively)
GROUND_MARGIN_S = 60.0  # settling at A1 and A2, turns, the approach: airborne time off the line

_URL_RE = re.compile(r"^(?P<scheme>[a-z_]+)://(?P<rest>.*)$")
_NET_SCHEMES = ("udpin", "udpout", "udp", "tcpin", "tcpout", "tcp")
_LISTEN_SCHEMES = ("udpin", "udp", "tcpin")
_SERIAL_SCHEMES = ("serial", "serial_flowcontrol")
LOOPBACK = "127.0.0.1"
_NEG_VALUE = re.compile(r"^-(\d|\.\d|nan|inf)", re.IGNORECASE)


class UsageError(Exception):
    """Bad input: printed as one line, exit code 2."""


class _Parser(argparse.ArgumentParser):
    """argparse with one-line errors (no usage block) raised as :class:`UsageError`."""

    def error(self, message: str):  # type: ignore[override]
        raise UsageError(f"{message} (see '{self.prog} --help')")


# --- connection URLs ----------------------------------------------------------------------------


@dataclass(frozen=True)
class ConnectUrl:
    url: str
    scheme: str
    host: str = ""
    port: int = 0
    device: str = ""

    @property
    def listens(self) -> bool:
        return self.scheme in _LISTEN_SCHEMES

    @property
    def udp(self) -> bool:
        return self.scheme.startswith("udp")


def parse_connect_url(url: str) -> ConnectUrl:
    """Check a MAVSDK connection URL's syntax (``udpin://HOST:PORT``, ``udpout://HOST:PORT``,
    ``tcpin://``, ``tcpout://``, ``serial:///dev/X[:BAUD]``); raises :class:`UsageError`."""
    m = _URL_RE.match(url.strip())
    hint = (
        "expected udpin://HOST:PORT, udpout://HOST:PORT, tcpout://HOST:PORT or serial:///dev/X:BAUD"
    )
    if not m:
        raise UsageError(f"--connect {url}: malformed URL; {hint}")
    scheme, rest = m["scheme"], m["rest"]
    if scheme in _SERIAL_SCHEMES:
        device = rest.rsplit(":", 1)[0] if ":" in rest else rest
        if not device or not Path(device).exists():
            raise UsageError(f"--connect {url}: serial device {device or '?'} does not exist")
        return ConnectUrl(url, scheme, device=device)
    if scheme not in _NET_SCHEMES:
        raise UsageError(f"--connect {url}: unknown scheme {scheme!r}; {hint}")
    host, sep, port_text = rest.rpartition(":")
    if not sep or not port_text.isdigit():
        raise UsageError(f"--connect {url}: expected HOST:PORT after {scheme}://")
    port = int(port_text)
    if not 1 <= port <= 65535:
        raise UsageError(f"--connect {url}: port {port} is outside 1..65535")
    if not host and scheme not in ("udp", "udpin"):
        raise UsageError(f"--connect {url}: missing host")
    # No host (udpin://:14540): this machine only; listening on every interface is asked for
    # with udpin://0.0.0.0:PORT.
    return ConnectUrl(url, scheme, host=host or LOOPBACK, port=port)


def check_port_free(cu: ConnectUrl) -> None:
    """For a listening URL, fail now (exit 2) if something else holds the port."""
    if not cu.listens:
        return
    kind = socket.SOCK_DGRAM if cu.udp else socket.SOCK_STREAM
    with socket.socket(socket.AF_INET, kind) as s:
        try:
            s.bind((cu.host, cu.port))
        except OSError as e:
            if e.errno == errno.EADDRINUSE:
                raise UsageError(
                    f"--connect {cu.url}: port {cu.port} is already in use "
                    "(another ground station, harness or PX4 instance?)"
                ) from None
            raise UsageError(f"--connect {cu.url}: cannot listen on {cu.host}:{cu.port}: "
                             f"{e.strerror or e}") from None  # fmt: skip


# --- battery range ------------------------------------------------------------------------------


def battery_range_m(
    speed_m_s: float,
    altitude_m: float,
    wind_m_s: float = 0.0,
    hold_s: float = 2.0,
    reserve: float = BATTERY_RESERVE,
) -> float:
    """The longest line the bundled vehicle can fly on one battery, in metres.

    From ``fake_autopilot.vehicle.QuadParams`` and its ``Battery`` model (the 4S 5000 mAh pack,
    80 % usable, ~300 W in hover: 11.6 min): the pack is drained first by the airborne time off
    the line at hover thrust in the wind (takeoff at 1.5 m/s, descent at 0.7 m/s, ``hold_s``
    and a 60 s margin), then at the thrust of level flight at ``speed_m_s`` into a headwind
    ``wind_m_s`` (thrust = sqrt(W^2 + drag^2)) until only ``reserve`` of the usable capacity is
    left; range = speed x that time. Forward-flight induced-power savings are not modelled, so
    the estimate is conservative.
    """
    from fake_autopilot.battery import Battery
    from fake_autopilot.vehicle import QuadParams

    p = QuadParams()
    w = p.weight_n
    hover = math.hypot(w, p.horizontal_drag_n(abs(wind_m_s)))
    cruise = math.hypot(w, p.horizontal_drag_n(speed_m_s + abs(wind_m_s)))
    bat = Battery(p)
    overhead = (
        altitude_m / TAKEOFF_SPEED_M_S + altitude_m / LAND_SPEED_M_S + hold_s + GROUND_MARGIN_S
    )
    dt = 1.0
    t = 0.0
    while t < overhead:
        bat.step(dt, hover)
        t += dt
    cruise_s = 0.0
    while bat.soc > reserve and cruise_s < 86_400.0:
        bat.step(dt, cruise)
        cruise_s += dt
    return speed_m_s * cruise_s


# --- planning: everything validated before anything starts --------------------------------------


@dataclass
class PlannedRun:
    scenario: Any  # Scenario
    run_dir: Path
    created: list[Path] = field(default_factory=list)  # directories planning made, deepest first
    lock: Any = None  # RunDirLock, held while the batch flies
    started: bool = False


@dataclass
class Plan:
    runs: list[PlannedRun]
    sim_speed: float
    seed: int | None
    connect: ConnectUrl | None
    relay: bool
    plots: bool
    argv: list[str]
    ui: Ui


def _line_check(sc, label: str) -> None:
    """A1 != A2, >= MIN_LINE_LENGTH_M apart, within the battery range."""
    length = sc.frame.length_m
    m = sc.mission
    wind = math.hypot(sc.environment.wind_north_m_s, sc.environment.wind_east_m_s)
    wind += 2.0 * sc.environment.gust_std_m_s
    dist = length + abs(m.start_offset_m)
    limit = battery_range_m(m.speed_m_s, m.altitude_m, wind, m.hold_s)
    if dist > limit:
        raise UsageError(
            f"{label}: A1->A2 is {dist:.0f} m, longer than the {limit:.0f} m the vehicle can fly "
            f"on its battery at {m.speed_m_s:g} m/s and {m.altitude_m:g} m"
            + (f" in {wind:.1f} m/s of wind" if wind else "")
            + f" (keeping a {BATTERY_RESERVE:.0%} reserve)"
        )


def _fly_gains(speed: float, tilt_max_deg: float = 30.0) -> tuple[float, float]:
    """omega, delta for a line flown with ``fly``: the flight tests' 0.5 / 0.6 rad/s where they
    satisfy the reaching condition omega + delta <= omega_max = g tan(tilt_max) / v, scaled down
    (omega <= 0.4 omega_max, delta <= 0.8 (omega_max - omega), note §4.4) at higher speeds."""
    w_max = 9.80665 * math.tan(math.radians(tilt_max_deg)) / speed
    omega = min(0.5, 0.4 * w_max)
    delta = min(0.6, 0.8 * (w_max - omega))
    return omega, delta


def _timestamp() -> str:
    return _dt.datetime.now().strftime("%Y%m%d-%H%M%S")


def _check_run_dir(path: Path) -> None:
    """A run directory may be new, empty, or a previous run (its files are replaced)."""
    from .records import LOCK_FILE, is_temp_file

    if path.exists() and not path.is_dir():
        raise UsageError(f"--out {path}: exists and is not a directory")
    if (
        path.is_dir()
        and any(p.name != LOCK_FILE and not is_temp_file(p) for p in path.iterdir())
        and not (path / "summary.json").exists()
    ):
        raise UsageError(f"--out {path}: directory is not empty and holds no previous run")
    parent = path.parent
    while not parent.exists() and parent != parent.parent:
        parent = parent.parent
    if not parent.is_dir():
        raise UsageError(f"--out {path}: {parent} exists and is not a directory")
    if not os.access(parent, os.W_OK | os.X_OK):
        raise UsageError(f"--out {path}: {parent} is not writable")


def _overrides(args: argparse.Namespace) -> dict[str, Any]:
    o: dict[str, Any] = {}
    if args.alt is not None:
        o["mission.altitude_m"] = args.alt
    if args.speed_mps is not None:
        o["mission.speed_m_s"] = args.speed_mps
    if args.law is not None:
        o["guidance.variant"] = args.law
    if args.control is not None:
        o["mission.control"] = args.control
    if args.wind is not None:
        vn, ve, gust = args.wind
        o.update({"environment.wind_north_m_s": vn, "environment.wind_east_m_s": ve,
                  "environment.gust_std_m_s": gust})  # fmt: skip
    if args.connect_timeout is not None:
        o["timeouts.connect_s"] = args.connect_timeout
    if args.max_start_distance is not None:
        o["mission.max_start_distance_m"] = args.max_start_distance
    return o


def _common_plan(args: argparse.Namespace, scenarios: list, names: list[str], argv, ui) -> Plan:
    from .scenario import ScenarioError

    connect = parse_connect_url(args.connect) if args.connect else None
    if connect:
        given = [f for f, v in (("--sim-speed", args.sim_speed), ("--seed", args.seed),
                                ("--wind", args.wind)) if v is not None]  # fmt: skip
        if given:
            verb = "applies" if len(given) == 1 else "apply"
            raise UsageError(
                f"{' and '.join(given)} only {verb} to the bundled fake autopilot, not to "
                f"--connect {connect.url}"
            )
    from .faults import plan_faults

    for sc, label in zip(scenarios, names, strict=True):
        _line_check(sc, label)
        try:
            plan_faults(sc)  # what fly() would refuse, refused before anything starts
        except ScenarioError as e:
            raise UsageError(str(e)) from None
    runs: list[PlannedRun] = []
    stamp = _timestamp()
    used: set[Path] = set()
    for sc in scenarios:
        if args.out is None:
            base = Path("runs") / f"{stamp}-{sc.name}"
        elif len(scenarios) == 1 and args.command == "fly":
            base = Path(args.out)
        else:
            base = Path(args.out) / sc.name
        path, k = base, 2
        while path in used or (args.out is None and path.exists()):
            path = base.with_name(f"{base.name}-{k}")
            k += 1
        used.add(path)
        _check_run_dir(path)
        runs.append(PlannedRun(sc, path))
    if connect:
        check_port_free(connect)
    sim_speed = args.sim_speed if args.sim_speed is not None else DEFAULT_SIM_SPEED
    from .mission import SAFE_SPEED_FACTOR

    if connect is None and sim_speed > SAFE_SPEED_FACTOR:
        ui.warn(
            f"{PROG}: warning: sim speed {sim_speed:g}x is above {SAFE_SPEED_FACTOR:g}x: MAVSDK "
            "re-sends offboard setpoints on wall time, so a stall of this process can trip the "
            "offboard-loss failsafe (measured: ~1 flight in 50 at 20x)"
        )
    return Plan(
        runs=runs,
        sim_speed=sim_speed,
        seed=args.seed,
        connect=connect,
        relay=connect is not None and connect.udp and not args.no_relay,
        plots=not args.no_plots,
        argv=argv,
        ui=ui,
    )


def _lock_run_dirs(runs: list[PlannedRun]) -> None:
    """Create each run directory and take its lock, the last check before anything starts: a
    directory another live run holds, or one that cannot be written, is refused (and what was
    made is undone)."""
    from .records import RunDirBusy, RunDirLock

    try:
        for pr in runs:
            pr.created = [d for d in (pr.run_dir, *pr.run_dir.parents) if not d.exists()]
            where = pr.run_dir
            try:
                pr.run_dir.mkdir(parents=True, exist_ok=True)
                pr.lock = RunDirLock(pr.run_dir)
            except RunDirBusy as e:
                raise UsageError(f"--out {pr.run_dir}: {e.strerror}") from None
            except OSError as e:
                where = Path(e.filename) if e.filename else where
                if not where.is_dir():
                    where = where.parent
                raise UsageError(
                    f"--out {pr.run_dir}: {where} is not writable ({e.strerror or e})"
                ) from None
    except UsageError:
        for pr in runs:
            _unplan(pr)
        raise


def _unplan(pr: PlannedRun) -> None:
    """Undo what planning made for a run that is not flown (a refused plan, a batch stopped
    before it): the lock and the directories it created; nothing of a previous run."""
    if pr.lock is not None:
        pr.lock.release(remove=True)
        pr.lock = None
    for d in pr.created:  # deepest first; only if empty
        with contextlib.suppress(OSError):
            d.rmdir()


# --- output -------------------------------------------------------------------------------------


class Ui:
    """Where text goes: results on stdout, progress and errors on stderr. Progress only on a
    terminal (and never with --quiet or --json), redrawn at most 10 times a wall second."""

    def __init__(self, quiet: bool = False, as_json: bool = False) -> None:
        self.quiet = quiet
        self.json = as_json
        self.live = sys.stderr.isatty() and not quiet and not as_json
        self._last = 0.0
        self._stage: str | None = None
        self._width = 0
        self.name = ""

    def out(self, text: str = "") -> None:
        if not self.quiet and not self.json:
            self.clear()
            print(text, flush=True)

    def warn(self, text: str) -> None:
        if not self.quiet and not self.json:
            self.err(text)

    def err(self, text: str) -> None:
        self.clear()
        print(text, file=sys.stderr, flush=True)

    def clear(self) -> None:
        if self.live and self._width:
            sys.stderr.write("\r" + " " * self._width + "\r")
            sys.stderr.flush()
            self._width = 0

    def progress(self, p) -> None:
        if not self.live:
            return
        now = time.monotonic()
        if now - self._last < 0.1 and p.stage == self._stage:
            return
        self._last, self._stage = now, p.stage
        parts = [f"{self.name}", f"{p.stage:<20}", f"t {p.t:7.1f} s"]
        if math.isfinite(p.along_pct):
            parts.append(f"along {p.along_pct:5.1f} %")
            parts.append(f"xt {p.cross_m:+.3f} m")
        if math.isfinite(p.speed_factor):
            parts.append(f"x{p.speed_factor:.1f}")
        line = "  ".join(parts)
        pad = max(0, self._width - len(line))
        sys.stderr.write("\r" + line + " " * pad)
        sys.stderr.flush()
        self._width = len(line)


class _MavsdkLog:
    """MAVSDK's own log lines go to the run's ``mavsdk.log`` instead of the terminal."""

    def __init__(self) -> None:
        self.file = None
        self._subscribed = False

    def open(self, path: Path) -> None:
        self.close()
        self.file = open(path, "a")  # noqa: SIM115 - closed in close()
        if not self._subscribed:
            from mavsdk.logging import log_subscribe

            log_subscribe(self._on_log)
            self._subscribed = True

    def _on_log(self, level, message: str, file: str | None, line: int) -> bool:
        f = self.file
        if f is not None:
            with contextlib.suppress(Exception):
                f.write(f"{time.time():.3f} {level.name} {message}\n")
                f.flush()
        return True  # handled: nothing on the terminal

    def close(self) -> None:
        f, self.file = self.file, None
        if f:
            f.close()

    def unsubscribe(self) -> None:
        self.close()
        if self._subscribed:
            from mavsdk.logging import log_unsubscribe

            with contextlib.suppress(Exception):
                log_unsubscribe()
            self._subscribed = False


def _fmt(v: Any, spec: str, unit: str = "") -> str:
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return "-"
    return f"{v:{spec}}{unit}"


def summary_lines(summary: dict[str, Any], run_dir: Path) -> list[str]:
    """The human-readable summary of one run."""
    params = summary.get("parameters") or {}
    paper = params.get("paper", {})
    mission = params.get("mission", {})
    m = summary.get("metrics_truth") or summary.get("metrics_seen") or {}
    source = "truth" if summary.get("metrics_truth") else "estimate"
    st = summary.get("stage_times") or {}
    t_end = max((v[1] for v in st.values() if math.isfinite(v[1])), default=math.nan)
    head = (
        f"{summary.get('scenario')}: {summary.get('outcome')}"
        f" (sim {_fmt(t_end, '.1f', ' s')} in {_fmt(summary.get('wall_time_s'), '.1f', ' s')} "
        f"wall, x{_fmt(summary.get('achieved_speed_factor'), '.1f')})"
    )
    a1, a2 = paper.get("a1", ["?", "?"]), paper.get("a2", ["?", "?"])
    lines = [head]
    lines.append(
        f"  line     A1 {a1[0]:.7f},{a1[1]:.7f} -> A2 {a2[0]:.7f},{a2[1]:.7f}  "
        f"at {mission.get('altitude_m', 0):g} m, {mission.get('speed_m_s', 0):g} m/s, "
        f"{mission.get('control')}, {params.get('guidance', {}).get('variant')}"
    )
    if m:
        lines.append(
            f"  {source:<8} D eq.(4) {_fmt(m.get('setting_distance_m'), '.3f', ' m')}, actual "
            f"{_fmt(m.get('actual_distance_m'), '.3f', ' m')}, orbital error "
            f"{_fmt(m.get('orbital_error_pct'), '.2f', ' %')}, rest "
            f"{_fmt(m.get('final_error_m'), '.3f', ' m')} from A2"
        )
        lines.append(
            f"           cross-track RMSE {_fmt(m.get('cross_track_rmse_m'), '.3f', ' m')}, max "
            f"{_fmt(m.get('cross_track_max_m'), '.3f', ' m')}; RMSE La "
            f"{_fmt(m.get('rmse_la_time_deg'), '.2e')} deg "
            f"({_fmt(m.get('rmse_la_time_m'), '.3f', ' m')}), Lo "
            f"{_fmt(m.get('rmse_lo_time_deg'), '.2e')} deg "
            f"({_fmt(m.get('rmse_lo_time_m'), '.3f', ' m')}) (time pairing)"
        )
        lines.append(
            f"           max roll {_fmt(m.get('max_roll_deg'), '.1f', ' deg')}, max pitch "
            f"{_fmt(m.get('max_pitch_deg'), '.1f', ' deg')}, tracking "
            f"{_fmt(m.get('tracking_duration_s'), '.1f', ' s')}"
        )
    if st:
        stages = "  ".join(
            f"{k} {v[1] - v[0]:.1f}" for k, v in st.items() if math.isfinite(v[1] - v[0])
        )
        lines.append(f"  stages   {stages} (s)")
    if not summary.get("ok"):
        lines.append(f"  FAILED   at stage {summary.get('failed_stage')}: {summary.get('reason')}")
    lines.append(f"  run      {run_dir}")
    return lines


# --- flying -------------------------------------------------------------------------------------


@dataclass
class RunResult:
    run: PlannedRun
    summary: dict[str, Any]
    ok: bool
    connect_failed: bool = False


def _preliminary_summary(pr: PlannedRun, plan: Plan) -> dict[str, Any]:
    from .mission import versions

    sc = pr.scenario
    return {
        "scenario": sc.name,
        "source": str(sc.source) if sc.source else None,
        "parameters": sc.to_dict(),
        "seed": sc.environment.seed if plan.seed is None else plan.seed,
        "sim_speed_requested": None if plan.connect else plan.sim_speed,
        "connect_url": plan.connect.url if plan.connect else None,
        "versions": versions(),
        "outcome": "running",
        "ok": False,
        "failed_stage": None,
        "reason": "the mission has not ended (a run killed mid-flight keeps this summary)",
        "started": _dt.datetime.now().isoformat(timespec="seconds"),
        "command": [PROG, *plan.argv],
    }


def _remove_run_dir(pr: PlannedRun) -> None:
    """Undo a run directory (and the parents this run created) after a refused connection."""
    from .records import clear_run_files, is_temp_file

    with contextlib.suppress(OSError):
        clear_run_files(pr.run_dir)
        for leftover in pr.run_dir.iterdir():
            if is_temp_file(leftover):
                leftover.unlink()
    _unplan(pr)


async def _fly_one(pr: PlannedRun, plan: Plan, mlog: _MavsdkLog) -> RunResult:
    from .mission import FlightOptions, fly
    from .records import RelayError, TlogRelay, clear_run_files, write_json_atomic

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
                _remove_run_dir(pr)
                raise UsageError(f"--connect {plan.connect.url}: {e}") from None
            url = relay.mavsdk_url
    ui.name = sc.name
    opts = FlightOptions(
        sim_speed=plan.sim_speed, seed=plan.seed, connect_url=url, run_dir=run_dir,
        progress=ui.progress,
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
        _remove_run_dir(pr)
        return RunResult(pr, summary, False, connect_failed=True)
    write_json_atomic(run_dir / "summary.json", summary)
    try:
        from .export import export_run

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
        return UsageError(f"--connect {url}: port {plan.connect.port} is already in use")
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
    with contextlib.suppress(NotImplementedError, RuntimeError):
        loop.add_signal_handler(signal.SIGTERM, task.cancel)
    mlog = _MavsdkLog()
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
    """After a second Ctrl-C (asyncio.run raised KeyboardInterrupt): a run whose summary still
    says ``running`` is marked cancelled."""
    from .records import write_json_atomic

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


def _execute(plan: Plan) -> tuple[list[RunResult], int]:
    # Ctrl-C / kill -INT cancel the flight (the vehicle is landed first), also when this process
    # was started with SIGINT ignored (a background job of a non-interactive shell).
    _lock_run_dirs(plan.runs)
    old_sigint = signal.signal(signal.SIGINT, signal.default_int_handler)
    try:
        results, interrupted = asyncio.run(_fly_all(plan))
    except KeyboardInterrupt:
        _mark_interrupted(plan, [])
        return [], EXIT_INTERRUPTED
    finally:
        if old_sigint is not None:
            signal.signal(signal.SIGINT, old_sigint)
        for pr in plan.runs:
            if not pr.started:
                _unplan(pr)
            elif pr.lock is not None:
                pr.lock.release()  # the lock file stays: removing it could race a waiter
                pr.lock = None
    if interrupted:
        return results, EXIT_INTERRUPTED
    code = EXIT_OK if all(r.ok for r in results) else EXIT_FAILED
    return results, code


def _pick_metrics(summary: dict[str, Any], metrics: str | None) -> dict[str, Any] | None:
    """``truth`` / ``seen`` as asked; by default truth, or what the runner saw for a run
    without ground truth (an external vehicle)."""
    if metrics is None:
        m = summary.get("metrics_truth") or summary.get("metrics_seen")
    else:
        m = summary.get(f"metrics_{metrics}")
    return m if isinstance(m, dict) else None


def _report_rows(results: list[RunResult], metrics: str | None = None):
    from .report import ReportRow

    rows = []
    for r in results:
        s = r.summary
        m = _pick_metrics(s, metrics)
        err = None if r.ok else f"{s.get('outcome')} at {s.get('failed_stage')}: {s.get('reason')}"
        rows.append(ReportRow(r.run.scenario, m, err))
    return rows


# --- commands -----------------------------------------------------------------------------------


def cmd_fly(args: argparse.Namespace, argv: list[str]) -> int:
    from .mission import line_scenario
    from .scenario import ScenarioError

    ui = Ui(args.quiet, args.json)
    a1, a2 = args.from_, args.to
    if a1 == a2:
        raise UsageError(f"--from and --to are the same point ({a1[0]:g},{a1[1]:g})")
    from .geo import GeoPoint, TrackFrame

    length = TrackFrame(GeoPoint(*a1), GeoPoint(*a2)).length_m
    if length < MIN_LINE_LENGTH_M:
        raise UsageError(
            f"--from and --to are {length:.3f} m apart; the line must be at least "
            f"{MIN_LINE_LENGTH_M:g} m long"
        )
    speed = args.speed_mps if args.speed_mps is not None else 2.0
    omega, delta = _fly_gains(speed)
    env: dict[str, Any] = {}
    if args.wind:
        env = dict(zip(("wind_north_m_s", "wind_east_m_s", "gust_std_m_s"), args.wind,
                       strict=True))  # fmt: skip
    sections: dict[str, dict[str, Any]] = {
        "guidance": {"omega_rad_s": omega, "delta_rad_s": delta,
                     "variant": args.law or "soft_landing"},
    }  # fmt: skip
    if env:
        sections["environment"] = env
    if args.connect_timeout is not None:
        sections["timeouts"] = {"connect_s": args.connect_timeout}
    if args.max_start_distance is not None:
        sections["mission"] = {"max_start_distance_m": args.max_start_distance}
    try:
        sc = line_scenario(
            a1, a2, args.name,
            altitude_m=args.alt if args.alt is not None else 5.0,
            speed_m_s=speed, control=args.control or "velocity", **sections,
        )  # fmt: skip
    except ScenarioError as e:
        raise UsageError(str(e)) from None
    plan = _common_plan(args, [sc], ["--from/--to"], argv, ui)
    results, code = _execute(plan)
    if args.json and results:
        s = dict(results[0].summary)
        s["exit_code"] = code
        print(json.dumps(s, indent=2, default=str))
    return code


def _load_named(names: list[str], use_all: bool) -> list:
    from .scenario import ScenarioError, find_scenarios, load_scenario, resolve_scenario

    if use_all and names:
        raise UsageError("scenario run: give scenario names or --all, not both")
    if not use_all and not names:
        raise UsageError("scenario run: give one or more scenario names or files, or --all")
    paths = list(find_scenarios().values()) if use_all else []
    if use_all and not paths:
        raise UsageError("scenario run --all: no scenario files found")
    out = []
    try:
        for name in names:
            paths.append(resolve_scenario(name))
        for p in paths:
            out.append(load_scenario(p))
    except ScenarioError as e:
        raise UsageError(str(e)) from None
    return out


def cmd_scenario_run(args: argparse.Namespace, argv: list[str]) -> int:
    from .report import build_report, render_report
    from .scenario import ScenarioError

    ui = Ui(args.quiet, args.json)
    scenarios = _load_named(args.names, args.all)
    ov = _overrides(args)
    if ov:
        try:
            scenarios = [sc.with_overrides(**ov) for sc in scenarios]
        except ScenarioError as e:
            raise UsageError(str(e)) from None
    labels = [sc.source.name if sc.source else sc.name for sc in scenarios]
    plan = _common_plan(args, scenarios, labels, argv, ui)
    results, code = _execute(plan)
    rows = _report_rows(results, args.metrics)
    if args.json:
        print(json.dumps({"exit_code": code, "runs": [r.summary for r in results],
                          "report": build_report(rows) if rows else None},
                         indent=2, default=str))  # fmt: skip
    elif rows and not args.quiet:
        ui.out()
        ui.out(render_report(rows, args.format).rstrip("\n"))
    failed = [r for r in results if not r.ok]
    if failed and not args.json:
        ui.err(f"{PROG}: {len(failed)} of {len(plan.runs)} missions failed: "
               + ", ".join(str(r.summary.get("scenario")) for r in failed))  # fmt: skip
    return code


def cmd_scenario_list(args: argparse.Namespace, argv: list[str]) -> int:
    from .scenario import ScenarioError, find_scenarios, load_scenario

    found = find_scenarios()
    items = []
    for name, path in found.items():
        try:
            sc = load_scenario(path)
            items.append({
                "name": name, "path": str(path), "length_m": round(sc.frame.length_m, 3),
                "altitude_m": sc.mission.altitude_m, "speed_m_s": sc.mission.speed_m_s,
                "control": sc.mission.control.value, "law": sc.guidance.variant.value,
                "faults": len(sc.faults), "description": sc.description, "error": None,
            })  # fmt: skip
        except ScenarioError as e:
            items.append({"name": name, "path": str(path), "error": str(e)})
    if args.json:
        print(json.dumps(items, indent=2))
        return EXIT_OK
    if not items:
        print("no scenario files found (see scenarios/README.md)")
        return EXIT_OK
    w = max(len(i["name"]) for i in items)
    print(f"{'name':<{w}}  {'line':>9}  {'alt':>5}  {'speed':>7}  {'control':<8}  "
          f"{'law':<14}  description")  # fmt: skip
    for i in items:
        if i["error"]:
            print(f"{i['name']:<{w}}  INVALID: {i['error']}")
            continue
        print(f"{i['name']:<{w}}  {i['length_m']:>7.2f} m  {i['altitude_m']:>3g} m  "
              f"{i['speed_m_s']:>3g} m/s  {i['control']:<8}  {i['law']:<14}  "
              f"{i['description']}")  # fmt: skip
    return EXIT_OK


def _expand_run_dir(text: str) -> list[Path]:
    """A run directory, or a directory holding run directories (all of them); raises
    :class:`UsageError`."""
    p = Path(text)
    if not p.is_dir():
        raise UsageError(f"{text}: no such run directory")
    if (p / "summary.json").is_file():
        return [p]
    try:
        children = sorted(c for c in p.iterdir() if (c / "summary.json").is_file())
    except OSError as e:
        raise UsageError(f"{text}: cannot list: {e.strerror or e}") from None
    if not children:
        raise UsageError(f"{text}: not a run directory (no summary.json in it or below it)")
    return children


def _each_run_dir(paths: list[str], work) -> int:
    """Call ``work(run_dir)`` for every run directory named; a bad one is reported (one line)
    and skipped, the others are still done. The exit code: 0, or 2 if any input was bad, or 1
    if the file system refused something."""
    code = EXIT_OK
    for text in paths:
        try:
            dirs = _expand_run_dir(text)
        except UsageError as e:
            print(f"{PROG}: error: {e}", file=sys.stderr, flush=True)
            code = max(code, EXIT_USAGE)
            continue
        for d in dirs:
            try:
                work(d)
            except UsageError as e:
                print(f"{PROG}: error: {e}", file=sys.stderr, flush=True)
                code = max(code, EXIT_USAGE)
            except OSError as e:  # e.g. a read-only run directory for export
                where = e.filename or d
                print(f"{PROG}: error: {d}: cannot write {where}: {e.strerror or e}",
                      file=sys.stderr, flush=True)  # fmt: skip
                code = EXIT_USAGE if code == EXIT_USAGE else EXIT_FAILED
    return code


def cmd_report(args: argparse.Namespace, argv: list[str]) -> int:
    from .export import ExportError, load_summary, scenario_from_summary
    from .report import ReportRow, render_report

    rows = []

    def add_row(d: Path) -> None:
        try:
            s = load_summary(d)
            sc = scenario_from_summary(s, str(d / "summary.json"))
        except ExportError as e:
            raise UsageError(str(e)) from None
        err = None
        if s.get("outcome") == "running":
            err = "incomplete run (killed mid-flight?)"
        elif not s.get("ok"):
            err = f"{s.get('outcome')} at {s.get('failed_stage')}: {s.get('reason')}"
        rows.append(ReportRow(sc, _pick_metrics(s, args.metrics), err))

    code = _each_run_dir(args.run_dirs, add_row)
    if rows:
        print(render_report(rows, args.format).rstrip("\n"))
    return code


def cmd_export(args: argparse.Namespace, argv: list[str]) -> int:
    from .export import ExportError, export_run

    def export(d: Path) -> None:
        try:
            files = export_run(d, plots=not args.no_plots)
        except ExportError as e:
            raise UsageError(str(e)) from None
        print(f"{d}: " + ", ".join(p.name for p in files.values()), flush=True)

    return _each_run_dir(args.run_dirs, export)


# --- the parser ---------------------------------------------------------------------------------


_FLIGHT_EPILOG = """\
exit codes: 0 success, 1 mission failed (stage and reason printed), 2 bad input, 130 interrupted.
Negative coordinates: --from -33.86,151.21 works (or --from=-33.86,151.21)."""


def _add_flight_options(p: argparse.ArgumentParser, fly_defaults: bool) -> None:
    keep = "" if fly_defaults else " (default: the scenario's)"
    g = p.add_argument_group("mission")
    g.add_argument(
        "--alt",
        type=argtypes.altitude,
        metavar="M",
        help=f"altitude above home, (0, {argtypes.ALTITUDE_CEILING_M:g}] m"
        + (" (default 5)" if fly_defaults else keep),
    )
    g.add_argument(
        "--speed-mps",
        type=argtypes.speed,
        metavar="V",
        help=f"ground speed along the line, (0, {argtypes.MAX_SPEED_M_S:g}] m/s"
        + (" (default 2)" if fly_defaults else keep),
    )
    g.add_argument(
        "--law",
        choices=("paper", "boundary_layer", "soft_landing"),
        help="guidance law variant (docs/guidance-law.md §4)"
        + (" (default soft_landing)" if fly_defaults else keep),
    )
    g.add_argument(
        "--control",
        choices=("attitude", "velocity"),
        help="offboard interface" + (" (default velocity)" if fly_defaults else keep),
    )
    g = p.add_argument_group("vehicle")
    g.add_argument(
        "--sim-speed",
        type=argtypes.sim_speed,
        metavar="X",
        help=f"sim speed factor of the bundled fake autopilot (default {DEFAULT_SIM_SPEED:g})",
    )
    g.add_argument(
        "--seed",
        type=argtypes.seed,
        metavar="N",
        help="seed of every random source of the fake autopilot"
        + (" (default 0)" if fly_defaults else keep),
    )
    g.add_argument(
        "--wind",
        type=argtypes.wind,
        metavar="VN,VE[,GUST]",
        help="steady wind toward north/east and gust 1-sigma, m/s (fake only)",
    )
    g.add_argument(
        "--connect",
        metavar="URL",
        help="fly an external MAVLink vehicle instead of the bundled fake, e.g. PX4 "
        "SITL: udpin://0.0.0.0:14540 (udpin://:PORT listens on loopback only)",
    )
    g.add_argument(
        "--connect-timeout",
        type=argtypes.timeout,
        metavar="S",
        help="how long to wait for the vehicle to answer (at least 5 wall s; default 30 sim s)",
    )
    g.add_argument(
        "--max-start-distance",
        type=argtypes.start_distance,
        metavar="M",
        help="refuse to start if A1 is further than this from the vehicle (m; default 100, "
        "the scenario's mission.max_start_distance_m); the transit to A1 must still end within "
        "the climb timeout (timeouts.climb_s, 30 sim s by default)",
    )
    g.add_argument(
        "--no-relay",
        action="store_true",
        help="with a UDP --connect: let MAVSDK talk to the vehicle directly (no "
        "flight.tlog is recorded)",
    )
    g = p.add_argument_group("output")
    g.add_argument(
        "--out",
        metavar="DIR",
        help="run directory (fly) or parent of one directory per scenario "
        "(scenario run); default runs/<timestamp>-<name>/",
    )
    g.add_argument("--no-plots", action="store_true", help="skip the PNG plots")
    g.add_argument(
        "--quiet",
        "-q",
        action="store_true",
        help="print nothing but errors (the exit code tells the outcome)",
    )
    g.add_argument("--json", action="store_true", help="print the result as JSON on stdout")


def build_parser() -> argparse.ArgumentParser:
    p = _Parser(
        prog=PROG,
        description="Fly a quadrotor along a line A1->A2 with the sliding-mode guidance law, "
        "through MAVSDK, against the bundled fake PX4 autopilot or an external vehicle; keep "
        "the records; compare with the paper's Table I.",
        epilog=_FLIGHT_EPILOG,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    sub = p.add_subparsers(dest="command", metavar="COMMAND", required=True)

    fly = sub.add_parser("fly", help="fly one line A1->A2 at any coordinates",
                         description="Launch the bundled fake autopilot with home at A1 (or "
                         "attach to --connect URL), fly A1->A2, write the run directory, print "
                         "the summary.", epilog=_FLIGHT_EPILOG,
                         formatter_class=argparse.RawDescriptionHelpFormatter)  # fmt: skip
    fly.add_argument(
        "--from",
        dest="from_",
        type=argtypes.latlon,
        required=True,
        metavar="LAT,LON",
        help="A1, decimal degrees",
    )
    fly.add_argument(
        "--to", type=argtypes.latlon, required=True, metavar="LAT,LON", help="A2, decimal degrees"
    )
    fly.add_argument(
        "--name",
        type=argtypes.run_name,
        default="fly",
        help="name of the flight, part of the run directory's name (default: fly)",
    )
    _add_flight_options(fly, fly_defaults=True)
    fly.set_defaults(func=cmd_fly)

    sc = sub.add_parser(
        "scenario",
        help="list or run scenario files",
        description="Scenario files: scenarios/*.toml (scenarios/README.md).",
    )
    scsub = sc.add_subparsers(dest="scenario_command", metavar="ACTION", required=True)
    ls = scsub.add_parser(
        "list",
        help="list the known scenarios",
        description="List the scenario files found (scenarios/README.md).",
    )
    ls.add_argument("--json", action="store_true", help="as JSON")
    ls.set_defaults(func=cmd_scenario_list)
    run = scsub.add_parser("run", help="fly scenarios and print the Table I comparison",
                           description="Fly each scenario in turn (validated first, all of "
                           "them), then print the Table I side-by-side.", epilog=_FLIGHT_EPILOG,
                           formatter_class=argparse.RawDescriptionHelpFormatter)  # fmt: skip
    run.add_argument("names", nargs="*", metavar="NAME|FILE", help="scenario names or files")
    run.add_argument("--all", action="store_true", help="every scenario 'scenario list' shows")
    run.add_argument(
        "--format",
        choices=("text", "markdown", "json"),
        default="text",
        help="format of the final table (default text)",
    )
    run.add_argument(
        "--metrics",
        choices=("truth", "seen"),
        help="score from ground truth or from what the runner saw (default: truth, or seen "
        "for a run without ground truth, e.g. an external vehicle)",
    )
    _add_flight_options(run, fly_defaults=False)
    run.set_defaults(func=cmd_scenario_run)

    rep = sub.add_parser(
        "report",
        help="Table I side-by-side for finished runs",
        description="The paper's Table I beside the given runs. A directory "
        "holding run directories (e.g. runs/paper) stands for all of them.",
    )
    rep.add_argument("run_dirs", nargs="+", metavar="RUN_DIR")
    rep.add_argument(
        "--format",
        choices=("text", "markdown", "json"),
        default="text",
        help="output format (default text)",
    )
    rep.add_argument(
        "--metrics",
        choices=("truth", "seen"),
        help="score from ground truth or from what the runner saw (default: truth, or seen "
        "for a run without ground truth, e.g. an external vehicle)",
    )
    rep.set_defaults(func=cmd_report)

    exp = sub.add_parser("export", help="(re)build table.csv, track.geojson and the plots",
                         description="Rebuild a run's end products from its live files; works "
                         "on a run killed mid-flight.")  # fmt: skip
    exp.add_argument("run_dirs", nargs="+", metavar="RUN_DIR")
    exp.add_argument("--no-plots", action="store_true", help="skip the PNG plots")
    exp.set_defaults(func=cmd_export)

    from .soak import add_soak_parser  # the soak runner lives in its own module

    add_soak_parser(sub)
    return p


_VALUE_OPTIONS = ("--from", "--to", "--wind", "--alt", "--speed-mps", "--sim-speed", "--seed",
                  "--connect-timeout", "--max-start-distance")  # fmt: skip


def _takes_value(option: str) -> bool:
    """``option`` is one of ``_VALUE_OPTIONS`` or an abbreviation of exactly one of them (argparse
    accepts unique prefixes: ``--fro``)."""
    if not option.startswith("--") or "=" in option or len(option) < 3:
        return False
    return sum(o.startswith(option) for o in _VALUE_OPTIONS) == 1 or option in _VALUE_OPTIONS


def _join_negative_values(argv: list[str]) -> list[str]:
    """``--from -33.9,151.2`` -> ``--from=-33.9,151.2`` (argparse would take ``-33.9,151.2``
    for an option): a negative number or coordinate pair after an option that takes a value is
    that option's value, never an option. Everything after ``--`` is left alone."""
    out: list[str] = []
    i = 0
    while i < len(argv):
        a = argv[i]
        if a == "--":
            out.extend(argv[i:])
            break
        if _takes_value(a) and i + 1 < len(argv) and _NEG_VALUE.match(argv[i + 1]):
            out.append(f"{a}={argv[i + 1]}")
            i += 2
            continue
        out.append(a)
        i += 1
    return out


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    try:
        args = build_parser().parse_args(_join_negative_values(argv))
        return int(args.func(args, argv))
    except UsageError as e:
        print(f"{PROG}: error: {e}", file=sys.stderr)
        return EXIT_USAGE
    except SystemExit as e:  # --help
        return int(e.code or 0) if isinstance(e.code, int | None) else EXIT_USAGE
    except KeyboardInterrupt:
        print(f"{PROG}: interrupted", file=sys.stderr)
        return EXIT_INTERRUPTED
    except BrokenPipeError:  # e.g. | head
        with contextlib.suppress(Exception):
            sys.stdout = open(os.devnull, "w")  # noqa: SIM115
        return EXIT_OK
    except OSError as e:  # the file system refused something mid-run (full disk, permissions)
        print(f"{PROG}: error: {e}", file=sys.stderr)
        return EXIT_FAILED


if __name__ == "__main__":
    sys.exit(main())
