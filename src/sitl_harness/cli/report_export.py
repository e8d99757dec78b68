"""The report and export commands: Table I beside finished runs, and a run's end products
rebuilt from its live files; several directories go on past a bad one."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from .usage import EXIT_FAILED, EXIT_OK, EXIT_USAGE, PROG, UsageError

# ..export and ..report (numpy, and matplotlib for the plots) are imported by the commands once
# a directory is found to be a run directory: a bad one is refused without them.

__all__ = ["cmd_export", "cmd_report"]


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
                where = Path(e.filename).parent if e.filename else d
                print(f"{PROG}: error: {d}: cannot write in {where}: {e.strerror or e}",
                      file=sys.stderr, flush=True)  # fmt: skip
                code = EXIT_USAGE if code == EXIT_USAGE else EXIT_FAILED
    return code


def cmd_report(args: argparse.Namespace, argv: list[str]) -> int:
    rows = []

    def add_row(d: Path) -> None:
        from ..export import ExportError, load_summary, scenario_from_summary
        from ..report import ReportRow, pick_metrics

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
        rows.append(ReportRow(sc, pick_metrics(s, args.metrics), err))

    code = _each_run_dir(args.run_dirs, add_row)
    if rows:
        from ..report import render_report

        print(render_report(rows, args.format).rstrip("\n"))
    return code


def cmd_export(args: argparse.Namespace, argv: list[str]) -> int:
    def export(d: Path) -> None:
        from ..export import ExportError, export_run

        try:
            files = export_run(d, plots=not args.no_plots)
        except ExportError as e:
            raise UsageError(str(e)) from None
        print(f"{d}: " + ", ".join(p.name for p in files.values()), flush=True)

    return _each_run_dir(args.run_dirs, export)
