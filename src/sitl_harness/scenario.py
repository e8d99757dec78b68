"""Scenario files: one TOML file per flight (``scenarios/*.toml``, documented in
``scenarios/README.md``), loaded into frozen dataclasses and validated.

Every validation failure raises :class:`ScenarioError` with ``"<file>: <dotted.key>: <problem>"``.
"""

from __future__ import annotations

import copy
import itertools
import math
import os
import reprlib
import tomllib
from collections.abc import Mapping
from dataclasses import dataclass, field
from enum import StrEnum
from functools import cached_property
from importlib import resources
from pathlib import Path
from typing import Any

from fake_autopilot import simspeed

from . import argtypes
from .geo import GeoPoint, TrackFrame
from .guidance import GuidanceParams, LawVariant

__all__ = [
    "ENV_VAR",
    "STAGES",
    "ControlMode",
    "EnvironmentConfig",
    "FaultSpec",
    "GpsLossConfig",
    "GpsLossPolicy",
    "GuidanceConfig",
    "MissionConfig",
    "PaperValues",
    "Scenario",
    "ScenarioError",
    "Timeouts",
    "find_scenarios",
    "line_scenario",
    "load_scenario",
    "parse_scenario",
    "resolve_scenario",
    "scenario_dirs",
]

ENV_VAR = "SITL_HARNESS_SCENARIOS"
"""Environment variable: extra scenario directories (``os.pathsep``-separated), searched first."""

STAGES = ("connect", "ready", "arm", "takeoff", "climb", "offboard", "track", "hold", "land")
"""Mission stages, in flight order (the keys of ``[timeouts]``, the values of ``at_stage``)."""

ALTITUDE_CEILING_M = argtypes.ALTITUDE_CEILING_M  # one set of limits for the CLI and the files
MAX_SPEED_M_S = argtypes.MAX_SPEED_M_S
MIN_LINE_LENGTH_M = 1.0
MAX_WAYPOINTS = 100
"""Most intermediate waypoints a mission flight may list (``mission.waypoints``)."""
POLE_KEEP_OUT_M = 1000.0
"""A line passing closer than this to a pole is refused: north and longitude are undefined at
the pole, so neither the local frame of the vehicle nor Table I's degrees mean anything there.
Everywhere else (high latitudes, the antimeridian, both hemispheres) is flown and scored."""


class ScenarioError(ValueError):
    """A scenario file (or override) is invalid; the message names file, key and problem."""


class ControlMode(StrEnum):
    """Offboard interface: roll = tilt Delta (paper) or a velocity vector along the course."""

    ATTITUDE = "attitude"
    VELOCITY = "velocity"
    MISSION = "mission"  # the baseline: the autopilot flies A1->A2 as a two-waypoint mission


class GpsLossPolicy(StrEnum):
    """What the runner does while the GPS is lost."""

    CONTINUE = "continue"
    HOVER = "hover"
    LAND = "land"
    ABORT = "abort"


# --------------------------------------------------------------------------------------------
# dataclasses
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class PaperValues:
    """``[paper]``: A1, A2 as printed (deg) and Table I's printed values (None if absent)."""

    a1: tuple[float, float]
    a2: tuple[float, float]
    setting_distance_m: float | None = None
    actual_distance_m: float | None = None
    orbital_error_pct: float | None = None
    rmse_la_deg: float | None = None
    rmse_lo_deg: float | None = None


@dataclass(frozen=True)
class MissionConfig:
    """``[mission]``: altitude above home (m), speed (m/s), acceptance radius at A2 (m), offboard
    interface, control rate (Hz), lateral start offset from A1 (m, right +), hold at A2 (s),
    how far the start point may be from the vehicle when the mission begins (m), and the
    intermediate waypoints a mission flight (``control = "mission"``) flies between A1 and A2."""

    altitude_m: float
    speed_m_s: float
    control: ControlMode
    acceptance_radius_m: float = 0.3
    control_rate_hz: float = 20.0
    start_offset_m: float = 0.0
    hold_s: float = 2.0
    max_start_distance_m: float = 100.0
    waypoints: tuple[tuple[float, float], ...] = ()


