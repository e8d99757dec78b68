"""The soak matrix file (``scenarios/soak/*.toml``) and its schema: scenario x fault kind x
onset x duration x wind (x GPS-loss policy) cells, the ``[soak]`` settings, the pass criteria.

Values are checked with the scenario validator's schema (``scenario.Key``, ``check_table``,
``check_value``); every scenario a matrix names is loaded and every cell's fault is checked by
the fault engine, so a bad matrix fails at load, before anything is launched.
"""

from __future__ import annotations

import hashlib
import itertools
import math
import os
import re
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

from fake_autopilot import simspeed

from ..scenario import (
    Key,
    Scenario,
    ScenarioError,
    check_table,
    check_value,
    load_scenario,
    read_toml,
    resolve_scenario,
)

FAULT_KINDS = (
    "none", "off", "stuck", "jump", "drift", "degraded", "intermittent", "slow", "delayed",
    "link_outage", "link_degraded",
)  # fmt: skip
POLICIES = ("continue", "hover", "land", "abort")
STAGES = ("connect", "ready", "arm", "takeoff", "climb", "offboard", "track", "hold", "land")


class SoakError(ValueError):
    """Bad input to the soak command: printed as one line, exit code 2."""


@dataclass(frozen=True)
class Onset:
    """When a fault starts: ``along:F`` (fraction of A1->A2), ``stage:NAME``, ``at:S`` (sim s)."""

    kind: str
    value: float | str

    @classmethod
    def parse(cls, text: str, where: str) -> Onset:
        m = re.fullmatch(r"(along|stage|at):(.+)", str(text).strip())
        if not m:
            raise SoakError(f"{where}: expected 'along:F', 'stage:NAME' or 'at:S', got {text!r}")
        kind, raw = m.groups()
        if kind == "stage":
            if raw not in STAGES:
                raise SoakError(f"{where}: unknown stage {raw!r} (stages: {', '.join(STAGES)})")
            return cls(kind, raw)
        try:
            v = float(raw)
        except ValueError:
            raise SoakError(f"{where}: {raw!r} is not a number") from None
        if not math.isfinite(v) or (kind == "along" and not 0 <= v <= 1) or v < 0:
            raise SoakError(f"{where}: {text!r} out of range (along: [0, 1], at: >= 0)")
        return cls(kind, v)

    @property
    def label(self) -> str:
        v = f"{self.value:g}" if isinstance(self.value, float) else self.value
        return f"{self.kind}:{v}"

    def trigger(self) -> dict[str, Any]:
        key = {"along": "at_along_fraction", "stage": "at_stage", "at": "at_s"}[self.kind]
        return {key: self.value}


@dataclass(frozen=True)
class Cell:
    """One point of the matrix (every run of it differs only by seed)."""

    index: int
    scenario: str
    fault: str
    onset: Onset | None
    duration_s: float
    wind: tuple[float, float]
    policy: str | None

    @property
    def key(self) -> str:
        onset = self.onset.label if self.onset else "-"
        pol = self.policy or "scenario"
        wind = f"{self.wind[0]:g},{self.wind[1]:g}"
        return f"{self.scenario} | {self.fault} | {onset} | {self.duration_s:g}s | w{wind} | {pol}"

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> Cell:
        """The inverse of ``to_dict`` (a worker's payload)."""
        onset = Onset.parse(d["onset"], "onset") if d["onset"] else None
        wind = (float(d["wind"][0]), float(d["wind"][1]))
        return cls(d["cell"], d["scenario"], d["fault"], onset, d["duration_s"], wind, d["policy"])

    def to_dict(self) -> dict[str, Any]:
        return {
            "cell": self.index,
            "cell_key": self.key,
            "scenario": self.scenario,
            "fault": self.fault,
            "onset": self.onset.label if self.onset else None,
            "duration_s": self.duration_s,
            "wind": list(self.wind),
            "policy": self.policy,
        }


@dataclass(frozen=True)
class Criteria:
    """Pass criteria of one mission (documented in ``docs/gps-faults.md``)."""

    max_touchdown_m_s: float = 1.5
    # Policy -> (base_m, per_s): max cross-track during the fault <= base + per_s * duration.
    cross_track: dict[str, tuple[float, float]] = field(
        default_factory=lambda: {
            "continue": (1.0, 0.25),
            "hover": (1.0, 0.25),
            "land": (1.5, 0.3),
            "abort": (1.5, 0.3),
        }
    )
    baseline_cross_track_m: float = 1.0  # no fault: max cross-track while tracking
    recover_m: float = 0.5  # "recovered": |cross-track| within this until the end
    max_mission_s: float = 240.0  # sim seconds from launch to the end
    allow_failsafe: bool = True  # a failsafe the fault explains is an acceptable end

    def bound_m(self, policy: str, duration_s: float) -> float:
        base, per_s = self.cross_track[policy]
        return base + per_s * duration_s

    def to_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d["cross_track"] = {k: list(v) for k, v in self.cross_track.items()}
        return d

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> Criteria:
        d = dict(d)
        d["cross_track"] = {k: tuple(v) for k, v in d["cross_track"].items()}
        return cls(**d)


