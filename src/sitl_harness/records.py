"""Flight records written as the flight goes: a run killed at any moment leaves them readable.

``telemetry.csv`` (one row per runner sample, flushed per row), ``events.jsonl`` (stages, GPS
transitions, status texts; flushed per line) and, at the end, ``summary.json``. The fake
autopilot writes ``truth.csv`` and ``flight.tlog`` into the same directory itself.
"""

from __future__ import annotations

import csv
import json
import math
import os
from pathlib import Path
from typing import Any, TextIO

TELEMETRY_COLUMNS = (
    "t", "stage", "lat", "lon", "alt", "rel_alt", "n", "e", "vn", "ve", "vd",
    "roll_deg", "pitch_deg", "yaw_deg", "gps_fix", "gps_sats",
    "along_m", "cross_m", "speed_m_s", "course_deg",
    "l", "a", "e_sat", "N", "N_d", "s", "u", "delta_deg", "course_rate",
    "sp_vn", "sp_ve", "sp_vd", "sp_roll", "sp_pitch", "sp_yaw", "sp_thrust", "gps_lost",
)  # fmt: skip


def _clean(v: Any) -> Any:
    if isinstance(v, float):
        return "" if math.isnan(v) else f"{v:.9g}"
    return v


class RunRecorder:
    """Writes one run's records; with ``run_dir=None`` it records nothing."""

    def __init__(self, run_dir: Path | None) -> None:
        self.dir = run_dir
        self._csv: TextIO | None = None
        self._events: TextIO | None = None
        self.rows = 0
        if run_dir is not None:
            run_dir.mkdir(parents=True, exist_ok=True)
            self._csv = open(run_dir / "telemetry.csv", "w", newline="")  # noqa: SIM115
            self._writer = csv.DictWriter(self._csv, TELEMETRY_COLUMNS, extrasaction="ignore")
            self._writer.writeheader()
            self._events = open(run_dir / "events.jsonl", "w")  # noqa: SIM115

    @property
    def truth_path(self) -> Path | None:
        return self.dir / "truth.csv" if self.dir else None

    @property
    def tlog_path(self) -> Path | None:
        return self.dir / "flight.tlog" if self.dir else None

    def sample(self, row: dict[str, Any]) -> None:
        self.rows += 1
        if self._csv:
            self._writer.writerow({k: _clean(v) for k, v in row.items()})
            self._csv.flush()

    def event(self, t: float, kind: str, **data: Any) -> None:
        if self._events:
            self._events.write(json.dumps({"t": round(t, 4), "kind": kind, **data}) + "\n")
            self._events.flush()

    def write_summary(self, summary: dict[str, Any]) -> None:
        if self.dir is None:
            return
        tmp = self.dir / "summary.json.tmp"
        tmp.write_text(json.dumps(summary, indent=2, default=str) + "\n")
        os.replace(tmp, self.dir / "summary.json")

    def close(self) -> None:
        for f in (self._csv, self._events):
            if f:
                f.close()
        self._csv = self._events = None