@dataclass(frozen=True)
class GuidanceConfig:
    """``[guidance]``: law variant and gains (see ``guidance.GuidanceParams``)."""

    omega_rad_s: float
    delta_rad_s: float
    variant: LawVariant = LawVariant.SOFT_LANDING
    phi_rad: float = 0.2
    eps_m: float = 1.0
    tilt_max_deg: float = 30.0


@dataclass(frozen=True)
class EnvironmentConfig:
    """``[environment]``: steady wind (m/s), gust 1-sigma (m/s), Gauss-Markov GPS error
    (horizontal 1-sigma m, correlation time s), GPS rate (Hz), random seed."""

    wind_north_m_s: float = 0.0
    wind_east_m_s: float = 0.0
    gust_std_m_s: float = 0.0
    gps_noise_m: float = 0.02
    gps_noise_tau_s: float = 1.0
    gps_rate_hz: float = 10.0
    seed: int = 0


@dataclass(frozen=True)
class Timeouts:
    """``[timeouts]``: per-stage limits in sim seconds; ``track_s = 0`` means derived
    (:meth:`Scenario.track_timeout_s`)."""

    connect_s: float = 30.0
    ready_s: float = 60.0
    arm_s: float = 10.0
    takeoff_s: float = 30.0
    climb_s: float = 30.0
    offboard_s: float = 10.0
    track_s: float = 0.0
    hold_s: float = 10.0
    land_s: float = 60.0


@dataclass(frozen=True)
class FaultSpec:
    """One ``[[faults]]`` entry: ``kind``, exactly one trigger (``at_s`` sim time,
    ``at_stage`` stage start, ``at_along_fraction`` of A1->A2), ``duration_s``, and every other
    key of the entry in ``params`` (interpreted by the fault engine, per kind)."""

    kind: str
    duration_s: float
    at_s: float | None = None
    at_stage: str | None = None
    at_along_fraction: float | None = None
    params: dict[str, Any] = field(default_factory=dict)

    @property
    def trigger(self) -> tuple[str, float | str]:
        """``(trigger_key, value)``, e.g. ``("at_s", 12.0)``."""
        for key in ("at_s", "at_stage", "at_along_fraction"):
            val = getattr(self, key)
            if val is not None:
                return key, val
        raise AssertionError("FaultSpec without trigger")  # prevented by validation


@dataclass(frozen=True)
class GpsLossConfig:
    """``[gps_loss]``: policy while the GPS is lost."""

    policy: GpsLossPolicy = GpsLossPolicy.HOVER


