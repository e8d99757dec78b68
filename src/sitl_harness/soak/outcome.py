"""A flown mission's outcome, as the judge needs it: the runner's result (status, stages, GPS
transitions), the vehicle's status texts (events.jsonl) and the fake's ground truth
(truth.csv), read so that a torn row or line is skipped, never fatal."""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from ..geo import TrackFrame

TRUTH_NUMBERS = ("t", "lat", "lon", "alt", "d", "vd", "armed", "pos_valid")
TRUTH_TEXTS = ("gps_fault", "link_fault", "mode")


def read_truth(path: Path) -> dict[str, Any]:
    """The fake's truth log as columns. Torn rows are skipped: a last line without its
    newline (killed mid-write), a row with missing or extra fields, a number that does not
    parse."""
    import csv

    import numpy as np

    with open(path, "rb") as f:
        data = f.read()
    lines = data.decode(errors="replace").split("\n")
    lines.pop()  # after the last newline: empty, or a torn row
    rows = csv.reader(lines)
    header = next(rows, [])
    at = {name: i for i, name in enumerate(header)}  # a repeated name: its last column
    if not set(TRUTH_NUMBERS) <= at.keys():
        return {}
    width, numbers = len(header), [at[k] for k in TRUTH_NUMBERS]
    texts = [at.get(k) for k in TRUTH_TEXTS]
    cols: dict[str, list[Any]] = {k: [] for k in (*TRUTH_NUMBERS, *TRUTH_TEXTS)}
    num_cols = [cols[k] for k in TRUTH_NUMBERS]
    text_cols = [cols[k] for k in TRUTH_TEXTS]
    for r in rows:
        if len(r) != width:  # missing or extra fields (a blank line has none)
            continue
        try:
            nums = [float(r[i]) for i in numbers]
        except ValueError:
            continue
        for col, v in zip(num_cols, nums, strict=True):
            col.append(v)
        for col, i in zip(text_cols, texts, strict=True):
            col.append("" if i is None else r[i])
    if not cols["t"]:
        return {}
    return {k: np.array(v) for k, v in cols.items()}


@dataclass(frozen=True)
class FlightOutcome:
    """What one flight left behind, in plain values (the judge's only input)."""

    policy: str  # the GPS-loss policy flown
    frame: TrackFrame  # A1 -> A2
    status: str  # MissionStatus value: completed, failsafe, gps_land, ...
    stage: str | None  # the stage it failed in, if it failed
    reason: str | None
    stage_times: dict[str, tuple[float, float]] = field(default_factory=dict)
    gps_transitions: list[tuple[float, str]] = field(default_factory=list)
    achieved_speed: float = float("nan")
    lockstep: bool = False  # the bundled fake in lockstep: setpoints cannot starve
    final_error_m: float | None = None
    texts: list[tuple[float, str]] = field(default_factory=list)  # (sim t, status text)
    truth: dict[str, Any] = field(default_factory=dict)  # read_truth columns, {} if none
    harness_errors: list[str] = field(default_factory=list)


def read_status_texts(path: Path) -> list[tuple[float, str]]:
    """(sim t, text) of every ``status`` event in events.jsonl; unreadable lines skipped."""
    texts = []
    with open(path, "rb") as f:
        for line in f:
            try:
                ev = json.loads(line)
            except (ValueError, RecursionError):
                continue
            if isinstance(ev, dict) and ev.get("kind") == "status":
                t = ev.get("t")
                if isinstance(t, int | float):
                    texts.append((float(t), str(ev.get("text", ""))))
    return texts


def outcome_of(sc: Any, out: Any, hooks: Any) -> FlightOutcome:
    """The outcome of ``mission.fly``'s ``out`` for scenario ``sc`` (hooks: its harness
    errors), from the result and the run directory's files."""
    res = out.result
    run_dir: Path = out.run_dir
    ev_path, truth_path = run_dir / "events.jsonl", run_dir / "truth.csv"
    return FlightOutcome(
        policy=sc.gps_loss.policy.value,
        frame=sc.frame,
        status=res.status.value,
        stage=res.stage.value if res.stage else None,
        reason=res.reason,
        stage_times=dict(res.stage_times),
        gps_transitions=list(res.gps_transitions),
        achieved_speed=res.achieved_speed,
        lockstep=bool(out.summary.get("lockstep")),
        final_error_m=out.truth.final_error_m if out.truth is not None else None,
        texts=read_status_texts(ev_path) if ev_path.exists() else [],
        truth=read_truth(truth_path) if truth_path.exists() else {},
        harness_errors=[str(e) for e in hooks.errors] if hooks is not None else [],
    )
