"""The terminal: results on stdout, progress and errors on stderr, the summary of a run."""

from __future__ import annotations

import math
import sys
import time
from pathlib import Path
from typing import Any

__all__ = ["Ui", "summary_lines"]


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
        if math.isfinite(p.achieved_speed):
            parts.append(f"x{p.achieved_speed:.1f}")
        line = "  ".join(parts)
        pad = max(0, self._width - len(line))
        sys.stderr.write("\r" + line + " " * pad)
        sys.stderr.flush()
        self._width = len(line)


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
    flown_by = (  # a mission flight has no law: the autopilot flies it
        "mission, flown by the autopilot"
        if mission.get("control") == "mission"
        else f"{mission.get('control')}, {params.get('guidance', {}).get('variant')}"
    )
    lines.append(
        f"  line     A1 {a1[0]:.7f},{a1[1]:.7f} -> A2 {a2[0]:.7f},{a2[1]:.7f}  "
        f"at {mission.get('altitude_m', 0):g} m, {mission.get('speed_m_s', 0):g} m/s, {flown_by}"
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