@dataclass(frozen=True)
class Scenario:
    """A validated scenario. ``source`` is the file it came from (None if built in memory)."""

    name: str
    description: str
    paper: PaperValues
    mission: MissionConfig
    guidance: GuidanceConfig
    environment: EnvironmentConfig
    timeouts: Timeouts
    faults: tuple[FaultSpec, ...]
    gps_loss: GpsLossConfig
    source: Path | None = field(default=None, compare=False)
    raw: dict[str, Any] = field(default_factory=dict, compare=False, repr=False)

    @property
    def a1(self) -> GeoPoint:
        """Start point A1 (altitude 0: ground level at the point)."""
        return GeoPoint(*self.paper.a1)

    @property
    def a2(self) -> GeoPoint:
        """End point A2."""
        return GeoPoint(*self.paper.a2)

    @cached_property
    def frame(self) -> TrackFrame:
        """WGS84 tangent plane about A1 with the track A1->A2."""
        return TrackFrame(self.a1, self.a2)

    def guidance_params(self) -> GuidanceParams:
        """The law's parameters (validated): gains from ``[guidance]``, ``v`` from ``[mission]``;
        ``min_speed_m_s = min(0.5, speed/2)``."""
        g = self.guidance
        v = self.mission.speed_m_s
        return GuidanceParams(
            variant=g.variant,
            speed_m_s=v,
            omega_rad_s=g.omega_rad_s,
            delta_rad_s=g.delta_rad_s,
            phi_rad=g.phi_rad,
            eps_m=g.eps_m,
            tilt_max_rad=math.radians(g.tilt_max_deg),
            min_speed_m_s=min(0.5, 0.5 * v),
        ).validate()

    def path_length_m(self) -> float:
        """Horizontal length of the path flown: A1 -> ``mission.waypoints`` -> A2 (|A1A2|
        without waypoints), in the tangent plane at A1."""
        if not self.mission.waypoints:
            return self.frame.length_m
        pts = [(0.0, 0.0)]
        for lat, lon in self.mission.waypoints:
            n, e, _ = self.frame.to_ned(lat, lon, 0.0)
            pts.append((n, e))
        n, e, _ = self.frame.to_ned(self.a2.lat_deg, self.a2.lon_deg, 0.0)
        pts.append((n, e))
        return sum(math.dist(a, b) for a, b in itertools.pairwise(pts))

    def track_timeout_s(self) -> float:
        """``timeouts.track_s``, or if 0: ``2 (path + |start_offset|) / speed + 10 s`` (the
        path is |A1A2|, or A1 -> waypoints -> A2 for a mission with waypoints)."""
        if self.timeouts.track_s > 0:
            return self.timeouts.track_s
        dist = self.path_length_m() + abs(self.mission.start_offset_m)
        return 2.0 * dist / self.mission.speed_m_s + 10.0

    def with_overrides(self, **overrides: Any) -> Scenario:
        """A new validated scenario with some keys replaced.

        Keys are dotted (``"mission.control"``), double-underscored (``mission__control``) or
        flat (``seed``) when the flat name is unique across sections. ``"faults"`` replaces the
        whole list; a value of ``None`` removes the key (back to its default).
        """
        raw = copy.deepcopy(self.raw) if self.raw else self.to_dict()
        label = f"{self.source.name if self.source else self.name} (overrides)"
        for key, value in overrides.items():
            dotted = _resolve_override_key(label, key.replace("__", "."))
            if dotted == "faults":
                if value is None:
                    raw.pop("faults", None)
                else:
                    raw["faults"] = copy.deepcopy(list(value))
                continue
            section, sub = dotted.split(".", 1)
            table = raw.setdefault(section, {})
            if not isinstance(table, dict):
                raise ScenarioError(f"{label}: {section}: must be a table")
            if value is None:
                table.pop(sub, None)
            else:
                table[sub] = copy.deepcopy(value)
        return parse_scenario(raw, label, source=self.source)

    def to_dict(self) -> dict[str, Any]:
        """Normalised values (defaults filled in), TOML/JSON-friendly."""
        out: dict[str, Any] = {
            "scenario": {"name": self.name, "description": self.description},
            "paper": _dc_dict(self.paper),
            "mission": _dc_dict(self.mission),
            "guidance": _dc_dict(self.guidance),
            "environment": _dc_dict(self.environment),
            "timeouts": _dc_dict(self.timeouts),
            "gps_loss": _dc_dict(self.gps_loss),
            "faults": [],
        }
        out["paper"]["a1"] = list(self.paper.a1)
        out["paper"]["a2"] = list(self.paper.a2)
        if self.mission.waypoints:
            out["mission"]["waypoints"] = [list(w) for w in self.mission.waypoints]
        else:  # absent, as before waypoints existed: the summaries of line flights unchanged
            del out["mission"]["waypoints"]
        for f in self.faults:
            d = {k: v for k, v in _dc_dict(f).items() if v is not None and k != "params"}
            d.update(copy.deepcopy(f.params))
            out["faults"].append(d)
        return out


def _dc_dict(obj: Any) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for name in obj.__dataclass_fields__:
        val = getattr(obj, name)
        out[name] = val.value if isinstance(val, StrEnum) else val
    return out


# --------------------------------------------------------------------------------------------
# schema
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class _Key:
    kind: str  # "float" | "int" | "str" | "latlon" | "latlons" | "enum"
    required: bool = False
    lo: float | None = None
    lo_open: bool = False
    hi: float | None = None
    hi_open: bool = False
    choices: tuple[str, ...] = ()
    nonempty: bool = False


