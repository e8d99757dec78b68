"""The soak's command line: ``sitl-harness soak MATRIX_FILE ...`` (``add_soak_parser`` on the
CLI's sub-parsers) and ``python -m sitl_harness.soak MATRIX_FILE ...`` (``main``). Argument
types come from ``sitl_harness.argtypes``; bad input is one line on stderr and exit code 2.
"""

from __future__ import annotations

import argparse
import dataclasses
import datetime as _dt
import json
import math
import os
import sys
from pathlib import Path
from typing import Any, NoReturn

from .. import argtypes
from ..records import LOCK_FILE, RunDirBusy, RunDirLock
from .matrix import Matrix, SoakError, load_matrix
from .plan import run_index, run_spec
from .store import json_default
from .usage import (
    ENV_ADDRESS,
    EXIT_FAILED,
    EXIT_INTERRUPTED,
    EXIT_OK,
    EXIT_USAGE,
    KEEP_PASSING,
    PROG,
)

# The campaign (``campaign``, ``dask_pool``: its supervisor, report, plots and Dask) is imported
# when a soak runs, not here: ``sitl-harness`` builds this parser for every command, and a bad
# command line is refused without loading it.


def add_soak_parser(subparsers: Any) -> argparse.ArgumentParser:
    """Register ``soak`` on an ``argparse`` sub-parser collection; the parsed namespace goes to
    :func:`run_soak_command` (also set as ``func``, called as ``func(args)`` or
    ``func(args, argv)``)."""
    p = subparsers.add_parser(
        "soak",
        help="fly a matrix of GPS-dropout missions, in parallel, resumable; report",
        description="Fly every cell of MATRIX_FILE (scenarios/soak/*.toml) with seeded runs, "
        "W at a time, each in its own process with its own fake autopilot; append each result "
        "to DIR/results.jsonl as it finishes; then report pass rates, distributions, failsafes "
        "and every failure's seed (docs/gps-faults.md).",
    )
    p.add_argument("matrix_file", metavar="MATRIX_FILE", help="soak matrix (TOML)")
    g = p.add_mutually_exclusive_group()
    g.add_argument(
        "--runs",
        type=argtypes.count("--runs", 10_000_000),
        metavar="N",
        help="number of missions (default: every cell x [soak] seeds)",
    )
    g.add_argument(
        "--duration",
        type=argtypes.duration,
        metavar="D",
        help="keep flying for this long (2h, 90m, 600 s)",
    )
    p.add_argument(
        "--workers",
        type=argtypes.count("--workers", 64),
        metavar="W",
        help="missions in parallel (default: the matrix's [soak] workers)",
    )
    argtypes.add_seed(p, "S", "base seed: run k flies seed S + k // cells (default 0)", default=0)
    p.add_argument(
        "--out",
        type=Path,
        metavar="DIR",
        help="results directory (default runs/soak/NAME-TIMESTAMP)",
    )
    p.add_argument(
        "--resume",
        action="store_true",
        help="continue the soak in --out DIR: skip finished runs, fly the rest",
    )
    argtypes.add_sim_speed(p, "X", "sim speed factor (default: the matrix's)")
    p.add_argument(
        "--run-timeout",
        type=float,
        metavar="S",
        help="wall seconds per mission before it counts as a hang",
    )
    p.add_argument(
        "--replay",
        metavar="RUN_ID",
        help="fly one run of the plan alone (same seed), keep its records, report it",
    )
    p.add_argument(
        "--keep-failures",
        type=int,
        default=20,
        metavar="N",
        help="keep the records of the first N failed runs (default 20)",
    )
    p.add_argument(
        "--keep-passing",
        choices=KEEP_PASSING,
        default="none",
        help="a passing run's files: none (deleted on its worker, the default), worker (kept "
        "on its worker host, $TMPDIR/sitl-soak-kept/..., named in its record), client "
        "(shipped back into DIR/passed/RUN_ID)",
    )
    argtypes.add_format(p, "report format on stdout (report.md is always written)")
    p.add_argument(
        "--scheduler",
        metavar="tcp://HOST:PORT",
        help="fly the missions on this Dask scheduler's workers (default: $DASK_SCHEDULER_ADDRESS"
        ", else here, W worker threads); start its workers with --nthreads 1",
    )
    p.add_argument("--quiet", action="store_true", help="no progress, no report on stdout")
    p.add_argument(
        "--no-plots",
        action="store_true",
        help="skip the PNG plots (of the campaign, and of each failure kept): report.md, "
        "report.html and results.jsonl only",
    )
    p.set_defaults(func=_cli_func)
    return p


def _cli_func(args: argparse.Namespace, argv: Any = None) -> int:
    return run_soak_command(args)


