"""A scenario's ``[[faults]]`` checked and planned, without flying: the kinds, their knobs and
defaults, :func:`plan_faults` (what the fault engine, :mod:`.faults`, fires) and the bundled fake's
timeline (:func:`timeline_entries`). Plain data: the CLI refuses a bad fault before anything
starts without loading MAVSDK (``docs/gps-faults.md``)."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

from fake_autopilot.sensors import LINK_FAULT_KNOBS

from .scenario import FaultSpec, Scenario, ScenarioError

__all__ = [
    "DEFAULTS",
    "GPS_KINDS",
    "KNOBS",
    "LINK_KINDS",
    "LOSS_KINDS",
    "PlannedFault",
    "plan_faults",
    "timeline_entries",
]

GPS_KINDS = ("off", "stuck", "jump", "drift", "degraded", "intermittent", "slow", "delayed")
LINK_KINDS = ("link_outage", "link_degraded")
LOSS_KINDS = ("off", "degraded", "intermittent")
"""Kinds that take the GPS away (no usable fix) rather than make it wrong."""

_BEARING = (-360.0, 360.0)
KNOBS: dict[str, dict[str, tuple[float, float]]] = {
    "off": {},
    "stuck": {},
    "jump": {"jump_m": (0.0, 1000.0), "bearing_deg": _BEARING, "relative_bearing_deg": _BEARING},
    "drift": {"drift_m_s": (0.0, 20.0), "bearing_deg": _BEARING, "relative_bearing_deg": _BEARING},
    "degraded": {"eph_growth_m_s": (0.0, 100.0)},
    "intermittent": {"period_s": (0.05, 600.0), "duty": (0.0, 1.0)},
    "slow": {"rate_hz": (0.05, 20.0)},
    "delayed": {"delay_s": (0.0, 10.0)},
    **LINK_FAULT_KNOBS,  # the link kinds' knobs and ranges are the fake's own (its --faults)
}
DEFAULTS: dict[str, float] = {
    "jump_m": 5.0,
    "drift_m_s": 0.5,
    "relative_bearing_deg": 90.0,
    "eph_growth_m_s": 1.0,
    "period_s": 2.0,
    "duty": 0.5,
    "rate_hz": 1.0,
    "delay_s": 1.0,
}


@dataclass(frozen=True)
class PlannedFault:
    """One validated ``[[faults]]`` entry: its trigger, and what the vehicle is told."""

    index: int
    kind: str
    duration_s: float
    at_s: float | None
    at_stage: str | None
    at_along_fraction: float | None
    knobs: dict[str, float]  # the fake autopilot's names, bearings absolute
    params: dict[str, float]  # what the Param plugin sets before injecting (SIM_GPS_*, ...)

    @property
    def is_link(self) -> bool:
        return self.kind in LINK_KINDS

    @property
    def label(self) -> str:
        key, val = next(
            (k, v)
            for k, v in (
                ("at_s", self.at_s),
                ("at_stage", self.at_stage),
                ("at_along_fraction", self.at_along_fraction),
            )
            if v is not None
        )
        return f"{self.kind} {key}={val} for {self.duration_s:g} s"


def _plan_one(sc: Scenario, i: int, f: FaultSpec) -> PlannedFault:
    label = sc.source.name if sc.source else sc.name
    where = f"{label}: faults[{i}]"
    if f.kind not in KNOBS:
        known = ", ".join(KNOBS)
        raise ScenarioError(f"{where}.kind: unknown fault kind {f.kind!r} (known: {known})")
    allowed = KNOBS[f.kind]
    given: dict[str, float] = {}
    for key, value in f.params.items():
        if key not in allowed:
            ok = ", ".join(allowed) or "none"
            raise ScenarioError(f"{where}.{key}: unknown knob for {f.kind!r} (knobs: {ok})")
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise ScenarioError(f"{where}.{key}: expected a number, got {value!r}")
        lo, hi = allowed[key]
        if not (math.isfinite(value) and lo <= value <= hi):
            raise ScenarioError(f"{where}.{key}: must be in [{lo:g}, {hi:g}], got {value!r}")
        given[key] = float(value)
    if "bearing_deg" in given and "relative_bearing_deg" in given:
        raise ScenarioError(f"{where}: give bearing_deg or relative_bearing_deg, not both")
    v = {k: given.get(k, DEFAULTS.get(k, 0.0)) for k in allowed}
    bearing = 0.0
    if f.kind in ("jump", "drift"):
        if "bearing_deg" in given:
            bearing = given["bearing_deg"]
        else:
            bearing = math.degrees(sc.frame.bearing_rad) + v["relative_bearing_deg"]
        bearing = math.remainder(bearing, 360.0)
    knobs: dict[str, float]
    params: dict[str, float]
    if f.kind == "jump":
        knobs = {"jump_m": v["jump_m"], "jump_bearing_deg": bearing}
        params = {"SIM_GPS_JUMP": v["jump_m"], "SIM_GPS_DRIFT": 0.0, "SIM_GPS_BEAR": bearing}
    elif f.kind == "drift":
        if v["drift_m_s"] <= 0:
            raise ScenarioError(f"{where}.drift_m_s: must be > 0 for a drift")
        knobs = {"drift_m_s": v["drift_m_s"], "drift_bearing_deg": bearing}
        params = {"SIM_GPS_DRIFT": v["drift_m_s"], "SIM_GPS_BEAR": bearing}
    elif f.kind == "degraded":
        knobs = {"eph_growth_m_s": v["eph_growth_m_s"]}
        params = {"SIM_GPS_EPH_RT": v["eph_growth_m_s"]}
    elif f.kind == "intermittent":
        knobs = {"period_s": v["period_s"], "duty": v["duty"]}
        params = {"SIM_GPS_PERIOD": v["period_s"], "SIM_GPS_DUTY": v["duty"]}
    elif f.kind == "slow":
        knobs = {"rate_hz": v["rate_hz"]}
        params = {"SIM_GPS_SLOW_HZ": v["rate_hz"]}
    elif f.kind == "delayed":
        knobs = {"delay_s": v["delay_s"]}
        params = {"SIM_GPS_DELAY": v["delay_s"]}
    elif f.kind == "link_degraded":
        knobs = {k: given[k] for k in allowed if k in given}
        if not knobs:
            raise ScenarioError(
                f"{where}: link_degraded needs at least one of {', '.join(allowed)}"
            )
        names = {
            "loss_pct": "SIM_LINK_LOSS",
            "uplink_loss_pct": "SIM_LINK_ULOSS",
            "latency_s": "SIM_LINK_LAT",
            "jitter_s": "SIM_LINK_JIT",
        }
        params = {names[k]: val for k, val in knobs.items()}
    else:  # off, stuck, link_outage
        knobs, params = {}, {}
    if f.kind == "link_outage" and f.duration_s <= 0:
        raise ScenarioError(f"{where}.duration_s: a link outage needs a duration > 0")
    return PlannedFault(
        i, f.kind, f.duration_s, f.at_s, f.at_stage, f.at_along_fraction, knobs, params
    )


def plan_faults(sc: Scenario) -> list[PlannedFault]:
    """Validate every fault of ``sc``; raises :class:`ScenarioError` naming the entry."""
    return [_plan_one(sc, i, f) for i, f in enumerate(sc.faults)]


def timeline_entries(sc: Scenario) -> list[dict[str, Any]]:
    """The ``at_s`` faults as the bundled fake autopilot's timeline (``--faults`` JSON)."""
    return [
        {"kind": p.kind, "at_s": p.at_s, "duration_s": p.duration_s, **p.knobs}
        for p in plan_faults(sc)
        if p.at_s is not None
    ]