def _f(lo: float | None = None, hi: float | None = None, **kw: Any) -> _Key:
    return _Key("float", lo=lo, hi=hi, **kw)


Key = _Key  # public for other schemas (the soak matrix)


_POS = {"lo": 0.0, "lo_open": True}
_NONNEG = {"lo": 0.0}

_SCHEMA: dict[str, dict[str, _Key]] = {
    "scenario": {
        "name": _Key("str", required=True, nonempty=True),
        "description": _Key("str"),
    },
    "paper": {
        "a1": _Key("latlon", required=True),
        "a2": _Key("latlon", required=True),
        "setting_distance_m": _f(**_POS),
        "actual_distance_m": _f(**_POS),
        "orbital_error_pct": _f(-100.0, 100.0),
        "rmse_la_deg": _f(**_NONNEG),
        "rmse_lo_deg": _f(**_NONNEG),
    },
    "mission": {
        "altitude_m": _f(0.0, ALTITUDE_CEILING_M, lo_open=True, required=True),
        "speed_m_s": _f(0.0, MAX_SPEED_M_S, lo_open=True, required=True),
        "control": _Key("enum", required=True, choices=tuple(m.value for m in ControlMode)),
        "acceptance_radius_m": _f(0.0, 10.0, lo_open=True),
        "control_rate_hz": _f(1.0, 250.0),
        "start_offset_m": _f(-50.0, 50.0),
        "hold_s": _f(0.0, 600.0),
        "max_start_distance_m": _f(0.0, 100_000.0, lo_open=True),
        "waypoints": _Key("latlons", hi=MAX_WAYPOINTS),
    },
    "guidance": {
        "omega_rad_s": _f(0.0, 10.0, lo_open=True, required=True),
        "delta_rad_s": _f(0.0, 10.0, lo_open=True, required=True),
        "variant": _Key("enum", choices=tuple(v.value for v in LawVariant)),
        "phi_rad": _f(0.0, math.pi, lo_open=True),
        "eps_m": _f(0.0, 100.0, lo_open=True),
        "tilt_max_deg": _f(0.0, 60.0, lo_open=True),
    },
    "environment": {
        "wind_north_m_s": _f(-30.0, 30.0),
        "wind_east_m_s": _f(-30.0, 30.0),
        "gust_std_m_s": _f(0.0, 10.0),
        "gps_noise_m": _f(0.0, 10.0),
        "gps_noise_tau_s": _f(0.0, 3600.0, lo_open=True),
        "gps_rate_hz": _f(0.0, 100.0, lo_open=True),
        "seed": _Key("int", lo=0, hi=simspeed.SEED_LIMIT - 1),
    },
    "timeouts": {
        **{f"{s}_s": _f(0.0, 3600.0, lo_open=True) for s in STAGES if s != "track"},
        "track_s": _f(0.0, 3600.0),
    },
    "gps_loss": {
        "policy": _Key("enum", choices=tuple(p.value for p in GpsLossPolicy)),
    },
}
_REQUIRED_SECTIONS = ("scenario", "paper", "mission", "guidance")
_FAULT_KEYS: dict[str, _Key] = {
    "kind": _Key("str", required=True, nonempty=True),
    "duration_s": _f(0.0, 3600.0, required=True),
    "at_s": _f(0.0, 3600.0),
    "at_stage": _Key("enum", choices=STAGES),
    "at_along_fraction": _f(0.0, 1.0),
}
_TRIGGERS = ("at_s", "at_stage", "at_along_fraction")


def _type_name(v: Any) -> str:
    return type(v).__name__


_REPR = reprlib.Repr()
_REPR.maxlevel, _REPR.maxlist, _REPR.maxlong, _REPR.maxstring = 3, 6, 24, 60
MAX_NESTING = 16
"""Deepest array/table nesting accepted in a free fault value (a TOML file can nest thousands)."""


