"""The fly and scenario commands: ``fly`` (one line anywhere), ``scenario list``, ``scenario
run``; every input checked (:func:`common_plan`) before anything starts."""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

from ..fault_plan import plan_faults
from ..feasibility import check_battery_range
from ..geo import GeoPoint, TrackFrame
from ..guidance import gains_for_speed
from ..scenario import (
    MIN_LINE_LENGTH_M,
    ControlMode,
    ScenarioError,
    find_scenarios,
    line_scenario,
    load_scenario,
    resolve_scenario,
)
from .connect_url import check_port_free, parse_connect_url
from .plan import Plan, RunResult
from .rundirs import PlannedRun, plan_run_dirs, timestamp
from .ui import Ui
from .usage import DEFAULT_SIM_SPEED, EXIT_OK, PROG, UsageError

# Every input is checked with the light modules above. What flies and scores (.execute: MAVSDK,
# the mission; ..report, ..baseline: numpy) is imported where a checked plan is flown, so a bad
# command line is refused in a fraction of the time (tests/e2e/test_cli.py runs ~50 of them).

__all__ = ["cmd_fly", "cmd_scenario_list", "cmd_scenario_run", "common_plan"]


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


def common_plan(
    args: argparse.Namespace,
    scenarios: list,
    names: list[str],
    argv,
    ui,
    runs: list[PlannedRun] | None = None,
) -> Plan:
    """Check everything a batch of flights needs (connection, battery range, faults, run
    directories, the port) before anything starts; raises :class:`UsageError`. ``runs``: run
    directories already planned for ``scenarios`` (else one per scenario from ``--out``)."""
    connect = parse_connect_url(args.connect) if args.connect else None
    if connect:
        given = [f for f, v in (("--sim-speed", args.sim_speed), ("--seed", args.seed),
                                ("--wind", args.wind), ("--gcs", args.gcs))
                 if v is not None]  # fmt: skip
        if given:
            verb = "applies" if len(given) == 1 else "apply"
            raise UsageError(
                f"{' and '.join(given)} only {verb} to the bundled fake autopilot, not to "
                f"--connect {connect.url}"
            )
    if args.gcs is not None:
        from fake_autopilot.link import Endpoint, LinkError  # pymavlink

        try:
            Endpoint.parse(args.gcs)
        except LinkError as e:
            raise UsageError(f"--gcs: {e}") from None
    for sc, label in zip(scenarios, names, strict=True):
        try:
            check_battery_range(sc, label)
            plan_faults(sc)  # what fly() would refuse, refused before anything starts
        except ScenarioError as e:
            raise UsageError(str(e)) from None
    if runs is None:
        single = len(scenarios) == 1 and args.command == "fly"
        runs = plan_run_dirs(scenarios, args.out, single=single)
    if connect:
        check_port_free(connect)
    sim_speed = args.sim_speed if args.sim_speed is not None else DEFAULT_SIM_SPEED
    return Plan(
        runs=runs,
        sim_speed=sim_speed,
        seed=args.seed,
        connect=connect,
        relay=connect is not None and connect.udp and not args.no_relay,
        gcs=args.gcs,
        pipeline=not args.no_pipeline,
        plots=not args.no_plots,
        argv=argv,
        ui=ui,
    )


def _report_rows(results: list[RunResult], metrics: str | None = None):
    from ..report import ReportRow, pick_metrics

    rows = []
    for r in results:
        s = r.summary
        m = pick_metrics(s, metrics)
        err = None if r.ok else f"{s.get('outcome')} at {s.get('failed_stage')}: {s.get('reason')}"
        rows.append(ReportRow(r.run.scenario, m, err))
    return rows


def _execute(plan: Plan) -> tuple[list[RunResult], int]:
    from .execute import execute

    return execute(plan)


def cmd_fly(args: argparse.Namespace, argv: list[str]) -> int:
    ui = Ui(args.quiet, args.json)
    a1, a2 = args.from_, args.to
    if a1 == a2:
        raise UsageError(f"--from and --to are the same point ({a1[0]:g},{a1[1]:g})")

    length = TrackFrame(GeoPoint(*a1), GeoPoint(*a2)).length_m
    if length < MIN_LINE_LENGTH_M:
        raise UsageError(
            f"--from and --to are {length:.3f} m apart; the line must be at least "
            f"{MIN_LINE_LENGTH_M:g} m long"
        )
    speed = args.speed_mps if args.speed_mps is not None else 2.0
    omega, delta = gains_for_speed(speed)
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
    plan = common_plan(args, [sc], ["--from/--to"], argv, ui)
    results, code = _execute(plan)
    if args.json and results:
        s = dict(results[0].summary)
        s["exit_code"] = code
        print(json.dumps(s, indent=2, default=str))
    return code