@dataclass(frozen=True)
class Matrix:
    """A validated matrix file: its cells, the soak settings, the criteria."""

    path: Path
    name: str
    description: str
    sim_speed: float
    workers: int
    run_timeout_s: float
    seeds: int
    cells: tuple[Cell, ...]
    params: dict[str, float]
    knobs: dict[str, dict[str, float]]
    criteria: Criteria
    scenario_paths: dict[str, Path]
    digest: str
    starvation_retries: int = 1

    @property
    def full_runs(self) -> int:
        return len(self.cells) * self.seeds


_SOAK = {
    "name": Key("str", nonempty=True),
    "description": Key("str"),
    "sim_speed": Key("float", lo=simspeed.RANGE[0], hi=simspeed.RANGE[1]),  # or "max"
    "workers": Key("int", lo=1, hi=64),
    "run_timeout_s": Key("float", lo=5.0, hi=3600.0),
    "seeds": Key("int", lo=1, hi=100000),
    "starvation_retries": Key("int", lo=0, hi=5),
}
# The matrix axes are arrays: their elements are checked one by one below.
_MATRIX: dict[str, Key | None] = dict.fromkeys(
    ("scenario", "fault", "onset", "duration_s", "wind", "policy")
)
_CRITERIA: dict[str, Key | None] = {
    "max_touchdown_m_s": Key("float", lo=0.0, hi=1e6),
    "baseline_cross_track_m": Key("float", lo=0.0, hi=1e6),
    "recover_m": Key("float", lo=0.0, hi=1e6),
    "max_mission_s": Key("float", lo=0.0, hi=1e6),
    "cross_track": None,  # policy = [base_m, per_s]
    "allow_failsafe": None,  # a boolean
}
_TOP = ("soak", "matrix", "criteria", "params", "fault_knobs")
_SCENARIO_NAME = Key("str", nonempty=True)
_FAULT = Key("enum", choices=FAULT_KINDS)
_POLICY = Key("enum", choices=POLICIES)
_DURATION = Key("float", lo=0.0, hi=3600.0)
_WIND = Key("float", lo=-30.0, hi=30.0)
_PARAM = Key("float", lo=-1e9, hi=1e9)
_CROSS_TRACK = (Key("float", lo=0.0, hi=1e4), Key("float", lo=0.0, hi=1e3))


def _array(label: str, key: str, v: Any) -> list[Any]:
    """A non-empty TOML array (the scenario schema has scalars only)."""
    if not isinstance(v, list) or not v:
        raise SoakError(f"{label}: {key}: expected a non-empty array, got {v!r}")
    return v


def load_matrix(path: str | os.PathLike[str]) -> Matrix:
    """Read and validate a matrix file (``SoakError`` naming the file and key if bad)."""
    try:
        return _load(Path(path))
    except ScenarioError as e:
        raise SoakError(str(e)) from None