def run_soak_command(args: argparse.Namespace) -> int:
    """Run the ``soak`` command for parsed ``args``; bad input -> one line, exit 2."""
    try:
        return _run(args)
    except SoakError as e:
        print(f"{PROG}: error: {e}", file=sys.stderr)
        return EXIT_USAGE
    except KeyboardInterrupt:
        print(f"{PROG}: interrupted", file=sys.stderr)
        return EXIT_INTERRUPTED


def _run(args: argparse.Namespace) -> int:
    m = load_matrix(args.matrix_file)
    if args.sim_speed is not None or args.run_timeout is not None:
        if args.run_timeout is not None and not (
            math.isfinite(args.run_timeout) and 5 <= args.run_timeout <= 3600
        ):
            raise SoakError(f"--run-timeout must be in [5, 3600] s, got {args.run_timeout:g}")
        m = dataclasses.replace(
            m,
            sim_speed=args.sim_speed if args.sim_speed is not None else m.sim_speed,
            run_timeout_s=args.run_timeout or m.run_timeout_s,
        )
    if args.keep_failures < 0:
        raise SoakError("--keep-failures must be >= 0")
    if args.resume and args.out is None:
        raise SoakError("--resume needs --out DIR (the soak to continue)")
    if args.replay:
        return _replay(m, args)
    out = args.out or Path("runs/soak") / f"{m.name}-{_dt.datetime.now():%Y%m%d-%H%M%S}"
    if out.exists() and not out.is_dir():
        raise SoakError(f"{out}: exists and is not a directory")
    scheduler = args.scheduler or os.environ.get(ENV_ADDRESS) or None
    from .dask_pool import parse_address

    address = parse_address(scheduler) if scheduler else None
    from .campaign import SoakOptions, SoakRunner  # the input is good: now the campaign

    opts = SoakOptions(
        scheduler=address,
        matrix=m,
        out=out,
        seed=args.seed,
        runs=args.runs,
        duration_s=args.duration,
        workers=args.workers or m.workers,
        resume=args.resume,
        keep_failures=args.keep_failures,
        keep_passing=args.keep_passing,
        quiet=args.quiet,
        fmt=args.format,
        plots=not args.no_plots,
    )
    return SoakRunner(opts).run()


def _replay(m: Matrix, args: argparse.Namespace) -> int:
    try:
        k = run_index(args.replay)
    except SoakError as e:
        raise SoakError(f"--replay: {e}") from None
    spec = run_spec(m, k, args.seed)
    out = args.out or Path("runs/soak") / f"{m.name}-replay-{spec.run_id}"
    if out.exists() and not out.is_dir():
        raise SoakError(f"{out}: exists and is not a directory")
    if _has_files(out) and not (out / LOCK_FILE).exists():  # no lock file made in it
        raise SoakError(f"{out}: exists and is not empty; use another --out")
    try:
        out.mkdir(parents=True, exist_ok=True)
        lock = RunDirLock(out)  # held while it flies: a second replay here is refused
    except RunDirBusy as e:
        raise SoakError(f"{out}: {e.strerror}; wait for it to end or use another --out") from None
    except OSError as e:
        raise SoakError(f"{out}: cannot be written ({e.strerror or e})") from None
    try:
        if _has_files(out):  # a replay that ended, or another between our check and lock
            raise SoakError(f"{out}: exists and is not empty; use another --out")
        from .campaign import SoakOptions, SoakRunner

        opts = SoakOptions(matrix=m, out=out, seed=args.seed, runs=0, keep_all=True, work=out)
        rec = SoakRunner(opts).fly(spec)
    finally:
        lock.release()
    print(json.dumps(rec, indent=2, default=json_default))
    print(f"{spec.run_id} (seed {spec.seed}, {spec.cell.key}): {rec.get('status')}"
          f"{': ' + '; '.join(rec.get('reasons') or []) if rec.get('reasons') else ''}",
          file=sys.stderr)  # fmt: skip
    return EXIT_OK if rec.get("status") == "pass" else EXIT_FAILED


def _has_files(out: Path) -> bool:
    return out.is_dir() and any(p.name != LOCK_FILE for p in out.iterdir())


class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> NoReturn:
        raise SoakError(f"{message} (see '{self.prog} --help')")


def main(argv: list[str] | None = None) -> int:
    """``python -m sitl_harness.soak MATRIX_FILE ...`` (the same as ``sitl-harness soak``)."""
    parser = _Parser(prog="python -m sitl_harness.soak")
    sub = parser.add_subparsers(dest="command")
    add_soak_parser(sub)
    argv = list(sys.argv[1:] if argv is None else argv)
    try:
        args = parser.parse_args(["soak", *argv])
    except SoakError as e:
        print(f"{PROG}: error: {e}", file=sys.stderr)
        return EXIT_USAGE
    except SystemExit as e:  # --help
        return int(e.code or 0) if isinstance(e.code, int) else EXIT_USAGE
    return run_soak_command(args)