def _load_named(names: list[str], use_all: bool) -> list:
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
    ui = Ui(args.quiet, args.json)
    scenarios = _load_named(args.names, args.all)
    ov = _overrides(args)
    if ov:
        try:
            scenarios = [sc.with_overrides(**ov) for sc in scenarios]
        except ScenarioError as e:
            raise UsageError(str(e)) from None
    labels = [sc.source.name if sc.source else sc.name for sc in scenarios]
    if args.baseline:
        return _run_with_baseline(args, argv, ui, scenarios, labels)
    plan = common_plan(args, scenarios, labels, argv, ui)
    results, code = _execute(plan)
    from ..report import build_report, render_report

    rows = _report_rows(results, args.metrics)
    if args.json:
        print(json.dumps({"exit_code": code, "runs": [r.summary for r in results],
                          "report": build_report(rows) if rows else None},
                         indent=2, default=str))  # fmt: skip
    elif rows and not args.quiet:
        ui.out()
        ui.out(render_report(rows, args.format).rstrip("\n"))
    return _say_failed(ui, args, results, plan, code)


def _say_failed(ui: Ui, args: argparse.Namespace, results: list[RunResult], plan: Plan,
                code: int) -> int:  # fmt: skip
    failed = [r for r in results if not r.ok]
    if failed and not args.json:
        ui.err(f"{PROG}: {len(failed)} of {len(plan.runs)} missions failed: "
               + ", ".join(str(r.summary.get("scenario")) for r in failed))  # fmt: skip
    return code


def _run_with_baseline(
    args: argparse.Namespace, argv: list[str], ui: Ui, scenarios: list, labels: list[str]
) -> int:
    """``scenario run --baseline mission``: each scenario flown by its law into
    ``OUT/NAME`` and as a PX4 mission into ``OUT/mission/NAME``, in turn; Table I of the law's
    flights, then the law beside the mission (printed, and ``OUT/baseline.md``/``.json``)."""
    if args.control == ControlMode.MISSION.value:
        raise UsageError("--baseline mission: --control mission leaves no law flight to compare")
    for sc, label in zip(scenarios, labels, strict=True):
        if sc.mission.control == ControlMode.MISSION:
            raise UsageError(
                f'--baseline mission: {label} flies mission.control = "mission" already; the '
                "baseline is flown beside a law flight"
            )
        if sc.name == "mission":
            raise UsageError(
                f"--baseline mission: {label}: a scenario named 'mission' would share "
                "OUT/mission with the baseline's runs"
            )
    try:
        missions = [sc.with_overrides(**{"mission.control": "mission"}) for sc in scenarios]
    except ScenarioError as e:
        raise UsageError(str(e)) from None
    out = Path(args.out) if args.out else Path("runs") / f"{timestamp()}-baseline"
    law_runs = plan_run_dirs(scenarios, str(out), single=False)
    mission_runs = plan_run_dirs(missions, str(out / "mission"), single=False)
    runs = [r for pair in zip(law_runs, mission_runs, strict=True) for r in pair]
    plan = common_plan(
        args, scenarios + missions, labels + [f"{x} (mission)" for x in labels], argv, ui, runs
    )
    results, code = _execute(plan)
    from ..baseline import BaselinePair, build_baseline, render_baseline, write_baseline
    from ..report import build_report, pick_metrics, render_report

    by_run = {id(r.run): r for r in results}

    def way(pr: PlannedRun) -> tuple[Any, str | None]:
        r = by_run.get(id(pr))
        if r is None:
            return None, "not flown"
        err = None if r.ok else (
            f"{r.summary.get('outcome')} at {r.summary.get('failed_stage')}: "
            f"{r.summary.get('reason')}"
        )  # fmt: skip
        return pick_metrics(r.summary, args.metrics), err

    pairs = []
    for sc, lr, mr in zip(scenarios, law_runs, mission_runs, strict=True):
        (lm, le), (mm, me) = way(lr), way(mr)
        pairs.append(BaselinePair(sc, lm, mm, le, me))
    files = write_baseline(pairs, out) if results else []
    law_results = [by_run[id(pr)] for pr in law_runs if id(pr) in by_run]
    rows = _report_rows(law_results, args.metrics)
    if args.json:
        print(json.dumps({"exit_code": code, "runs": [r.summary for r in results],
                          "report": build_report(rows) if rows else None,
                          "baseline": build_baseline(pairs),
                          "baseline_files": [str(f) for f in files]},
                         indent=2, default=str))  # fmt: skip
    elif results and not args.quiet:
        fmt = "markdown" if args.format == "md" else args.format
        if rows and fmt != "json":
            ui.out()
            ui.out(render_report(rows, fmt).rstrip("\n"))
        ui.out()
        ui.out(render_baseline(pairs, fmt).rstrip("\n"))
        if fmt != "json":
            ui.out()
            ui.out("written: " + ", ".join(str(f) for f in files))
    return _say_failed(ui, args, results, plan, code)


def cmd_scenario_list(args: argparse.Namespace, argv: list[str]) -> int:
    found = find_scenarios()
    items: list[dict[str, Any]] = []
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