def _show(value: Any) -> str:
    """``repr`` cut short: a value in an error line never makes it longer than a line (an
    integer of 400 digits, an array nested 3,000 deep)."""
    return _REPR.repr(value)


def _bound(x: float) -> str:
    """A schema bound as an error line shows it: an integer in full, a float short."""
    return str(x) if isinstance(x, int) else f"{x:g}"


def check_value(label: str, key: str, spec: _Key, value: Any) -> Any:
    """One value against its schema entry; ``ScenarioError`` naming ``label: key`` if bad."""
    return _check(label, key, spec, value)


def _check(label: str, key: str, spec: _Key, value: Any) -> Any:
    def err(problem: str) -> ScenarioError:
        return ScenarioError(f"{label}: {key}: {problem}")

    if spec.kind == "str" or spec.kind == "enum":
        if not isinstance(value, str):
            raise err(f"expected a string, got {_type_name(value)} {_show(value)}")
        if spec.nonempty and not value.strip():
            raise err("must not be empty")
        if spec.kind == "enum" and value not in spec.choices:
            choices = ", ".join(repr(c) for c in spec.choices)
            raise err(f"must be one of {choices}, got {_show(value)}")
        return value
    if spec.kind == "latlon":
        if not isinstance(value, list | tuple) or len(value) != 2:
            raise err(f"expected [lat, lon] (2 numbers), got {_show(value)}")
        lat = _check(label, f"{key}[0] (lat)", _f(-90.0, 90.0), value[0])
        lon = _check(label, f"{key}[1] (lon)", _f(-180.0, 180.0), value[1])
        return (lat, lon)
    if spec.kind == "latlons":
        if not isinstance(value, list | tuple):
            raise err(f"expected an array of [lat, lon] pairs, got {_show(value)}")
        if spec.hi is not None and len(value) > spec.hi:
            raise err(f"at most {spec.hi:g} waypoints, got {len(value)}")
        return tuple(_check(label, f"{key}[{i}]", _Key("latlon"), v) for i, v in enumerate(value))
    if spec.kind == "int":
        if isinstance(value, bool) or not isinstance(value, int):
            raise err(f"expected an integer, got {_type_name(value)} {_show(value)}")
        num: float = value
    else:
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise err(f"expected a number, got {_type_name(value)} {_show(value)}")
        try:
            num = float(value)
        except OverflowError:  # an integer of hundreds of digits
            raise err(f"out of range, got {_show(value)}") from None
        if not math.isfinite(num):
            raise err(f"must be finite, got {_show(value)}")
    if spec.lo is not None:
        if spec.lo_open and not num > spec.lo:
            raise err(f"must be > {_bound(spec.lo)}, got {_show(value)}")
        if not spec.lo_open and not num >= spec.lo:
            raise err(f"must be >= {_bound(spec.lo)}, got {_show(value)}")
    if spec.hi is not None:
        if spec.hi_open and not num < spec.hi:
            raise err(f"must be < {_bound(spec.hi)}, got {_show(value)}")
        if not spec.hi_open and not num <= spec.hi:
            raise err(f"must be <= {_bound(spec.hi)}, got {_show(value)}")
    return num


def _table(label: str, raw: Mapping[str, Any], section: str) -> dict[str, Any]:
    """Validate one section: unknown keys, missing required keys, types, ranges."""
    spec = _SCHEMA[section]
    tbl = raw.get(section)
    if tbl is None:
        if section in _REQUIRED_SECTIONS:
            raise ScenarioError(f"{label}: {section}: missing required section [{section}]")
        tbl = {}
    return check_table(label, section, tbl, spec)


