"""Run directories: where each run of a command goes, checked before anything starts, created
and locked just before flying, undone when a run does not happen."""

from __future__ import annotations

import contextlib
import datetime as _dt
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from ..records import LOCK_FILE, RunDirBusy, RunDirLock, clear_run_files, is_temp_file
from .usage import UsageError

__all__ = [
    "PlannedRun",
    "check_run_dir",
    "lock_run_dirs",
    "plan_run_dirs",
    "remove_run_dir",
    "timestamp",
    "unplan",
]


@dataclass
class PlannedRun:
    scenario: Any  # Scenario
    run_dir: Path
    created: list[Path] = field(default_factory=list)  # directories planning made, deepest first
    lock: Any = None  # RunDirLock, held while the batch flies
    started: bool = False


def timestamp() -> str:
    """Now, as the run directories name it: ``YYYYmmdd-HHMMSS``."""
    return _dt.datetime.now().strftime("%Y%m%d-%H%M%S")


def check_run_dir(path: Path) -> None:
    """A run directory may be new, empty, or a previous run (its files are replaced)."""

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


def lock_run_dirs(runs: list[PlannedRun]) -> None:
    """Create each run directory and take its lock, the last check before anything starts: a
    directory another live run holds, or one that cannot be written, is refused (and what was
    made is undone)."""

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
            unplan(pr)
        raise


def unplan(pr: PlannedRun) -> None:
    """Undo what planning made for a run that is not flown (a refused plan, a batch stopped
    before it): the lock and the directories it created; nothing of a previous run."""
    if pr.lock is not None:
        pr.lock.release(remove=True)
        pr.lock = None
    for d in pr.created:  # deepest first; only if empty
        with contextlib.suppress(OSError):
            d.rmdir()


def remove_run_dir(pr: PlannedRun) -> None:
    """Undo a run directory (and the parents this run created) after a refused connection."""

    with contextlib.suppress(OSError):
        clear_run_files(pr.run_dir)
        for leftover in pr.run_dir.iterdir():
            if is_temp_file(leftover):
                leftover.unlink()
    unplan(pr)


def plan_run_dirs(scenarios: list, out: str | None, single: bool) -> list[PlannedRun]:
    """One checked run directory per scenario: ``runs/<timestamp>-<name>[-k]/`` by default,
    ``out`` itself when ``single`` (``fly``), else ``out/<name>[-k]/``."""
    runs: list[PlannedRun] = []
    stamp = timestamp()
    used: set[Path] = set()
    for sc in scenarios:
        if out is None:
            base = Path("runs") / f"{stamp}-{sc.name}"
        elif single:
            base = Path(out)
        else:
            base = Path(out) / sc.name
        path, k = base, 2
        while path in used or (out is None and path.exists()):
            path = base.with_name(f"{base.name}-{k}")
            k += 1
        used.add(path)
        check_run_dir(path)
        runs.append(PlannedRun(sc, path))
    return runs