def _load(p: Path) -> Matrix:
    from fake_autopilot.params import ParamError, ParamTable

    from ..fault_plan import plan_faults

    label = p.name
    raw, data = read_toml(p, SoakError, " the matrix file")
    for k in raw:
        if k not in _TOP:
            raise SoakError(f"{label}: {k}: unknown table (known: {', '.join(_TOP)})")
    soak_raw = dict(raw.get("soak", {}))
    max_speed = soak_raw.get("sim_speed", "max") == "max"  # lockstep as fast as it computes
    if max_speed:
        soak_raw.pop("sim_speed", None)
    soak = check_table(label, "soak", soak_raw, _SOAK)
    name = soak.get("name", p.stem)
    if not re.fullmatch(r"[\w.-]+", name):
        raise SoakError(f"{label}: soak.name: expected a plain name, got {name!r}")

    mx = raw.get("matrix")
    if mx is None:
        raise SoakError(f"{label}: matrix: missing required table [matrix]")
    check_table(label, "matrix", mx, _MATRIX)
    if "scenario" not in mx:
        raise SoakError(f"{label}: matrix.scenario: missing required key")
    scen_names = _array(label, "matrix.scenario", mx["scenario"])
    scenario_paths: dict[str, Path] = {}
    scenarios: dict[str, Scenario] = {}
    for i, s in enumerate(scen_names):
        check_value(label, f"matrix.scenario[{i}]", _SCENARIO_NAME, s)
        local = p.parent / (s if s.endswith(".toml") else f"{s}.toml")
        try:
            sp = local if local.is_file() else resolve_scenario(s)
            scenarios[s] = load_scenario(sp)
        except ScenarioError as e:
            raise SoakError(f"{label}: matrix.scenario[{i}]: {e}") from None
        scenario_paths[s] = Path(sp).resolve()

    def axis(key: str, default: list[Any], spec: Key) -> list[Any]:
        values = _array(label, f"matrix.{key}", mx.get(key, default))
        return [check_value(label, f"matrix.{key}[{i}]", spec, v) for i, v in enumerate(values)]

    faults = axis("fault", ["none"], _FAULT)
    onsets = [
        Onset.parse(o, f"{label}: matrix.onset[{i}]")
        for i, o in enumerate(_array(label, "matrix.onset", mx.get("onset", ["along:0.4"])))
    ]
    durations = axis("duration_s", [5.0], _DURATION)
    winds = []
    for i, w in enumerate(_array(label, "matrix.wind", mx.get("wind", [[0.0, 0.0]]))):
        where = f"matrix.wind[{i}]"
        if not isinstance(w, list) or len(w) != 2:
            raise SoakError(f"{label}: {where}: expected [north_m_s, east_m_s], got {w!r}")
        winds.append(tuple(check_value(label, where, _WIND, x) for x in w))
    policies: list[str | None] = [None]
    if "policy" in mx:
        policies = axis("policy", [], _POLICY)

    params: dict[str, float] = {}
    praw = raw.get("params", {})
    if not isinstance(praw, dict):
        raise SoakError(f"{label}: params: expected a table of NAME = value")
    table = ParamTable()
    for k, v in praw.items():
        try:
            params[k] = table.set(k, check_value(label, f"params.{k}", _PARAM, v))
        except ParamError as e:
            raise SoakError(f"{label}: params.{k}: {e}") from None
    knobs: dict[str, dict[str, float]] = {}
    kraw = raw.get("fault_knobs", {})
    if not isinstance(kraw, dict):
        raise SoakError(f"{label}: fault_knobs: expected a table per fault kind")
    for kind, kv in kraw.items():
        if kind not in FAULT_KINDS or kind == "none" or not isinstance(kv, dict):
            raise SoakError(f"{label}: fault_knobs.{kind}: expected a table for a fault kind")
        knobs[kind] = dict(kv)
    criteria = _criteria(label, raw.get("criteria", {}))

    cells: list[Cell] = []
    keys: set[str] = set()
    for s, f, o, d, w, pol in itertools.product(
        scen_names, faults, onsets, durations, winds, policies
    ):
        if f == "none":  # a baseline: onset and duration do not apply, one cell per rest
            o, d = None, 0.0
        cell = Cell(len(cells), s, f, o, float(d), (float(w[0]), float(w[1])), pol)
        if cell.key in keys:
            continue
        keys.add(cell.key)
        cells.append(cell)
        if f != "none":  # the fault engine must accept it (knob names and ranges)
            try:
                plan_faults(cell_scenario(scenarios[s], cell, knobs, 0))
            except ScenarioError as e:
                raise SoakError(f"{label}: cell {cell.key}: {e}") from None
    return Matrix(
        path=p.resolve(),
        name=name,
        description=soak.get("description", ""),
        sim_speed=simspeed.MAX if max_speed else float(soak["sim_speed"]),
        workers=int(soak.get("workers", 2)),
        run_timeout_s=float(soak.get("run_timeout_s", 120.0)),
        seeds=int(soak.get("seeds", 1)),
        cells=tuple(cells),
        params=params,
        knobs=knobs,
        criteria=criteria,
        scenario_paths=scenario_paths,
        digest=hashlib.sha256(data).hexdigest(),
        starvation_retries=int(soak.get("starvation_retries", 1)),
    )


def _criteria(label: str, c: Any) -> Criteria:
    kw: dict[str, Any] = check_table(label, "criteria", c, _CRITERIA)
    if "allow_failsafe" in kw and not isinstance(kw["allow_failsafe"], bool):
        raise SoakError(f"{label}: criteria.allow_failsafe: expected true or false")
    ct = dict(Criteria().cross_track)
    if "cross_track" in kw:
        if not isinstance(kw["cross_track"], dict):
            raise SoakError(f"{label}: criteria.cross_track: expected policy = [base_m, per_s]")
        for pol, v in kw["cross_track"].items():
            where = f"criteria.cross_track.{pol}"
            if pol not in POLICIES:
                raise SoakError(
                    f"{label}: {where}: unknown policy (policies: {', '.join(POLICIES)})"
                )
            if not isinstance(v, list) or len(v) != 2:
                raise SoakError(f"{label}: {where}: expected [base_m, per_s], got {v!r}")
            base_m, per_s = (
                float(check_value(label, where, spec, x))
                for spec, x in zip(_CROSS_TRACK, v, strict=True)
            )
            ct[pol] = (base_m, per_s)
    kw["cross_track"] = ct
    return Criteria(**kw)


def cell_scenario(
    sc: Scenario, cell: Cell, knobs: dict[str, dict[str, float]], seed: int
) -> Scenario:
    """The scenario a run of ``cell`` flies with ``seed`` (validated)."""
    over: dict[str, Any] = {
        "environment.seed": int(seed),
        "environment.wind_north_m_s": cell.wind[0],
        "environment.wind_east_m_s": cell.wind[1],
    }
    if cell.policy:
        over["gps_loss.policy"] = cell.policy
    if cell.fault == "none":
        over["faults"] = None
    else:
        assert cell.onset is not None
        entry = {
            "kind": cell.fault,
            "duration_s": cell.duration_s,
            **cell.onset.trigger(),
            **knobs.get(cell.fault, {}),
        }
        over["faults"] = [entry]
    return sc.with_overrides(**over)