def check_table(
    label: str, section: str, tbl: Any, spec: Mapping[str, Key | None]
) -> dict[str, Any]:
    """Validate table ``section`` against ``spec`` (a table, no unknown keys, required keys,
    types, ranges); the values that are present. A ``None`` entry: any value, the caller
    checks it. Public: the soak matrix uses this schema."""
    if not isinstance(tbl, dict):
        raise ScenarioError(f"{label}: {section}: expected a table, got {_type_name(tbl)}")
    for key in tbl:
        if key not in spec:
            raise ScenarioError(f"{label}: {section}.{key}: unknown key (known: {', '.join(spec)})")
    out: dict[str, Any] = {}
    for key, kspec in spec.items():
        if key not in tbl:
            if kspec is not None and kspec.required:
                raise ScenarioError(f"{label}: {section}.{key}: missing required key")
            continue
        val = tbl[key]
        out[key] = val if kspec is None else _check(label, f"{section}.{key}", kspec, val)
    return out


def _fault(label: str, idx: int, entry: Any) -> FaultSpec:
    base = f"faults[{idx}]"
    if not isinstance(entry, dict):
        raise ScenarioError(f"{label}: {base}: expected a table, got {_type_name(entry)}")
    vals: dict[str, Any] = {}
    for key, kspec in _FAULT_KEYS.items():
        if key in entry:
            vals[key] = _check(label, f"{base}.{key}", kspec, entry[key])
        elif kspec.required:
            raise ScenarioError(f"{label}: {base}.{key}: missing required key")
    triggers = [k for k in _TRIGGERS if k in vals]
    if len(triggers) != 1:
        raise ScenarioError(
            f"{label}: {base}: needs exactly one trigger of at_s | at_stage | "
            f"at_along_fraction, got {triggers or 'none'}"
        )
    params: dict[str, Any] = {}
    for key, val in entry.items():
        if key in _FAULT_KEYS:
            continue
        _check_free_value(label, f"{base}.{key}", val)
        params[key] = copy.deepcopy(val)
    return FaultSpec(params=params, **vals)


def _check_free_value(label: str, key: str, val: Any, depth: int = 0) -> None:
    if depth > MAX_NESTING:
        raise ScenarioError(f"{label}: {key}: nested more than {MAX_NESTING} deep")
    if isinstance(val, float) and not math.isfinite(val):
        raise ScenarioError(f"{label}: {key}: must be finite, got {val!r}")
    if isinstance(val, int) and not isinstance(val, bool) and abs(val) >= 2**63:
        raise ScenarioError(f"{label}: {key}: out of range, got {_show(val)}")
    if isinstance(val, list):
        for i, x in enumerate(val):
            _check_free_value(label, f"{key}[{i}]", x, depth + 1)
    elif isinstance(val, dict):
        for k, x in val.items():
            _check_free_value(label, f"{key}.{k}", x, depth + 1)


