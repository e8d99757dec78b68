"""The ``sitl-harness`` parser and ``main``: every command's options, negative values kept as data,
errors printed as one line. The commands themselves live in :mod:`.fly`, :mod:`.report_export`
and :mod:`.soak_hook`."""

from __future__ import annotations

import argparse
import contextlib
import importlib
import os
import re
import sys
from collections.abc import Callable
from typing import NoReturn

from fake_autopilot.simspeed import format_speed

from .. import argtypes
from .soak_hook import add_parser as add_soak_parser
from .usage import (
    DEFAULT_SIM_SPEED,
    EXIT_FAILED,
    EXIT_INTERRUPTED,
    EXIT_OK,
    EXIT_USAGE,
    PROG,
    UsageError,
)

__all__ = ["build_parser", "join_negative_values", "main"]


class _Parser(argparse.ArgumentParser):
    """argparse with one-line errors (no usage block) raised as :class:`UsageError`."""

    def error(self, message: str) -> NoReturn:
        raise UsageError(f"{message} (see '{self.prog} --help')")


def _command(module: str, name: str) -> Callable[[argparse.Namespace, list[str]], int]:
    """``module.name(args, argv)``, imported when the command runs. The command modules check
    their input with light modules and import what flies and scores (numpy, pymap3d, MAVSDK,
    matplotlib) once it is good: ``--help`` or a refused command line takes ~0.13 s of CPU, not
    ~0.5 s (tests/unit/test_cli_light.py checks what a refusal loads)."""

    def run(args: argparse.Namespace, argv: list[str]) -> int:
        return int(getattr(importlib.import_module(f"{__package__}.{module}"), name)(args, argv))

    return run


_FLIGHT_EPILOG = """\
exit codes: 0 success, 1 mission failed (stage and reason printed), 2 bad input, 130 interrupted.
Negative coordinates: --from -33.86,151.21 works (or --from=-33.86,151.21)."""


def _add_flight_options(p: argparse.ArgumentParser, fly_defaults: bool) -> None:
    """The mission, vehicle and output options of ``fly`` (``fly_defaults``: its defaults in
    the help) and ``scenario run`` (which defaults to each scenario's own values)."""

    def default(fly_value: str) -> str:
        return f" (default {fly_value})" if fly_defaults else " (default: the scenario's)"

    g = p.add_argument_group("mission")
    g.add_argument(
        "--alt",
        type=argtypes.altitude,
        metavar="M",
        help=f"altitude above home, (0, {argtypes.ALTITUDE_CEILING_M:g}] m" + default("5"),
    )
    g.add_argument(
        "--speed-mps",
        type=argtypes.speed,
        metavar="V",
        help=f"ground speed along the line, (0, {argtypes.MAX_SPEED_M_S:g}] m/s" + default("2"),
    )
    g.add_argument(
        "--law",
        choices=("paper", "boundary_layer", "soft_landing"),
        help="guidance law variant (docs/guidance-law.md §4)" + default("soft_landing"),
    )
    g.add_argument(
        "--control",
        choices=("attitude", "velocity", "mission"),
        help="offboard interface, or mission: no law, the autopilot flies A1->A2 as a PX4 "
        "mission (the baseline)" + default("velocity"),
    )
    g = p.add_argument_group("vehicle")
    argtypes.add_sim_speed(
        g,
        "X|max",
        "at most X times real time: the bundled fake autopilot runs in lockstep with the "
        "harness, so the flight is the same at any speed "
        f"(default {format_speed(DEFAULT_SIM_SPEED)})",
    )
    argtypes.add_seed(
        g,
        "N",
        "seed of every random source of the fake autopilot" + default("0"),
    )
    g.add_argument(
        "--no-pipeline",
        action="store_true",
        help="lockstep without the grant ahead: each setpoint applies from the period it was "
        "computed in, not the next, and the two processes take turns (slower; "
        "docs/lockstep.md)",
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
        "--gcs",
        metavar="URL",
        help="give the bundled fake a second MAVLink link for a ground station, e.g. "
        "udpout:127.0.0.1:14550 to watch the flight live in QGroundControl (use --sim-speed 1 "
        "for real time); it never holds or advances lockstep time",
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


def _add_table_options(p: argparse.ArgumentParser, format_help: str) -> None:
    """``--format`` and ``--metrics`` of the Table I comparison (``scenario run``, ``report``)."""
    argtypes.add_format(p, format_help)
    p.add_argument(
        "--metrics",
        choices=("truth", "seen"),
        help="score from ground truth or from what the runner saw (default: truth, or seen "
        "for a run without ground truth, e.g. an external vehicle)",
    )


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
    fly.set_defaults(func=_command("fly", "cmd_fly"))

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
    ls.set_defaults(func=_command("fly", "cmd_scenario_list"))
    run = scsub.add_parser("run", help="fly scenarios and print the Table I comparison",
                           description="Fly each scenario in turn (validated first, all of "
                           "them), then print the Table I side-by-side.", epilog=_FLIGHT_EPILOG,
                           formatter_class=argparse.RawDescriptionHelpFormatter)  # fmt: skip
    run.add_argument("names", nargs="*", metavar="NAME|FILE", help="scenario names or files")
    run.add_argument("--all", action="store_true", help="every scenario 'scenario list' shows")
    run.add_argument(
        "--baseline",
        choices=("mission",),
        help="also fly each scenario as a PX4 mission (the autopilot's own line tracking, "
        "same line, GPS, wind and seed) into --out/mission/NAME, and print and write "
        "(--out/baseline.md, baseline.json) the law beside it",
    )
    _add_table_options(run, "format of the final table (default text)")
    _add_flight_options(run, fly_defaults=False)
    run.set_defaults(func=_command("fly", "cmd_scenario_run"))

    rep = sub.add_parser(
        "report",
        help="Table I side-by-side for finished runs",
        description="The paper's Table I beside the given runs. A directory "
        "holding run directories (e.g. runs/paper) stands for all of them.",
    )
    rep.add_argument("run_dirs", nargs="+", metavar="RUN_DIR")
    _add_table_options(rep, "output format (default text)")
    rep.set_defaults(func=_command("report_export", "cmd_report"))

    exp = sub.add_parser("export", help="(re)build table.csv, track.geojson and the plots",
                         description="Rebuild a run's end products from its live files; works "
                         "on a run killed mid-flight.")  # fmt: skip
    exp.add_argument("run_dirs", nargs="+", metavar="RUN_DIR")
    exp.add_argument("--no-plots", action="store_true", help="skip the PNG plots")
    exp.set_defaults(func=_command("report_export", "cmd_export"))

    add_soak_parser(sub)
    return p


_NEG_VALUE = re.compile(r"^-(\d|\.\d|nan|inf)", re.IGNORECASE)


_VALUE_OPTIONS = ("--from", "--to", "--wind", "--alt", "--speed-mps", "--sim-speed", "--seed",
                  "--connect-timeout", "--max-start-distance")  # fmt: skip


def _takes_value(option: str) -> bool:
    """``option`` is one of ``_VALUE_OPTIONS`` or an abbreviation of exactly one of them (argparse
    accepts unique prefixes: ``--fro``)."""
    if not option.startswith("--") or "=" in option or len(option) < 3:
        return False
    return sum(o.startswith(option) for o in _VALUE_OPTIONS) == 1 or option in _VALUE_OPTIONS


def join_negative_values(argv: list[str]) -> list[str]:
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
        args = build_parser().parse_args(join_negative_values(argv))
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
