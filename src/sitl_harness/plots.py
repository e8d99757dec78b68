"""PNG plots of one run (matplotlib, Agg canvas; no pyplot, no global backend switch).

* ``track.png``: left, the flown track against the A1->A2 line on a metric north/east grid
  about A1 with equal axes (the paper's Fig. 5); right, cross-track against along-track with
  the cross-track axis magnified (Fig. 6), so centimetre deviations on a 16 m line show;
* ``cross_track.png``: cross-track error against sim time;
* ``attitude.png``: roll and pitch against sim time (Fig. 7), with the commanded tilt Δ.

Truth (solid) and the harness's estimate (dotted) are both drawn where present; stage starts
are marked (vertical lines against time, dots on the track).
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from .records import atomic_file
from .scenario import Scenario

__all__ = ["plot_run"]

_DPI = 110
_STAGE_COLOURS = {
    "takeoff": "tab:gray", "climb": "tab:olive", "offboard": "tab:cyan", "track": "tab:green",
    "hold": "tab:purple", "land": "tab:brown", "disarm": "tab:pink",
}  # fmt: skip
# Only these stages are marked: the ground stages before takeoff last a fraction of a second.
_MAP_STAGES = {"track": "o", "hold": "s", "land": "v"}


def _save(fig: Figure, path: Path) -> Path:
    FigureCanvasAgg(fig)
    with atomic_file(path, "wb") as f:
        fig.savefig(f, dpi=_DPI, format="png")
    return path


def _has(a: np.ndarray) -> bool:
    return bool(np.isfinite(a).any())


def _stage_lines(ax, stage_times: dict[str, list[float]], t_min: float, t_max: float) -> None:
    """Vertical lines at each stage start in [t_min, t_max], labelled along the top."""
    trans = ax.get_xaxis_transform()
    last_label = -math.inf
    for name, (t0, _t1) in sorted(stage_times.items(), key=lambda kv: kv[1][0]):
        colour = _STAGE_COLOURS.get(name)
        if colour is None or not (math.isfinite(t0) and t_min <= t0 <= t_max):
            continue
        ax.axvline(t0, color=colour, lw=0.8, ls="--", alpha=0.8)
        if t0 - last_label < 0.015 * (t_max - t_min):
            continue  # too close to the previous label to be legible
        last_label = t0
        ax.text(t0, 0.99, f" {name}", transform=trans, rotation=90, va="top", ha="left",
                fontsize=7, color=colour)  # fmt: skip


def _window(stage_times: dict[str, list[float]], t: np.ndarray) -> tuple[float, float]:
    """The airborne part of the flight: takeoff start (or the first sample) to the end."""
    t0 = stage_times.get("takeoff", [math.nan])[0]
    t0 = t0 - 1.0 if math.isfinite(t0) else (float(t[0]) if len(t) else 0.0)
    t1 = float(t[-1]) if len(t) else t0 + 1.0
    return t0, max(t1, t0 + 1.0)


def _track_plot(path: Path, sc: Scenario, cols, stage_times) -> Path:
    fr = sc.frame
    n2, e2 = fr.a2_ne
    fig = Figure(figsize=(11, 5.2))
    ax_map, ax_xt = fig.subplots(1, 2, gridspec_kw={"width_ratios": [1, 1.4]})
    # Fig. 5: the map.
    ax_map.plot([0.0, e2], [0.0, n2], "k--", lw=1.2, label="A1→A2 (planned)")
    ax_map.plot([0.0], [0.0], "ko", ms=5)
    ax_map.plot([e2], [n2], "ks", ms=5)
    ax_map.annotate("A1", (0.0, 0.0), textcoords="offset points", xytext=(5, 5))
    ax_map.annotate("A2", (e2, n2), textcoords="offset points", xytext=(5, 5))
    track_stage = np.array([s == "track" for s in cols["stage"]], dtype=bool)
    for key, style, label in (("true", "-", "flown (truth)"), ("est", ":", "flown (estimate)")):
        n, e = cols[f"{key}_n"], cols[f"{key}_e"]
        if _has(n):
            ax_map.plot(e, n, style, lw=1.4, label=label)
    t = cols["t"]
    n_mark = np.where(np.isfinite(cols["true_n"]), cols["true_n"], cols["est_n"])
    e_mark = np.where(np.isfinite(cols["true_e"]), cols["true_e"], cols["est_e"])
    for name, (t0, _t1) in stage_times.items():
        if name not in _MAP_STAGES or not len(t):
            continue
        i = int(np.clip(np.searchsorted(t, t0), 0, len(t) - 1))
        if math.isfinite(n_mark[i]):
            ax_map.plot(e_mark[i], n_mark[i], _MAP_STAGES[name], color=_STAGE_COLOURS[name],
                        ms=6, mfc="none", mew=1.5, label=f"{name} starts")  # fmt: skip
    ax_map.set_aspect("equal", adjustable="datalim")
    ax_map.set_xlabel("east of A1 (m)")
    ax_map.set_ylabel("north of A1 (m)")
    ax_map.set_title(f"{sc.name}: flight trajectory (cf. Fig. 5)")
    ax_map.grid(True, alpha=0.4)
    ax_map.legend(fontsize=8, loc="best")
    # Fig. 6: along vs cross, magnified across the line, during tracking.
    ax_xt.axhline(0.0, color="k", ls="--", lw=1.2, label="A1→A2 (planned)")
    ax_xt.axvline(0.0, color="0.5", lw=0.8)
    ax_xt.axvline(fr.length_m, color="0.5", lw=0.8)
    for key, style, label in (("true", "-", "truth"), ("est", ":", "estimate")):
        a, c = cols[f"{key}_along_m"], cols[f"{key}_cross_m"]
        sel = track_stage & np.isfinite(a) & np.isfinite(c)
        if sel.any():
            ax_xt.plot(a[sel], c[sel], style, lw=1.4, label=f"{label} (track stage)")
    ax_xt.set_xlabel("along-track from A1 (m)")
    ax_xt.set_ylabel("cross-track, right + (m)")
    ax_xt.set_title(f"tracking detail, |A1A2| = {fr.length_m:.3f} m (cf. Fig. 6)")
    ax_xt.grid(True, alpha=0.4)
    ax_xt.legend(fontsize=8, loc="best")
    fig.subplots_adjust(left=0.075, right=0.99, bottom=0.1, top=0.93, wspace=0.2)
    return _save(fig, path)


def _cross_track_plot(path: Path, sc: Scenario, cols, stage_times) -> Path:
    t = cols["t"]
    t0, t1 = _window(stage_times, t)
    fig = Figure(figsize=(10, 4))
    ax = fig.subplots()
    sel = (t >= t0) & (t <= t1)
    for key, style, label in (("true", "-", "truth"), ("est", ":", "estimate")):
        c = cols[f"{key}_cross_m"]
        if _has(c[sel]):
            ax.plot(t[sel], c[sel], style, lw=1.2, label=label)
    ax.axhline(0.0, color="k", lw=0.8)
    ax.set_xlim(t0, t1)
    _stage_lines(ax, stage_times, t0, t1)
    ax.set_xlabel("sim time (s)")
    ax.set_ylabel("cross-track, right + (m)")
    ax.set_title(f"{sc.name}: cross-track error")
    ax.grid(True, alpha=0.4)
    ax.legend(fontsize=8, loc="lower right")
    fig.subplots_adjust(left=0.08, right=0.99, bottom=0.12, top=0.92)
    return _save(fig, path)


def _attitude_plot(path: Path, sc: Scenario, cols, stage_times) -> Path:
    t = cols["t"]
    t0, t1 = _window(stage_times, t)
    sel = (t >= t0) & (t <= t1)
    fig = Figure(figsize=(10, 6))
    ax_r, ax_p = fig.subplots(2, 1, sharex=True)
    for ax, what in ((ax_r, "roll"), (ax_p, "pitch")):
        for key, style, label in (("true", "-", "truth"), ("est", ":", "estimate")):
            a = cols[f"{key}_{what}_deg"]
            if _has(a[sel]):
                ax.plot(t[sel], a[sel], style, lw=1.1, label=label)
        sp = cols[f"sp_{what}_deg"]
        if _has(sp[sel]):
            ax.plot(t[sel], sp[sel], "-", lw=0.9, alpha=0.7, label="setpoint")
        if what == "roll" and _has(cols["delta_deg"][sel]):
            ax.plot(t[sel], cols["delta_deg"][sel], "-", lw=0.9, alpha=0.7, label="law Δ")
        ax.set_ylabel(f"{what} (deg)")
        ax.grid(True, alpha=0.4)
        ax.legend(fontsize=8, loc="lower right")
        ax.set_xlim(t0, t1)
        _stage_lines(ax, stage_times, t0, t1)
    ax_r.set_title(f"{sc.name}: roll and pitch (cf. Fig. 7)")
    ax_p.set_xlabel("sim time (s)")
    fig.subplots_adjust(left=0.07, right=0.99, bottom=0.08, top=0.95, hspace=0.08)
    return _save(fig, path)


def plot_run(
    run_dir: Path, scenario: Scenario, cols: dict[str, np.ndarray], stage_times
) -> dict[str, Path]:
    """Write the three PNGs into ``run_dir`` from the merged table ``cols``."""
    return {
        "plot_track": _track_plot(run_dir / "track.png", scenario, cols, stage_times),
        "plot_cross_track": _cross_track_plot(
            run_dir / "cross_track.png", scenario, cols, stage_times
        ),
        "plot_attitude": _attitude_plot(run_dir / "attitude.png", scenario, cols, stage_times),
    }