def parse_scenario(raw: Mapping[str, Any], label: str, source: Path | None = None) -> Scenario:
    """Validate a TOML-like mapping into a :class:`Scenario` (``label`` prefixes errors)."""
    if not isinstance(raw, Mapping):
        raise ScenarioError(f"{label}: expected a table at top level")
    known = set(_SCHEMA) | {"faults"}
    for key in raw:
        if key not in known:
            raise ScenarioError(
                f"{label}: {key}: unknown section (known: {', '.join(sorted(known))})"
            )
    t = {section: _table(label, raw, section) for section in _SCHEMA}

    name_problem = argtypes.name_problem(t["scenario"]["name"])
    if name_problem:
        raise ScenarioError(f"{label}: scenario.name: {name_problem}")
    a1, a2 = t["paper"]["a1"], t["paper"]["a2"]
    if a1 == a2:
        raise ScenarioError(f"{label}: paper.a2: must differ from paper.a1, both are {list(a1)}")
    frame = TrackFrame(GeoPoint(*a1), GeoPoint(*a2))
    if frame.length_m < MIN_LINE_LENGTH_M:
        raise ScenarioError(
            f"{label}: paper.a2: A1->A2 is {frame.length_m:.3f} m long, must be >= "
            f"{MIN_LINE_LENGTH_M:g} m"
        )
    pole, pole_m = frame.nearest_pole()
    if pole_m < POLE_KEEP_OUT_M:
        raise ScenarioError(
            f"{label}: paper: A1->A2 passes {pole_m:.0f} m from the {pole} pole; lines within "
            f"{POLE_KEEP_OUT_M:g} m of a pole are refused (north and longitude are undefined there)"
        )

    mission = MissionConfig(**{**t["mission"], "control": ControlMode(t["mission"]["control"])})
    if mission.waypoints and mission.control != ControlMode.MISSION:
        raise ScenarioError(
            f"{label}: mission.waypoints: only a mission flight flies waypoints (mission.control "
            f'= "mission"); the law flies the straight line A1->A2 (control = '
            f'"{mission.control.value}")'
        )
    gvals = dict(t["guidance"])
    gvals["variant"] = LawVariant(gvals.get("variant", LawVariant.SOFT_LANDING))
    guidance = GuidanceConfig(**gvals)
    timeouts = Timeouts(**t["timeouts"])
    if timeouts.hold_s < mission.hold_s:
        raise ScenarioError(
            f"{label}: timeouts.hold_s: must be >= mission.hold_s ({mission.hold_s:g}), "
            f"got {timeouts.hold_s:g}"
        )
    faults_raw = raw.get("faults", [])
    if not isinstance(faults_raw, list):
        raise ScenarioError(
            f"{label}: faults: expected an array of tables [[faults]], got {_type_name(faults_raw)}"
        )
    sc = Scenario(
        name=t["scenario"]["name"],
        description=t["scenario"].get("description", ""),
        paper=PaperValues(**t["paper"]),
        mission=mission,
        guidance=guidance,
        environment=EnvironmentConfig(**t["environment"]),
        timeouts=timeouts,
        faults=tuple(_fault(label, i, f) for i, f in enumerate(faults_raw)),
        gps_loss=GpsLossConfig(
            **{k: GpsLossPolicy(v) for k, v in t["gps_loss"].items()},
        ),
        source=source,
        raw=copy.deepcopy(dict(raw)),
    )
    try:
        sc.guidance_params()
    except ValueError as exc:
        msg = str(exc)
        param = msg.split(":", 1)[0]
        key = {
            "omega_rad_s": "guidance.omega_rad_s",
            "delta_rad_s": "guidance.delta_rad_s",
            "phi_rad": "guidance.phi_rad",
            "eps_m": "guidance.eps_m",
            "tilt_max_rad": "guidance.tilt_max_deg",
            "speed_m_s": "mission.speed_m_s",
            "min_speed_m_s": "mission.speed_m_s",
            "variant": "guidance.variant",
        }.get(param, "guidance")
        problem = msg.split(":", 1)[1].strip() if ":" in msg else msg
        raise ScenarioError(f"{label}: {key}: {problem}") from None
    return sc


def _resolve_override_key(label: str, key: str) -> str:
    if key == "faults":
        return key
    if "." in key:
        section, sub = key.split(".", 1)
        if section not in _SCHEMA:
            raise ScenarioError(
                f"{label}: {key}: unknown section {section!r} (known: {', '.join(_SCHEMA)}, faults)"
            )
        if sub not in _SCHEMA[section]:
            raise ScenarioError(
                f"{label}: {key}: unknown key (known: {', '.join(_SCHEMA[section])})"
            )
        return key
    hits = [f"{s}.{key}" for s, spec in _SCHEMA.items() if key in spec]
    if not hits:
        raise ScenarioError(f"{label}: {key}: unknown key")
    if len(hits) > 1:
        raise ScenarioError(f"{label}: {key}: ambiguous, use one of {', '.join(hits)}")
    return hits[0]


# --------------------------------------------------------------------------------------------
# files
# --------------------------------------------------------------------------------------------


def load_scenario(path: str | os.PathLike[str]) -> Scenario:
    """Read and validate a scenario file. A bare name (no ``.toml``, no directory) is looked up
    with :func:`resolve_scenario`."""
    p = Path(path)
    if not p.exists() and p.suffix != ".toml" and len(p.parts) == 1:
        p = resolve_scenario(str(path))
    raw, _ = read_toml(p, ScenarioError)
    return parse_scenario(raw, p.name, source=p.resolve())


def read_toml(path: Path, error: type[Exception], what: str = "") -> tuple[dict[str, Any], bytes]:
    """The TOML document at ``path`` and the bytes it was read from; an unreadable file raises
    ``error("<path>: cannot read<what>: ...")``, an invalid one ``error("<name>: invalid
    TOML: ...")``."""
    try:
        data = path.read_bytes()
    except OSError as exc:
        raise error(f"{path}: cannot read{what}: {exc.strerror or exc}") from None
    try:
        return tomllib.loads(data.decode("utf-8")), data
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
        raise error(f"{path.name}: invalid TOML: {exc}") from None
    except RecursionError:  # tomllib parses nested arrays recursively
        raise error(f"{path.name}: invalid TOML: arrays or tables nested too deeply") from None


def scenario_dirs() -> list[Path]:
    """Search path, in priority order: ``$SITL_HARNESS_SCENARIOS`` entries, ``./scenarios``,
    the repository's ``scenarios/``, the packaged copy (``sitl_harness/_scenarios``)."""
    dirs: list[Path] = []
    env = os.environ.get(ENV_VAR, "")
    dirs.extend(Path(d) for d in env.split(os.pathsep) if d)
    dirs.append(Path.cwd() / "scenarios")
    dirs.append(Path(__file__).resolve().parents[2] / "scenarios")
    try:
        packaged = resources.files("sitl_harness") / "_scenarios"
        if packaged.is_dir():
            dirs.append(Path(str(packaged)))
    except (ModuleNotFoundError, TypeError, OSError):  # pragma: no cover - odd installs
        pass
    out: list[Path] = []
    seen: set[Path] = set()
    for d in dirs:
        key = d.resolve() if d.exists() else d
        if key not in seen and d.is_dir():
            seen.add(key)
            out.append(d)
    return out


def find_scenarios() -> dict[str, Path]:
    """Known scenarios: name (file stem) -> path, first hit along :func:`scenario_dirs` wins.
    Only the top level of each directory is listed (subdirectories such as ``soak/`` are
    reachable by ``resolve_scenario("soak/<name>")``)."""
    found: dict[str, Path] = {}
    for d in scenario_dirs():
        for p in sorted(d.glob("*.toml")):
            found.setdefault(p.stem, p)
    return dict(sorted(found.items()))


def resolve_scenario(name_or_path: str | os.PathLike[str]) -> Path:
    """An existing file path, else ``<dir>/<name>.toml`` along :func:`scenario_dirs`."""
    p = Path(name_or_path)
    if p.is_file():
        return p
    text = str(name_or_path)
    if p.suffix == ".toml" and (p.is_absolute() or len(p.parts) > 1):
        raise ScenarioError(f"{text}: no such scenario file")
    stem = text[: -len(".toml")] if text.endswith(".toml") else text
    for d in scenario_dirs():
        cand = d / f"{stem}.toml"
        if cand.is_file():
            return cand
    known = ", ".join(find_scenarios()) or "(none)"
    raise ScenarioError(f"{text}: unknown scenario; known scenarios: {known}")


def line_scenario(
    a1: tuple[float, float],
    a2: tuple[float, float],
    name: str = "line",
    *,
    altitude_m: float = 5.0,
    speed_m_s: float = 2.0,
    control: str = "velocity",
    **sections: dict[str, Any],
) -> Scenario:
    """A validated scenario for an arbitrary line A1->A2 (defaults as the flight tests').

    ``sections`` add or replace keys per section, e.g. ``guidance={"variant": "paper"}``.
    """
    raw: dict[str, Any] = {
        "scenario": {"name": name, "description": f"line {a1} -> {a2}"},
        "paper": {"a1": list(a1), "a2": list(a2)},
        "mission": {"altitude_m": altitude_m, "speed_m_s": speed_m_s, "control": control},
        "guidance": {"omega_rad_s": 0.5, "delta_rad_s": 0.6},
    }
    for section, values in sections.items():
        if section == "faults":
            raw["faults"] = values
        else:
            raw.setdefault(section, {}).update(values)
    return parse_scenario(raw, name)
