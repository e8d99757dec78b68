"""Soak campaigns: hundreds of seeded missions across a matrix of GPS-dropout cases, in
parallel, resumable, with a report of what held and what broke (``docs/gps-faults.md``).

``sitl-harness soak MATRIX_FILE [--runs N | --duration 2h] [--workers W] [--seed S] [--out DIR]
[--resume]`` (also ``python -m sitl_harness.soak``). The matrix file (``scenarios/soak/*.toml``)
spans scenario x fault kind x onset x duration x wind (x GPS-loss policy) x seed.

* **Isolation**: every mission is its own worker process (``python -c ... _worker_main``) in
  its own session, which launches its own fake autopilot on an ephemeral port; the worker has
  a wall-clock timeout (then its whole process group is killed: a *hang*), and after it exits
  the group must be empty and the fake's port unbound (else a *leak*, then killed and reaped).
  The soak process is a child subreaper (Linux), so nothing a worker leaves behind escapes it.
* **Durability**: each result is appended to ``results.jsonl`` (write, flush, fsync) as it
  finishes; ``--resume`` reads it back (a torn last line is cut off), skips the finished run
  ids and continues the same deterministic sequence. ``soak.json`` records what was asked
  (matrix digest, seed, runs or duration) so a resume cannot mix two different soaks.
* **Pass criteria** per mission (``Criteria``, ``[criteria]`` in the matrix): landed and
  disarmed at the end, in an outcome the policy allows (or in a failsafe the fault explains);
  no touchdown faster than ``max_touchdown_m_s``; max cross-track during the fault within
  ``base_m + per_s * duration_s`` for the policy; no harness error; no leaked process or port;
  within the sim-time budget and the wall timeout.
* **Report** (``report.md`` + ``plots/*.png``, text on stdout): pass rate per matrix cell;
  p50/p95/max of cross-track during and after the fault, time to recover within 0.5 m, final
  error; failsafe actions; crash and hang counts; the soak process's resources over the
  soak (RSS, threads, fds, sockets); every failure with its seed and the command that flies it
  again alone (``--replay RUN_ID``).
"""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import datetime as _dt
import fcntl
import functools
import hashlib
import itertools
import json
import math
import os
import queue
import random
import re
import shutil
import signal
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Iterator
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

from fake_autopilot import proc

from . import argtypes
from .records import write_json_atomic

EXIT_OK, EXIT_FAILED, EXIT_USAGE, EXIT_INTERRUPTED = 0, 1, 2, 130
PROG = "sitl-harness soak"
RESULT_PREFIX = "SOAK-RESULT "
FAULT_KINDS = (
    "none", "off", "stuck", "jump", "drift", "degraded", "intermittent", "slow", "delayed",
    "link_outage", "link_degraded",
)  # fmt: skip
POLICIES = ("continue", "hover", "land", "abort")
STAGES = ("connect", "ready", "arm", "takeoff", "climb", "offboard", "track", "hold", "land")


class SoakError(ValueError):
    """Bad input to the soak command: printed as one line, exit code 2."""


# ==============================================================================================
# The matrix file
# ==============================================================================================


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


_SOAK_KEYS = {
    "name", "description", "sim_speed", "workers", "run_timeout_s", "seeds", "starvation_retries",
}  # fmt: skip
_MATRIX_KEYS = {"scenario", "fault", "onset", "duration_s", "wind", "policy"}
_CRITERIA_KEYS = {
    "max_touchdown_m_s", "cross_track", "baseline_cross_track_m", "recover_m", "max_mission_s",
    "allow_failsafe",
}  # fmt: skip


def _num(where: str, v: Any, lo: float, hi: float, integer: bool = False) -> float:
    if (
        isinstance(v, bool)
        or not isinstance(v, int | float)
        or (integer and not isinstance(v, int))
    ):
        raise SoakError(f"{where}: expected {'an integer' if integer else 'a number'}, got {v!r}")
    if not (math.isfinite(v) and lo <= v <= hi):
        raise SoakError(f"{where}: must be in [{lo:g}, {hi:g}], got {v!r}")
    return v


def _list(where: str, v: Any) -> list[Any]:
    if not isinstance(v, list) or not v:
        raise SoakError(f"{where}: expected a non-empty array, got {v!r}")
    return v


def _unknown(where: str, table: dict[str, Any], known: set[str]) -> None:
    for k in table:
        if k not in known:
            raise SoakError(f"{where}.{k}: unknown key (known: {', '.join(sorted(known))})")


def load_matrix(path: str | os.PathLike[str]) -> Matrix:
    """Read and validate a matrix file; every scenario it names is loaded and every fault is
    checked by the fault engine, so a bad matrix fails here, before anything is launched."""
    from .faults import plan_faults
    from .scenario import ScenarioError, load_scenario, read_toml, resolve_scenario

    p = Path(path)
    label = p.name
    raw, data = read_toml(p, SoakError, " the matrix file")
    _unknown(label, raw, {"soak", "matrix", "criteria", "params", "fault_knobs"})
    soak = raw.get("soak", {})
    if not isinstance(soak, dict):
        raise SoakError(f"{label}: soak: expected a table")
    _unknown(f"{label}: soak", soak, _SOAK_KEYS)
    name = soak.get("name", p.stem)
    if not isinstance(name, str) or not re.fullmatch(r"[\w.-]+", name):
        raise SoakError(f"{label}: soak.name: expected a plain name, got {name!r}")
    description = soak.get("description", "")
    if not isinstance(description, str):
        raise SoakError(f"{label}: soak.description: expected a string")
    sim_speed = float(_num(f"{label}: soak.sim_speed", soak.get("sim_speed", 20.0), 0.05, 200.0))
    workers = int(_num(f"{label}: soak.workers", soak.get("workers", 2), 1, 64, integer=True))
    timeout = float(_num(f"{label}: soak.run_timeout_s", soak.get("run_timeout_s", 120.0), 5, 3600))
    seeds = int(_num(f"{label}: soak.seeds", soak.get("seeds", 1), 1, 100000, integer=True))
    retries = int(
        _num(f"{label}: soak.starvation_retries", soak.get("starvation_retries", 1), 0, 5, True)
    )

    mx = raw.get("matrix")
    if not isinstance(mx, dict):
        raise SoakError(f"{label}: matrix: missing required table [matrix]")
    _unknown(f"{label}: matrix", mx, _MATRIX_KEYS)
    if "scenario" not in mx:
        raise SoakError(f"{label}: matrix.scenario: missing required key")
    scen_names = _list(f"{label}: matrix.scenario", mx["scenario"])
    scenario_paths: dict[str, Path] = {}
    scenarios = {}
    for i, s in enumerate(scen_names):
        where = f"{label}: matrix.scenario[{i}]"
        if not isinstance(s, str) or not s:
            raise SoakError(f"{where}: expected a scenario name or path, got {s!r}")
        local = p.parent / (s if s.endswith(".toml") else f"{s}.toml")
        try:
            sp = local if local.is_file() else resolve_scenario(s)
            scenarios[s] = load_scenario(sp)
        except ScenarioError as e:
            raise SoakError(f"{where}: {e}") from None
        scenario_paths[s] = Path(sp).resolve()
    faults = _list(f"{label}: matrix.fault", mx.get("fault", ["none"]))
    for i, f in enumerate(faults):
        if f not in FAULT_KINDS:
            raise SoakError(
                f"{label}: matrix.fault[{i}]: unknown kind {f!r} (kinds: {', '.join(FAULT_KINDS)})"
            )
    onsets = [
        Onset.parse(o, f"{label}: matrix.onset[{i}]")
        for i, o in enumerate(_list(f"{label}: matrix.onset", mx.get("onset", ["along:0.4"])))
    ]
    durations = [
        float(_num(f"{label}: matrix.duration_s[{i}]", d, 0.0, 3600.0))
        for i, d in enumerate(_list(f"{label}: matrix.duration_s", mx.get("duration_s", [5.0])))
    ]
    winds = []
    for i, w in enumerate(_list(f"{label}: matrix.wind", mx.get("wind", [[0.0, 0.0]]))):
        where = f"{label}: matrix.wind[{i}]"
        if not isinstance(w, list) or len(w) != 2:
            raise SoakError(f"{where}: expected [north_m_s, east_m_s], got {w!r}")
        winds.append((float(_num(where, w[0], -30, 30)), float(_num(where, w[1], -30, 30))))
    policies: list[str | None] = [None]
    if "policy" in mx:
        policies = list(_list(f"{label}: matrix.policy", mx["policy"]))
        for i, pol in enumerate(policies):
            if pol not in POLICIES:
                raise SoakError(
                    f"{label}: matrix.policy[{i}]: unknown policy {pol!r} "
                    f"(policies: {', '.join(POLICIES)})"
                )

    params: dict[str, float] = {}
    praw = raw.get("params", {})
    if not isinstance(praw, dict):
        raise SoakError(f"{label}: params: expected a table of NAME = value")
    from fake_autopilot.params import ParamError, ParamTable

    table = ParamTable()
    for k, v in praw.items():
        try:
            params[k] = table.set(k, float(_num(f"{label}: params.{k}", v, -1e9, 1e9)))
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
    for s, f, o, d, w, pol in itertools.product(
        scen_names, faults, onsets, durations, winds, policies
    ):
        if f == "none":  # a baseline: onset and duration do not apply, one cell per rest
            o, d = None, 0.0
        cell = Cell(len(cells), s, f, o, d, w, pol)
        if any(c.key == cell.key for c in cells):
            continue
        cells.append(cell)
        if f != "none":  # the fault engine must accept it (knob names and ranges)
            try:
                plan_faults(_cell_scenario(scenarios[s], cell, knobs, 0))
            except ScenarioError as e:
                raise SoakError(f"{label}: cell {cell.key}: {e}") from None
    return Matrix(
        path=p.resolve(),
        name=name,
        description=description,
        sim_speed=sim_speed,
        workers=workers,
        run_timeout_s=timeout,
        seeds=seeds,
        cells=tuple(cells),
        params=params,
        knobs=knobs,
        criteria=criteria,
        scenario_paths=scenario_paths,
        digest=hashlib.sha256(data).hexdigest(),
        starvation_retries=retries,
    )


def _criteria(label: str, c: Any) -> Criteria:
    if not isinstance(c, dict):
        raise SoakError(f"{label}: criteria: expected a table")
    _unknown(f"{label}: criteria", c, _CRITERIA_KEYS)
    base = Criteria()
    kw: dict[str, Any] = {}
    for k in ("max_touchdown_m_s", "baseline_cross_track_m", "recover_m", "max_mission_s"):
        if k in c:
            kw[k] = float(_num(f"{label}: criteria.{k}", c[k], 0.0, 1e6))
    if "allow_failsafe" in c:
        if not isinstance(c["allow_failsafe"], bool):
            raise SoakError(f"{label}: criteria.allow_failsafe: expected true or false")
        kw["allow_failsafe"] = c["allow_failsafe"]
    ct = dict(base.cross_track)
    if "cross_track" in c:
        if not isinstance(c["cross_track"], dict):
            raise SoakError(f"{label}: criteria.cross_track: expected policy = [base_m, per_s]")
        for pol, v in c["cross_track"].items():
            where = f"{label}: criteria.cross_track.{pol}"
            if pol not in POLICIES:
                raise SoakError(f"{where}: unknown policy (policies: {', '.join(POLICIES)})")
            if not isinstance(v, list) or len(v) != 2:
                raise SoakError(f"{where}: expected [base_m, per_s], got {v!r}")
            ct[pol] = (float(_num(where, v[0], 0, 1e4)), float(_num(where, v[1], 0, 1e3)))
    kw["cross_track"] = ct
    return Criteria(**kw)


def _cell_scenario(sc: Any, cell: Cell, knobs: dict[str, dict[str, float]], seed: int) -> Any:
    """The scenario a run of ``cell`` flies (validated)."""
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


# ==============================================================================================
# The plan: run k flies cell order[k % n] with seed S + k // n
# ==============================================================================================


@dataclass(frozen=True)
class RunSpec:
    k: int
    run_id: str
    cell: Cell
    rep: int
    seed: int


@functools.lru_cache(maxsize=16)
def _visit_order(n: int) -> tuple[int, ...]:
    """The order runs visit the cells in: a fixed shuffle (it depends only on the number of
    cells), so a partial soak (``--runs`` below the matrix size, ``--duration``) still spans
    every axis of the matrix instead of its first corner."""
    order = list(range(n))
    random.Random(n).shuffle(order)
    return tuple(order)


def run_spec(m: Matrix, k: int, base_seed: int) -> RunSpec:
    """Run ``k`` (id ``r{k:06d}``) flies cell ``order[k % n]`` with seed ``base_seed + k // n``:
    each pass over the matrix is one seed, the same for every cell (paired comparisons)."""
    n = len(m.cells)
    rep = k // n
    return RunSpec(k, f"r{k:06d}", m.cells[_visit_order(n)[k % n]], rep, base_seed + rep)


def plan(m: Matrix, base_seed: int, runs: int | None) -> Iterator[RunSpec]:
    """Runs in order; ``runs=None``: without end (a ``--duration`` soak)."""
    ks = itertools.count() if runs is None else range(runs)
    for k in ks:
        yield run_spec(m, k, base_seed)


def worker_payload(m: Matrix, spec: RunSpec, run_dir: Path) -> dict[str, Any]:
    """Everything a worker process needs (it never reads the matrix file)."""
    return {
        "run_id": spec.run_id,
        "k": spec.k,
        "rep": spec.rep,
        "seed": spec.seed,
        "cell": spec.cell.to_dict(),
        "scenario_path": str(m.scenario_paths[spec.cell.scenario]),
        "knobs": m.knobs,
        "params": m.params,
        "sim_speed": m.sim_speed,
        "criteria": m.criteria.to_dict(),
        "run_dir": str(run_dir),
    }


# ==============================================================================================
# The worker: one mission, in its own process
# ==============================================================================================

WORKER_BOOT = "import sys; from sitl_harness.soak import _worker_main; sys.exit(_worker_main())"


def _worker_main() -> int:
    """Read a payload (JSON) on stdin, fly it, print one ``SOAK-RESULT {...}`` line.

    ``argv``: the soak's pid, the run directory (so a ``ps`` shows which run it is). The
    worker dies with the soak (SIGKILL on the parent's death, set here in the worker itself),
    and its fake autopilot dies with the worker (the launcher's death signal)."""
    import asyncio
    import resource
    import traceback

    if len(sys.argv) > 1:
        proc.die_with_parent(signal.SIGKILL, parent_pid=int(sys.argv[1]))
    payload = json.loads(sys.stdin.read())
    result: dict[str, Any] = {"run_id": payload["run_id"], "status": "crash", "reasons": []}
    mavsdk_tail: list[str] = []
    try:
        from mavsdk.logging import log_subscribe

        def _on_log(level, message, file, line) -> bool:
            mavsdk_tail.append(f"{level.name} {message}")
            del mavsdk_tail[:-20]
            return True  # swallowed: the soak's terminal stays readable

        log_subscribe(_on_log)
        result = asyncio.run(_fly_and_judge(payload))
    except BaseException as e:  # a harness error: report it, never hang or die silently
        tb = traceback.format_exception(type(e), e, e.__traceback__)
        result["reasons"] = [f"harness error: {type(e).__name__}: {e}"]
        result["traceback"] = "".join(tb)[-4000:]
        result["mavsdk_tail"] = mavsdk_tail
    ru = resource.getrusage(resource.RUSAGE_SELF)
    rc = resource.getrusage(resource.RUSAGE_CHILDREN)
    result["worker_maxrss_kb"] = ru.ru_maxrss
    result["fake_maxrss_kb"] = rc.ru_maxrss
    result["cpu_s"] = round(ru.ru_utime + ru.ru_stime + rc.ru_utime + rc.ru_stime, 3)
    sys.stdout.write(RESULT_PREFIX + json.dumps(result, default=_json_default) + "\n")
    sys.stdout.flush()
    return 0 if result.get("status") in ("pass", "fail") else 1


def _json_default(o: Any) -> Any:
    if hasattr(o, "item"):
        return o.item()
    if isinstance(o, Path):
        return str(o)
    return str(o)


async def _fly_and_judge(payload: dict[str, Any]) -> dict[str, Any]:
    from .mission import FlightOptions, fly
    from .scenario import load_scenario

    cd = payload["cell"]
    onset = Onset.parse(cd["onset"], "onset") if cd["onset"] else None
    cell = Cell(cd["cell"], cd["scenario"], cd["fault"], onset, cd["duration_s"],
                tuple(cd["wind"]), cd["policy"])  # fmt: skip
    sc = _cell_scenario(load_scenario(payload["scenario_path"]), cell, payload["knobs"],
                        payload["seed"])  # fmt: skip
    run_dir = Path(payload["run_dir"])
    hooks_box: list[Any] = []
    soak_hooks = _soak_hooks_class()

    def make_hooks(sc_, drone, rec):
        h = soak_hooks(sc_, drone, rec, timed=False)
        hooks_box.append(h)
        return h

    wall0 = time.monotonic()
    out = await fly(
        sc,
        FlightOptions(
            sim_speed=payload["sim_speed"],
            seed=payload["seed"],
            run_dir=run_dir,
            extra_params=dict(payload["params"]),
            hooks=make_hooks,
        ),
    )
    hooks = hooks_box[0] if hooks_box else None
    res = judge(sc, cell, out, hooks, Criteria.from_dict(payload["criteria"]), payload["params"])
    res["wall_s"] = round(time.monotonic() - wall0, 3)
    res["fake_port"] = hooks.port if hooks else None
    res["achieved_speed"] = _finite_or_none(out.result.achieved_speed)
    return res


def _finite_or_none(x: Any) -> float | None:
    try:
        f = float(x)
    except (TypeError, ValueError):
        return None
    return f if math.isfinite(f) else None


FAKE_NICE = 10
"""The soak worker runs its fake autopilot this much nicer than itself: on a loaded machine
the simulator then slows down (its clock drops the debt, sim time stays consistent) rather
than the harness stalling long enough to fire the offboard-loss failsafe (1 s of sim time is
100 ms of wall time at 10x)."""


def _renice_children(nice: int) -> None:
    with contextlib.suppress(OSError):
        for tid in os.listdir("/proc/self/task"):
            with contextlib.suppress(OSError):
                for pid in Path(f"/proc/self/task/{tid}/children").read_text().split():
                    with contextlib.suppress(OSError):
                        os.setpriority(os.PRIO_PROCESS, int(pid), nice)


def _soak_hooks_class() -> type:
    """``SoakHooks``: the scenario's faults (``ScenarioFaults``), plus: after the mission, wait
    (sim time) until the vehicle is disarmed, so the soak judges where its failsafe or landing
    really ended. Built on demand: the soak process itself never loads MAVSDK."""
    from .faults import ScenarioFaults

    class SoakHooks(ScenarioFaults):
        settle_s = 60.0

        def stage_started(self, stage, t: float) -> None:
            if stage.value == "connect":
                _renice_children(FAKE_NICE)
            super().stage_started(stage, t)

        @property
        def port(self) -> int | None:
            url = getattr(self.drone, "url", "") or ""
            m = re.search(r":(\d+)$", url)
            return int(m.group(1)) if m else None

        async def close(self) -> None:
            await super().close()
            d = self.drone
            if d.system is None:
                return
            with contextlib.suppress(Exception):
                await d.wait_until(lambda: not d.tel.armed, self.settle_s, "disarmed at the end")

    return SoakHooks


# -- judging one run --------------------------------------------------------------------------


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
    reader = csv.DictReader(lines)
    if not reader.fieldnames or not set(TRUTH_NUMBERS) <= set(reader.fieldnames):
        return {}
    cols: dict[str, list[Any]] = {k: [] for k in (*TRUTH_NUMBERS, *TRUTH_TEXTS)}
    for r in reader:
        if None in r or None in r.values():
            continue
        try:
            nums = [float(r[k]) for k in TRUTH_NUMBERS]
        except ValueError:
            continue
        for k, v in zip(TRUTH_NUMBERS, nums, strict=True):
            cols[k].append(v)
        for k in TRUTH_TEXTS:
            cols[k].append(r.get(k, ""))
    if not cols["t"]:
        return {}
    return {k: np.array(v) for k, v in cols.items()}


def _pct(values: Any, q: float) -> float | None:
    import numpy as np

    v = np.asarray(values, dtype=float)
    v = v[np.isfinite(v)]
    return float(np.percentile(v, q)) if v.size else None


def judge(
    sc: Any,
    cell: Cell,
    out: Any,
    hooks: Any,
    crit: Criteria,
    params: dict[str, float] | None = None,
) -> dict[str, Any]:
    """Metrics and the pass/fail verdict of one flown mission (from ground truth and events)."""
    import numpy as np

    res = out.result
    run_dir: Path = out.run_dir
    policy = sc.gps_loss.policy.value
    reasons: list[str] = []
    metrics: dict[str, Any] = {}
    texts: list[tuple[float, str]] = []
    fault_events: list[dict[str, Any]] = []
    ev_path = run_dir / "events.jsonl"
    if ev_path.exists():
        for line in ev_path.read_text().splitlines():
            with contextlib.suppress(json.JSONDecodeError):
                ev = json.loads(line)
                if ev.get("kind") == "status":
                    texts.append((ev["t"], ev.get("text", "")))
                elif ev.get("kind") in ("fault", "fault_error"):
                    fault_events.append(ev)
    failsafes = sorted({txt for _, txt in texts if txt.startswith("Failsafe:")})
    truth = read_truth(run_dir / "truth.csv") if (run_dir / "truth.csv").exists() else {}
    if truth and not failsafes:  # a failsafe whose text was lost on a link that was down
        for t_x, new in _offboard_exits(truth):
            during = (truth["t"] >= t_x - 2.0) & (truth["t"] <= t_x)
            if (truth["link_fault"][during] != "").any():
                failsafes.append(f"Failsafe (text lost on the link): Offboard -> {new}")
    verdict: dict[str, Any] = {
        "outcome": res.status.value,
        "stage": res.stage.value if res.stage else None,
        "reason": res.reason,
        "failsafes": failsafes,
        "gps_transitions": [[round(t, 3), w] for t, w in res.gps_transitions],
        "policy": policy,
    }
    if hooks is not None:
        for err in hooks.errors:
            reasons.append(f"harness error: {err}")
    if not truth:
        reasons.append("no ground truth recorded")
        return {**verdict, "status": "fail", "reasons": reasons, "metrics": metrics}

    t = truth["t"]
    armed = truth["armed"] > 0.5
    fr = sc.frame
    n, e, _ = fr.to_ned_many(truth["lat"], truth["lon"], truth["alt"])
    _, cross = fr.track_many(n, e)
    across = np.abs(cross)
    metrics["mission_s"] = float(t[-1])
    st = res.stage_times
    track = st.get("track")
    # -- the fault window, as the vehicle had it (truth log) -----------------------------------
    active = (truth["gps_fault"] != "") | (truth["link_fault"] != "")
    onset = clear = None
    if cell.fault != "none":
        if active.any():
            idx = np.nonzero(active)[0]
            onset, clear = float(t[idx[0]]), float(t[min(idx[-1] + 1, len(t) - 1)])
            metrics["fault_onset_s"] = onset
            metrics["fault_clear_s"] = clear
            metrics["fault_s"] = clear - onset
        elif res.status.value == "completed":
            reasons.append("harness error: the fault never took effect on the vehicle")
    # -- cross-track during the fault, after it, recovery -------------------------------------
    end_post = float(t[-1])
    if "hold" in st and math.isfinite(st["hold"][1]):
        end_post = st["hold"][1]
    elif armed.any():
        end_post = float(t[np.nonzero(armed)[0][-1]])
    if onset is not None and clear is not None:
        during = (t >= onset) & (t <= clear) & armed
        if during.any():
            metrics["xt_fault_max_m"] = float(across[during].max())
            metrics["xt_fault_p95_m"] = _pct(across[during], 95)
        post = (t > clear) & (t <= end_post) & armed
        if post.sum() >= 2:
            metrics["xt_after_max_m"] = float(across[post].max())
            over = np.nonzero(post & (across > crit.recover_m))[0]
            if over.size == 0:
                metrics["recover_s"] = 0.0
            elif over[-1] + 1 < len(t) and post[over[-1] + 1]:
                metrics["recover_s"] = float(t[over[-1] + 1] - clear)
            else:
                metrics["recover_s"] = None
                metrics["not_recovered"] = True
        bound = crit.bound_m(policy, cell.duration_s)
        metrics["bound_m"] = bound
        xt = metrics.get("xt_fault_max_m")
        if xt is not None and xt > bound:
            reasons.append(
                f"cross-track {xt:.2f} m during the fault > bound {bound:.2f} m "
                f"({policy}, {cell.duration_s:g} s)"
            )
    if track is not None:
        t1 = track[1] if math.isfinite(track[1]) else float(t[-1])
        in_track = (t >= track[0]) & (t <= t1)
        if in_track.any():
            metrics["xt_track_max_m"] = float(across[in_track].max())
        if cell.fault == "none" and in_track.any():
            metrics["bound_m"] = crit.baseline_cross_track_m
            if metrics["xt_track_max_m"] > crit.baseline_cross_track_m:
                reasons.append(
                    f"cross-track {metrics['xt_track_max_m']:.2f} m while tracking > "
                    f"{crit.baseline_cross_track_m:.2f} m (no fault)"
                )
    if out.truth is not None:
        metrics["final_error_m"] = out.truth.final_error_m
    n2, e2 = fr.a2_ne
    metrics["end_from_a2_m"] = float(math.hypot(n[-1] - n2, e[-1] - e2))
    # -- touchdowns ----------------------------------------------------------------------------
    h = -truth["d"]
    contacts = np.nonzero((h[:-1] > 0.05) & (h[1:] <= 0.05))[0] + 1
    speeds = [float(truth["vd"][max(0, i - 3) : i + 1].max()) for i in contacts]
    metrics["touchdown_m_s"] = max(speeds) if speeds else None
    if speeds and max(speeds) > crit.max_touchdown_m_s:
        reasons.append(f"touched down at {max(speeds):.2f} m/s > {crit.max_touchdown_m_s:g} m/s")
    # -- how it ended -------------------------------------------------------------------------
    landed = (not armed[-1]) and abs(truth["d"][-1]) < 0.1
    metrics["landed_disarmed"] = bool(landed)
    if not landed:
        reasons.append("not landed and disarmed at the end")
    allowed = {"completed"}
    if policy == "land":
        allowed.add("gps_land")
    if policy == "abort":
        allowed.add("gps_abort")
    explained = _explained_failsafe(texts, truth, params or {})
    verdict["failsafe_explained"] = explained
    if crit.allow_failsafe and explained:
        allowed.add("failsafe")
    verdict["allowed_outcomes"] = sorted(allowed)
    starved = _unexplained_offboard_loss(texts, truth)
    if starved:
        metrics["setpoint_starvation"] = True
        reasons.append(
            f"harness: offboard setpoints stopped reaching the vehicle with no link fault "
            f"(at {starved:.1f} s; achieved sim speed {out.result.achieved_speed:.1f}x): the "
            "harness could not keep up"
        )
    if res.status.value not in allowed:
        why = f" ({res.stage.value}: {res.reason})" if res.stage else ""
        reasons.append(
            f"outcome {res.status.value}{why} not allowed ({', '.join(sorted(allowed))})"
        )
    if metrics["mission_s"] > crit.max_mission_s:
        reasons.append(f"mission took {metrics['mission_s']:.0f} s > {crit.max_mission_s:g} s")
    return {
        **verdict,
        "status": "fail" if reasons else "pass",
        "reasons": reasons,
        "metrics": {k: (round(v, 4) if isinstance(v, float) else v) for k, v in metrics.items()},
    }


def _explained_failsafe(
    texts: list[tuple[float, str]], truth: dict[str, Any], params: dict[str, float]
) -> str | None:
    """A failsafe the fault explains: the position-loss one, taking the configured action
    (COM_POSCTL_NAVL), after the estimator declared the position invalid; or the offboard-loss
    one during (or just after) a link fault."""
    import numpy as np

    invalid_at = [t for t, txt in texts if txt.startswith("EKF: position invalid")]
    action = {0: "holding altitude", 1: "landing", 2: "descending"}.get(
        int(params.get("COM_POSCTL_NAVL", 1)), "?"
    )
    t_arr, link = truth["t"], truth["link_fault"]
    for t, txt in texts:
        if txt == f"Failsafe: no position estimate, {action}" and any(ti <= t for ti in invalid_at):
            return "position loss"
        if txt.startswith("Failsafe: offboard signal lost"):
            near = (t_arr >= t - 2.0) & (t_arr <= t)
            if np.any(link[near] != ""):
                return "link loss"
    # During a link outage the vehicle's failsafe text is lost with everything else; its
    # leaving offboard while the link is down is then the offboard-loss failsafe.
    for t, _ in _offboard_exits(truth):
        near = (t_arr >= t - 2.0) & (t_arr <= t)
        if np.any(link[near] != ""):
            return "link loss"
    return None


def _unexplained_offboard_loss(texts: list[tuple[float, str]], truth: dict[str, Any]) -> float:
    """Sim time of an offboard-loss failsafe with no link fault anywhere near it (the
    harness, not the vehicle, failed to keep the setpoints coming), or 0."""
    import numpy as np

    t_arr, link = truth["t"], truth["link_fault"]
    for t, txt in texts:
        if txt.startswith("Failsafe: offboard signal lost"):
            near = (t_arr >= t - 2.0) & (t_arr <= t + 0.5)
            if not np.any(link[near] != ""):
                return t
    return 0.0


def _offboard_exits(truth: dict[str, Any]) -> list[tuple[float, str]]:
    """(t, new mode) of every change away from Offboard in the truth log."""
    mode = truth["mode"]
    out = []
    for i in range(1, len(mode)):
        if mode[i - 1] == "Offboard" and mode[i] != "Offboard":
            out.append((float(truth["t"][i]), str(mode[i])))
    return out


# ==============================================================================================
# The soak process: workers, durable results, progress, resources
# ==============================================================================================


def _proc_status() -> dict[str, int]:
    """This process's RSS and peak RSS (kB), threads, open fds and sockets (Linux /proc)."""
    out = {"rss_kb": 0, "hwm_kb": 0, "threads": 0, "fds": 0, "sockets": 0}
    with contextlib.suppress(OSError):
        for line in Path("/proc/self/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                out["rss_kb"] = int(line.split()[1])
            elif line.startswith("VmHWM:"):
                out["hwm_kb"] = int(line.split()[1])
            elif line.startswith("Threads:"):
                out["threads"] = int(line.split()[1])
    with contextlib.suppress(OSError):
        fds = os.listdir("/proc/self/fd")
        out["fds"] = len(fds)
        socks = 0
        for fd in fds:
            with contextlib.suppress(OSError):
                socks += os.readlink(f"/proc/self/fd/{fd}").startswith("socket:")
        out["sockets"] = socks
    return out


class Interrupted(Exception):
    pass


@dataclass
class SoakOptions:
    matrix: Matrix
    out: Path
    seed: int = 0
    runs: int | None = None  # None and duration None: the full matrix
    duration_s: float | None = None
    workers: int = 2
    resume: bool = False
    keep_failures: int = 20
    quiet: bool = False
    fmt: str = "text"
    subreaper: bool = True
    keep_all: bool = False  # keep every run's records where it was flown (--replay)


class SoakRunner:
    """Runs a soak (see the module docstring); ``run()`` returns the exit code."""

    def __init__(self, opts: SoakOptions) -> None:
        self.o = opts
        self.m = opts.matrix
        self.out = opts.out
        self.results_path = self.out / "results.jsonl"
        self.manifest_path = self.out / "soak.json"
        self.resources_path = self.out / "resources.jsonl"
        self.work = self.out / "work"
        self._stop = threading.Event()
        self._lock = threading.Lock()
        self._procs: dict[int, subprocess.Popen] = {}
        self._results: queue.Queue = queue.Queue()
        self.done_ids: set[str] = set()
        self.passed = self.failed = self.crashed = self.hung = 0
        self.kept_failures = 0
        self.session_done = 0
        self.elapsed_before = 0.0
        self._subreaper_on = False
        self._lock_fd: int | None = None

    # -- setup ------------------------------------------------------------------------------------
    def _manifest(self) -> dict[str, Any]:
        return {
            "version": 1,
            "matrix": str(self.m.path),
            "matrix_name": self.m.name,
            "matrix_digest": self.m.digest,
            "seed": self.o.seed,
            "runs": self.o.runs,
            "duration_s": self.o.duration_s,
            "cells": len(self.m.cells),
            "sim_speed": self.m.sim_speed,
            "elapsed_s": 0.0,
        }

    def prepare(self) -> None:
        """Take the output directory (new, or a resume of the same soak) under an exclusive
        lock; read what is done."""
        if self.o.resume:
            if not self.manifest_path.is_file():
                raise SoakError(f"{self.out}: nothing to resume (no soak.json); drop --resume")
            self._lock_fd = lock_out(self.out)
            try:
                old = json.loads(self.manifest_path.read_text())
            except (OSError, json.JSONDecodeError, UnicodeDecodeError) as e:
                raise SoakError(f"{self.manifest_path}: unreadable: {e}") from None
            if old.get("matrix_digest") != self.m.digest:
                raise SoakError(
                    f"{self.out}: was a soak of another matrix (or the file changed); "
                    "resume with the same matrix file, or use another --out"
                )
            if old.get("seed") != self.o.seed:
                raise SoakError(
                    f"{self.out}: was run with --seed {old.get('seed')}, not {self.o.seed}"
                )
            if self.o.runs is None and self.o.duration_s is None:
                self.o.runs, self.o.duration_s = old.get("runs"), old.get("duration_s")
            self.elapsed_before = float(old.get("elapsed_s", 0.0))
            self._load_results()
        else:
            if _has_content(self.out):
                if (self.out / LOCK_NAME).exists():
                    os.close(lock_out(self.out))  # in use: says so; else: not empty
                raise SoakError(
                    f"{self.out}: exists and is not empty; use --resume or another --out"
                )
            self.out.mkdir(parents=True, exist_ok=True)
            self._lock_fd = lock_out(self.out)
            if _has_content(self.out):  # another soak took it between the check and the lock
                raise SoakError(
                    f"{self.out}: exists and is not empty; use --resume or another --out"
                )
        if self.o.runs is None and self.o.duration_s is None:
            self.o.runs = self.m.full_runs
        man = self._manifest()
        man["elapsed_s"] = self.elapsed_before
        write_json_atomic(self.manifest_path, man)
        self.work.mkdir(exist_ok=True)

    def _load_results(self) -> None:
        """Read finished runs. A torn or corrupt line is skipped and reported, never a reason
        to drop the lines after it; a torn last line is closed with a newline so the next
        record starts on a line of its own. A run id seen twice counts once."""
        if not self.results_path.exists():
            return
        skipped: list[int] = []
        for rec in read_records(self.results_path, skipped):
            self._count(rec)
        if skipped:
            where = ", ".join(str(x) for x in skipped[:5]) + (" ..." if len(skipped) > 5 else "")
            print(
                f"{PROG}: warning: {self.results_path}: skipped {len(skipped)} unreadable "
                f"line(s) (line {where}); those runs are flown again",
                file=sys.stderr,
            )
        with open(self.results_path, "rb") as f:
            size = f.seek(0, os.SEEK_END)
            torn = size > 0 and f.seek(size - 1) >= 0 and f.read(1) != b"\n"
        if torn:
            with open(self.results_path, "ab") as f:
                f.write(b"\n")
                f.flush()
                os.fsync(f.fileno())

    def _count(self, rec: dict[str, Any]) -> None:
        self.done_ids.add(rec["run_id"])
        st = rec.get("status")
        if st == "pass":
            self.passed += 1
        elif st == "hang":
            self.hung += 1
        elif st == "crash":
            self.crashed += 1
        else:
            self.failed += 1

    # -- one run ----------------------------------------------------------------------------------
    def _fly_one(self, spec: RunSpec) -> dict[str, Any]:
        """Fly a run; a run lost to harness starvation (the setpoints stopped with no link
        fault: the machine, not the system under test) is flown again, up to
        ``starvation_retries`` times, and says so (``starvation_retries``, ``first_attempt``)."""
        rec = self._fly_once(spec)
        tries = 0
        first = None
        while (
            rec.get("status") == "fail"
            and (rec.get("metrics") or {}).get("setpoint_starvation")
            and tries < self.m.starvation_retries
            and not self._stop.is_set()
        ):
            tries += 1
            keys = ("reasons", "outcome", "achieved_speed", "records")
            first = first or {k: rec.get(k) for k in keys}
            rec = self._fly_once(spec)
        if tries:
            rec["starvation_retries"] = tries
            rec["first_attempt"] = first
        return rec

    def _fly_once(self, spec: RunSpec) -> dict[str, Any]:
        # A fresh directory of its own per attempt: never one an earlier attempt (or a killed
        # soak's dying worker) may still write into.
        run_dir = Path(tempfile.mkdtemp(prefix=f"{spec.run_id}-", dir=self.work))
        payload = worker_payload(self.m, spec, run_dir)
        t0 = time.monotonic()
        err = tempfile.TemporaryFile()  # noqa: SIM115 - closed below, after the worker exits
        try:
            child = subprocess.Popen(
                [sys.executable, "-c", WORKER_BOOT, str(os.getpid()), str(run_dir)],
                stdin=subprocess.PIPE,
                stdout=subprocess.PIPE,
                stderr=err,
                start_new_session=True,
                env=dict(os.environ, PYTHONUNBUFFERED="1"),
                close_fds=True,
                # The worker holds the soak's lock too: no other soak (nor a --resume) can take
                # this --out while any worker of this one is still alive.
                pass_fds=(self._lock_fd,) if self._lock_fd is not None else (),
            )
        except OSError as e:
            err.close()
            return self._record(spec, {"status": "crash", "reasons": [f"cannot start: {e}"]}, 0)
        with self._lock:
            self._procs[child.pid] = child
        status = None
        try:
            stdout, _ = child.communicate(
                json.dumps(payload).encode(), timeout=self.m.run_timeout_s
            )
        except subprocess.TimeoutExpired:
            proc.kill_group(child.pid)
            stdout, _ = child.communicate()
            status = "hang"
        finally:
            with self._lock:
                self._procs.pop(child.pid, None)
        wall = time.monotonic() - t0
        rec: dict[str, Any] = {}
        for line in stdout.decode(errors="replace").splitlines():
            if line.startswith(RESULT_PREFIX):
                with contextlib.suppress(json.JSONDecodeError):
                    rec = json.loads(line[len(RESULT_PREFIX) :])
        if status == "hang":
            rec = {**rec, "status": "hang"}
            rec["reasons"] = [f"no result within the {self.m.run_timeout_s:g} s wall timeout"]
        elif not rec:
            err.seek(0)
            tail = err.read().decode(errors="replace").strip().splitlines()[-5:]
            why = f"worker exited {child.returncode} without a result: {' | '.join(tail)[-300:]}"
            rec = {"status": "crash", "reasons": [why]}
        err.close()
        leaks = self._leaks(child.pid, rec.get("fake_port"))
        if leaks and status != "hang":
            rec["leaks"] = leaks
            rec["reasons"] = [*rec.get("reasons", []), *(f"leak: {x}" for x in leaks)]
            if rec.get("status") == "pass":
                rec["status"] = "fail"
        return self._record(spec, rec, wall, run_dir)

    def _leaks(self, pgid: int, port: Any) -> list[str]:
        """What the worker ``pgid`` left behind (processes in its group; a process still holding
        its fake's UDP port), each killed and reaped. A port the kernel has since given to
        another running worker's fake is not a leak."""
        leaks = []
        survivors = [m for m in proc.group_members(pgid) if m.state != "Z"]
        if survivors:
            leaks.append(f"processes left running: {[(m.pid, m.cmdline[:60]) for m in survivors]}")
        proc.kill_group(pgid)
        proc.reap_group(pgid)
        if isinstance(port, int):
            holders: list[int] = []
            for _ in range(2):  # a socket closes with its process: give the kernel a moment
                with self._lock:
                    others = set(self._procs)
                holders = [p for p in proc.udp_port_owners(port) if proc.pgid_of(p) not in others]
                if not holders:
                    break
                time.sleep(0.2)
            if holders:
                leaks.append(f"UDP port {port} still bound by {holders}")
                for pid in holders:
                    proc.kill(pid)
                    proc.reap(pid)
        return leaks

    def _record(self, spec: RunSpec, rec: dict[str, Any], wall: float, run_dir=None) -> dict:
        rec = {
            "run_id": spec.run_id,
            "k": spec.k,
            "rep": spec.rep,
            "seed": spec.seed,
            **spec.cell.to_dict(),
            **{k: v for k, v in rec.items() if k != "run_id"},
            "worker_wall_s": round(wall, 3),
            "finished_unix": round(time.time(), 3),
        }
        if run_dir is not None and self.o.keep_all:
            rec["records"] = str(run_dir)
        elif run_dir is not None and run_dir.exists():
            failed = rec.get("status") != "pass"
            with self._lock:
                keep = failed and self.kept_failures < self.o.keep_failures
                self.kept_failures += keep
            if keep:
                dest = self.out / "failures" / spec.run_id
                dest.parent.mkdir(exist_ok=True)
                shutil.rmtree(dest, ignore_errors=True)
                shutil.move(str(run_dir), dest)
                rec["records"] = str(dest)
            else:
                shutil.rmtree(run_dir, ignore_errors=True)
        return rec

    # -- the loop ---------------------------------------------------------------------------------
    def _worker_thread(self, specs: Iterator[RunSpec], deadline: float | None) -> None:
        while not self._stop.is_set():
            with self._lock:
                if deadline is not None and time.monotonic() >= deadline:
                    return
                spec = next(specs, None)
            if spec is None:
                return
            try:
                rec = self._fly_one(spec)
            except Exception as e:  # the soak machinery itself: record, keep going
                rec = self._record(spec, {"status": "crash", "reasons": [f"soak: {e!r}"]}, 0.0)
            if self._stop.is_set():
                return  # interrupted mid-run: not a result; it is flown again on resume
            self._results.put(rec)

    def _append(self, rec: dict[str, Any]) -> None:
        line = json.dumps(rec, default=_json_default) + "\n"
        with open(self.results_path, "a") as f:
            f.write(line)
            f.flush()
            os.fsync(f.fileno())

    def run(self) -> int:
        try:
            return self._run()
        finally:
            if self._lock_fd is not None:
                os.close(self._lock_fd)
                self._lock_fd = None

    def _run(self) -> int:
        self.prepare()
        self._subreaper_on = self.o.subreaper and proc.set_child_subreaper()
        total = self.o.runs
        pending = (s for s in plan(self.m, self.o.seed, total) if s.run_id not in self.done_ids)
        remaining = None
        if self.o.duration_s is not None:
            remaining = max(0.0, self.o.duration_s - self.elapsed_before)
        t0 = time.monotonic()
        deadline = t0 + remaining if remaining is not None else None
        base = _proc_status()
        self._log_resources(0, base)
        workers = [
            threading.Thread(target=self._worker_thread, args=(pending, deadline), daemon=True)
            for _ in range(max(1, self.o.workers))
        ]
        # Both stop the soak the same way, also when it was started with SIGINT ignored (a
        # background job of a non-interactive shell): an explicit kill -INT still stops it.
        old_handlers = {sig: signal.getsignal(sig) for sig in (signal.SIGINT, signal.SIGTERM)}

        def _on_term(signum, frame):
            raise Interrupted()

        for sig in old_handlers:
            signal.signal(sig, _on_term)
        interrupted = False
        try:
            for w in workers:
                w.start()
            while any(w.is_alive() for w in workers) or not self._results.empty():
                try:
                    rec = self._results.get(timeout=0.2)
                except queue.Empty:
                    continue
                self._append(rec)
                self._count(rec)
                self.session_done += 1
                self._log_resources(self.session_done, _proc_status())
                self._progress(t0, total, deadline)
                if self.session_done % 10 == 0:
                    self._save_elapsed(t0)
        except (KeyboardInterrupt, Interrupted):
            interrupted = True
            self._stop.set()
            with self._lock:
                pids = list(self._procs)
            for pid in pids:
                proc.kill_group(pid)
            for w in workers:
                w.join(timeout=10)
            if self._subreaper_on and not any(w.is_alive() for w in workers):
                proc.reap_orphans()
        finally:
            for sig, handler in old_handlers.items():
                signal.signal(sig, handler)
            self._save_elapsed(t0)
        if not self.o.quiet:
            sys.stderr.write("\n" if sys.stderr.isatty() else "")
        if interrupted:
            print(
                f"{PROG}: interrupted after {len(self.done_ids)} finished runs (all saved in "
                f"{self.results_path}); continue with --resume --out {self.out}",
                file=sys.stderr,
            )
            return EXIT_INTERRUPTED
        with contextlib.suppress(OSError):
            shutil.rmtree(self.work)
        if self._subreaper_on:
            proc.reap_orphans()
        end = _proc_status()
        rep = build_report(self.out, self.m, self.o.seed, base, end)
        text = render_report(rep, "markdown")
        (self.out / "report.md").write_text(text)
        try:
            write_plots(rep, self.out / "plots")
        except Exception as e:  # the report stands without its pictures
            print(f"{PROG}: warning: plots not written: {e}", file=sys.stderr)
        self._log_resources(-1, _proc_status())  # after the report and plots (runs = -1)
        if not self.o.quiet:
            print(render_report(rep, self.o.fmt))
        return EXIT_OK if rep["totals"]["failed_runs"] == 0 else EXIT_FAILED

    def _save_elapsed(self, t0: float) -> None:
        man = self._manifest()
        man["elapsed_s"] = round(self.elapsed_before + time.monotonic() - t0, 3)
        with contextlib.suppress(OSError):
            write_json_atomic(self.manifest_path, man)

    def _log_resources(self, n: int, st: dict[str, int]) -> None:
        with contextlib.suppress(OSError), open(self.resources_path, "a") as f:
            f.write(json.dumps({"runs": n, "t": round(time.time(), 3), **st}) + "\n")

    def _progress(self, t0: float, total: int | None, deadline: float | None) -> None:
        if self.o.quiet:
            return
        done = len(self.done_ids)
        ok = self.passed
        elapsed = time.monotonic() - t0
        rate = self.session_done / elapsed * 3600 if elapsed > 0 else 0.0
        with self._lock:
            running = len(self._procs)
        if total is not None:
            left = total - done
            eta = left / (self.session_done / elapsed) if self.session_done else math.nan
            head = f"{done}/{total} done"
        else:
            eta = max(0.0, deadline - time.monotonic()) if deadline else math.nan
            head = f"{done} done"
        line = (
            f"[soak] {head}, pass {ok / done:.0%} ({ok}), crash {self.crashed}, "
            f"hang {self.hung}, {running} running, {rate:.0f}/h, ETA {_fmt_s(eta)}"
        )
        if sys.stderr.isatty():
            sys.stderr.write("\r" + line.ljust(100))
        else:
            sys.stderr.write(line + "\n")
        sys.stderr.flush()


def _fmt_s(s: float) -> str:
    if not math.isfinite(s):
        return "?"
    s = round(s)
    return f"{s // 3600}h{s % 3600 // 60:02d}m" if s >= 3600 else f"{s // 60}m{s % 60:02d}s"


# -- the results store --------------------------------------------------------------------------

LOCK_NAME = "soak.lock"


def _has_content(out: Path) -> bool:
    return out.is_dir() and any(p.name != LOCK_NAME for p in out.iterdir())


def _lock_holder(fd: int) -> int | None:
    with contextlib.suppress(OSError, ValueError):
        return int(os.pread(fd, 32, 0).decode().strip())
    return None


def lock_out(out: Path, wait_s: float = 5.0) -> int:
    """Take ``out/soak.lock`` (``flock``, exclusive) and write our pid in it; returns the fd.
    The soak's workers inherit it, so the lock is held until the last of them is gone: a lock
    whose soak is dead but whose workers are still dying is waited for (``wait_s``), one held
    by a live soak is refused at once (a one-line error)."""
    try:
        fd = os.open(out / LOCK_NAME, os.O_RDWR | os.O_CREAT | os.O_CLOEXEC, 0o644)
    except OSError as e:
        raise SoakError(f"{out}: cannot create its lock file: {e.strerror}") from None
    end = time.monotonic() + wait_s
    while True:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            break
        except BlockingIOError:
            holder = _lock_holder(fd)
            live = holder is not None and proc.alive(holder)
            if live or time.monotonic() > end:
                os.close(fd)
                who = f"pid {holder}" if live else "the workers of a killed soak"
                raise SoakError(
                    f"{out}: in use by another soak ({who}); wait for it to end or use "
                    "another --out"
                ) from None
            time.sleep(0.1)
    os.ftruncate(fd, 0)
    os.pwrite(fd, f"{os.getpid()}\n".encode(), 0)
    return fd


def read_records(path: Path, skipped: list[int] | None = None) -> Iterator[dict[str, Any]]:
    """The records of a results file, one at a time (never all in memory), each run id once
    (the first). A torn or corrupt line is skipped (its line number appended to ``skipped``);
    the lines after it are read as usual."""
    seen: set[str] = set()
    with open(path, "rb") as f:
        for n, line in enumerate(f, 1):
            if not line.strip():
                continue
            try:
                rec = json.loads(line)
            except (ValueError, RecursionError):  # torn, corrupt, not UTF-8
                rec = None
            if not isinstance(rec, dict) or not isinstance(rec.get("run_id"), str):
                if skipped is not None:
                    skipped.append(n)
                continue
            if rec["run_id"] not in seen:
                seen.add(rec["run_id"])
                yield rec


# ==============================================================================================
# The report
# ==============================================================================================

_DIST = ("xt_fault_max_m", "xt_after_max_m", "recover_s", "final_error_m")


def _dist(values: list[float]) -> dict[str, float | None]:
    import numpy as np

    v = np.array([x for x in values if x is not None and math.isfinite(x)], dtype=float)
    if not v.size:
        return {"n": 0, "p50": None, "p95": None, "max": None}
    return {
        "n": int(v.size),
        "p50": float(np.percentile(v, 50)),
        "p95": float(np.percentile(v, 95)),
        "max": float(v.max()),
    }


def build_report(
    out: Path,
    m: Matrix,
    seed: int,
    res_start: dict[str, int] | None = None,
    res_end: dict[str, int] | None = None,
) -> dict[str, Any]:
    """Aggregate ``out/results.jsonl`` per cell (streaming: a few floats per run)."""
    cells: dict[int, dict[str, Any]] = {}
    failures: list[dict[str, Any]] = []
    totals = {
        "runs": 0, "passed": 0, "failed_runs": 0, "crashes": 0, "hangs": 0, "leaks": 0,
        "starvation_reflown": 0,
    }  # fmt: skip
    failsafes: dict[str, int] = {}
    walls: list[float] = []
    cpu: list[float] = []
    rss: list[float] = []
    by_kind: dict[str, dict[str, list[float]]] = {}
    skipped: list[int] = []
    for r in read_records(out / "results.jsonl", skipped):
        c = cells.setdefault(
            r["cell"],
            {"key": r["cell_key"], "fault": r["fault"], "runs": 0, "passed": 0,
             "crashes": 0, "hangs": 0, "failsafes": {}, **{k: [] for k in _DIST}},
        )  # fmt: skip
        c["runs"] += 1
        totals["runs"] += 1
        st = r.get("status")
        if st == "pass":
            c["passed"] += 1
            totals["passed"] += 1
        else:
            totals["failed_runs"] += 1
            failures.append(
                {
                    k: r.get(k)
                    for k in (
                        "run_id",
                        "seed",
                        "cell",
                        "cell_key",
                        "status",
                        "reasons",
                        "outcome",
                        "records",
                    )
                }
            )
        if st == "crash":
            c["crashes"] += 1
            totals["crashes"] += 1
        if st == "hang":
            c["hangs"] += 1
            totals["hangs"] += 1
        if r.get("leaks"):
            totals["leaks"] += 1
        if r.get("starvation_retries"):
            totals["starvation_reflown"] += 1
        for fs in r.get("failsafes", []) or []:
            c["failsafes"][fs] = c["failsafes"].get(fs, 0) + 1
            failsafes[fs] = failsafes.get(fs, 0) + 1
        met = r.get("metrics", {}) or {}
        for k in _DIST:
            c[k].append(met.get(k))
        kind = by_kind.setdefault(r["fault"], {"duration": [], "xt": [], "rec": [], "ok": []})
        kind["duration"].append(r.get("duration_s") or 0.0)
        kind["xt"].append(met.get("xt_fault_max_m") or met.get("xt_track_max_m"))
        kind["rec"].append(met.get("recover_s"))
        kind["ok"].append(1.0 if st == "pass" else 0.0)
        if r.get("worker_wall_s"):
            walls.append(r["worker_wall_s"])
        if r.get("cpu_s"):
            cpu.append(r["cpu_s"])
        if r.get("worker_maxrss_kb"):
            rss.append(r["worker_maxrss_kb"] + (r.get("fake_maxrss_kb") or 0))
    rows = []
    for idx in sorted(cells):
        c = cells[idx]
        rows.append({
            "cell": idx, "key": c["key"], "fault": c["fault"], "runs": c["runs"],
            "passed": c["passed"], "pass_rate": c["passed"] / c["runs"], "crashes": c["crashes"],
            "hangs": c["hangs"], "failsafes": c["failsafes"],
            **{k: _dist(c[k]) for k in _DIST},
        })  # fmt: skip
    resources: dict[str, Any] = {}
    rpath = out / "resources.jsonl"
    if rpath.exists():
        every = [json.loads(x) for x in rpath.read_text().splitlines() if x.strip()]
        starts = [i for i, x in enumerate(every) if x["runs"] == 0]
        # The last session (a resume starts a new one at runs = 0), without the sample taken
        # after the report (runs = -1).
        samples = [x for x in every[starts[-1] if starts else 0 :] if x["runs"] >= 0]
        if samples:
            first, last = samples[0], samples[-1]
            after = [s for s in samples if s["runs"] >= max(1, last["runs"] // 10)]
            ref = after[0] if after else first
            resources = {
                "samples": len(samples),
                "rss_kb_first": first["rss_kb"],
                "rss_kb_after_10pct": ref["rss_kb"],
                "rss_kb_last": last["rss_kb"],
                "rss_kb_max": max(s["rss_kb"] for s in samples),
                "hwm_kb": max(s.get("hwm_kb", 0) for s in samples),
                "threads": [first["threads"], last["threads"]],
                "fds": [first["fds"], last["fds"]],
                "sockets": [first["sockets"], last["sockets"]],
            }
            growth = last["rss_kb"] - ref["rss_kb"]
            resources["rss_growth_kb"] = growth
            resources["ok"] = (
                growth < 8 * 1024
                and last["threads"] <= first["threads"]
                and last["fds"] <= first["fds"]
                and last["sockets"] <= first["sockets"]
            )
    if res_end:
        resources["end"] = res_end
    man = {}
    with contextlib.suppress(OSError, json.JSONDecodeError):
        man = json.loads((out / "soak.json").read_text())
    return {
        "matrix": m.name,
        "matrix_path": str(m.path),
        "description": m.description,
        "seed": seed,
        "out": str(out),
        "elapsed_s": man.get("elapsed_s"),
        "totals": totals,
        "cells": rows,
        "failsafes": failsafes,
        "failures": failures,
        "by_kind": by_kind,
        "resources": resources,
        "worker": {"wall_s": _dist(walls), "cpu_s": _dist(cpu), "peak_rss_kb": _dist(rss)},
        "criteria": m.criteria.to_dict(),
        "unreadable_lines": skipped,
    }


def _f(x: Any, spec: str = ".2f") -> str:
    return "-" if x is None else format(x, spec)


def render_report(rep: dict[str, Any], fmt: str = "text") -> str:
    """The report as text or markdown (``fmt``: "text", "markdown", "json")."""
    if fmt == "json":
        return json.dumps(rep, indent=2, default=_json_default)
    md = fmt in ("markdown", "md")
    t = rep["totals"]
    lines: list[str] = []
    title = f"Soak {rep['matrix']}: {t['passed']}/{t['runs']} passed"
    lines += [f"# {title}" if md else title, ""]
    if rep.get("description"):
        lines += [rep["description"], ""]
    el = rep.get("elapsed_s")
    rate = f", {t['runs'] / el * 3600:.0f} missions/h" if el else ""
    lines.append(
        f"seed {rep['seed']}, {t['runs']} runs, {t['crashes']} crashes, {t['hangs']} hangs, "
        f"{t['leaks']} with leaks, {t.get('starvation_reflown', 0)} flown again after harness "
        f"starvation, wall {_fmt_s(el or math.nan)}{rate}; records in {rep['out']}"
    )
    if rep.get("unreadable_lines"):
        bad = rep["unreadable_lines"]
        lines.append(
            f"results.jsonl: {len(bad)} unreadable line(s) skipped (line "
            f"{', '.join(map(str, bad[:5]))}{' ...' if len(bad) > 5 else ''})"
        )
    lines.append("")
    head = ["cell", "runs", "pass", "xt fault p50/p95/max", "xt after p50/p95/max",
            "recover s p50/p95/max", "final err p50/max", "failsafes"]  # fmt: skip

    def d3(d):
        return f"{_f(d['p50'])}/{_f(d['p95'])}/{_f(d['max'])}"

    table = []
    for c in rep["cells"]:
        fs = ", ".join(f"{k.replace('Failsafe: ', '')} x{v}" for k, v in c["failsafes"].items())
        extra = "".join(
            f" {n} {k}" for n, k in ((c["crashes"], "crash"), (c["hangs"], "hang")) if n
        )
        table.append([
            c["key"], str(c["runs"]), f"{c['pass_rate']:.0%}{extra}", d3(c["xt_fault_max_m"]),
            d3(c["xt_after_max_m"]), d3(c["recover_s"]),
            f"{_f(c['final_error_m']['p50'])}/{_f(c['final_error_m']['max'])}", fs or "-",
        ])  # fmt: skip
    if md:
        lines.append("| " + " | ".join(head) + " |")
        lines.append("|" + "---|" * len(head))
        lines += ["| " + " | ".join(r) + " |" for r in table]
    else:
        widths = (
            [max(len(h), *(len(r[i]) for r in table)) for i, h in enumerate(head)] if table else []
        )
        lines.append("  ".join(h.ljust(w) for h, w in zip(head, widths, strict=False)))
        lines += ["  ".join(x.ljust(w) for x, w in zip(r, widths, strict=False)) for r in table]
    lines += ["", "Distances in m (ground truth), times in sim s. 'xt fault': max cross-track "
              "while the fault was in force; 'xt after': max after it cleared, to the end of the "
              "hold at A2; 'recover': from the fault clearing until the cross-track stays within "
              f"{rep['criteria']['recover_m']:g} m.", ""]  # fmt: skip
    if rep["failsafes"]:
        lines.append("Failsafe actions taken: " + "; ".join(
            f"{k} ({v})" for k, v in sorted(rep["failsafes"].items())))  # fmt: skip
        lines.append("")
    res = rep.get("resources") or {}
    if res.get("samples"):
        lines.append(
            f"Soak process: RSS {res['rss_kb_first'] / 1024:.1f} -> {res['rss_kb_last'] / 1024:.1f}"
            f" MB (growth after the first 10 %: {res['rss_growth_kb'] / 1024:+.1f} MB, peak "
            f"{res['hwm_kb'] / 1024:.1f} MB), threads {res['threads'][0]} -> {res['threads'][1]}, "
            f"fds {res['fds'][0]} -> {res['fds'][1]}, sockets {res['sockets'][0]} -> "
            f"{res['sockets'][1]}: {'no leak' if res['ok'] else 'LEAK?'}"
        )
    w = rep["worker"]
    if w["wall_s"]["n"]:
        lines.append(
            f"Per mission: wall p50 {_f(w['wall_s']['p50'], '.1f')} s, CPU p50 "
            f"{_f(w['cpu_s']['p50'], '.1f')} s, peak RSS (worker + fake) max "
            f"{_f((w['peak_rss_kb']['max'] or 0) / 1024, '.0f')} MB"
        )
    lines.append("")
    if rep["failures"]:
        lines.append(f"{'## ' if md else ''}Failures ({len(rep['failures'])}): fly one again alone")
        lines.append("")
        mpath = rep["matrix_path"]
        for f_ in rep["failures"][:200]:
            cmd = f"sitl-harness soak {mpath} --seed {rep['seed']} --replay {f_['run_id']}"
            lines.append(
                f"{'- ' if md else '  '}{f_['run_id']} (seed {f_['seed']}, {f_['cell_key']}): "
                f"{f_['status']}: {'; '.join(f_.get('reasons') or [])}"
            )
            lines.append(f"{'  ' if md else '    '}{'`' if md else ''}{cmd}{'`' if md else ''}")
        if len(rep["failures"]) > 200:
            lines.append(f"... and {len(rep['failures']) - 200} more (results.jsonl)")
    return "\n".join(lines).rstrip() + "\n"


def write_plots(rep: dict[str, Any], outdir: Path) -> list[Path]:
    """A few PNGs (matplotlib, Agg canvas): pass rate per cell, cross-track during the fault
    against its duration, recovery time per fault kind."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    outdir.mkdir(parents=True, exist_ok=True)
    paths = []

    def save(fig, name):
        FigureCanvasAgg(fig)
        p = outdir / name
        fig.savefig(p, dpi=110, bbox_inches="tight")
        paths.append(p)

    cells = rep["cells"]
    if cells:
        fig = Figure(figsize=(8, max(2.5, 0.28 * len(cells) + 1)))
        ax = fig.add_subplot()
        colors = ["tab:green" if c["pass_rate"] == 1 else "tab:red" for c in cells]
        ax.barh(range(len(cells)), [100 * c["pass_rate"] for c in cells], color=colors)
        ax.set_yticks(range(len(cells)), [c["key"] for c in cells], fontsize=6)
        ax.invert_yaxis()
        ax.set_xlim(0, 100)
        ax.set_xlabel("pass rate, %")
        ax.set_title(f"Soak {rep['matrix']}: pass rate per cell")
        save(fig, "pass_rate.png")
    kinds = rep["by_kind"]
    fig = Figure(figsize=(7, 4.5))
    ax = fig.add_subplot()
    for kind, d in sorted(kinds.items()):
        pts = [(x, y) for x, y in zip(d["duration"], d["xt"], strict=True) if y is not None]
        if pts:
            ax.scatter(*zip(*pts, strict=True), s=12, label=kind, alpha=0.7)
    ax.set_xlabel("fault duration, s")
    ax.set_ylabel("max cross-track during the fault, m")
    ax.set_title("Cross-track during the fault (ground truth)")
    if kinds:
        ax.legend(fontsize=7)
    save(fig, "cross_track_vs_duration.png")
    fig = Figure(figsize=(7, 4.5))
    ax = fig.add_subplot()
    names = [k for k, d in sorted(kinds.items()) if any(v is not None for v in d["rec"])]
    if names:
        data = [[v for v in kinds[k]["rec"] if v is not None] for k in names]
        ax.boxplot(data, tick_labels=names)
    ax.set_ylabel(f"time to recover within {rep['criteria']['recover_m']:g} m, s")
    ax.set_title("Recovery after the fault clears")
    save(fig, "recovery.png")
    return paths


# ==============================================================================================
# The command line
# ==============================================================================================


def parse_duration(text: str) -> float:
    """``2h``, ``90m``, ``45s``, ``1h30m``, or plain seconds."""
    s = text.strip().lower()
    if re.fullmatch(r"\d+(\.\d+)?", s):
        v = float(s)
    else:
        m = re.fullmatch(r"(?:(\d+(?:\.\d+)?)h)?(?:(\d+(?:\.\d+)?)m)?(?:(\d+(?:\.\d+)?)s)?", s)
        if not s or not m or not any(m.groups()):
            raise argparse.ArgumentTypeError(f"bad duration {text!r} (e.g. 2h, 90m, 1h30m, 600)")
        h, mi, se = (float(x) if x else 0.0 for x in m.groups())
        v = h * 3600 + mi * 60 + se
    if not 0 < v <= 30 * 86400:
        raise argparse.ArgumentTypeError(f"duration {text!r} must be > 0 and at most 30 days")
    return v


def _positive_int(what: str, hi: int):
    def parse(text: str) -> int:
        try:
            v = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{what} must be an integer, got {text!r}") from None
        if not 1 <= v <= hi:
            raise argparse.ArgumentTypeError(f"{what} must be in [1, {hi}], got {v}")
        return v

    return parse


def _seed(text: str) -> int:
    try:
        v = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"seed must be an integer, got {text!r}") from None
    if not 0 <= v < 2**62:
        raise argparse.ArgumentTypeError(f"seed must be >= 0, got {v}")
    return v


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
        type=_positive_int("--runs", 10_000_000),
        metavar="N",
        help="number of missions (default: every cell x [soak] seeds)",
    )
    g.add_argument(
        "--duration",
        type=parse_duration,
        metavar="D",
        help="keep flying for this long (2h, 90m, 600 s)",
    )
    p.add_argument(
        "--workers",
        type=_positive_int("--workers", 64),
        metavar="W",
        help="missions in parallel (default: the matrix's [soak] workers)",
    )
    p.add_argument(
        "--seed",
        type=_seed,
        default=0,
        metavar="S",
        help="base seed: run k flies seed S + k // cells (default 0)",
    )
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
    p.add_argument(
        "--sim-speed",
        type=argtypes.sim_speed,
        metavar="X",
        help="sim speed factor (default: the matrix's)",
    )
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
        "--format",
        choices=("text", "markdown", "json"),
        default="text",
        help="report format on stdout (report.md is always written)",
    )
    p.add_argument("--quiet", action="store_true", help="no progress, no report on stdout")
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
    opts = SoakOptions(
        matrix=m,
        out=out,
        seed=args.seed,
        runs=args.runs,
        duration_s=args.duration,
        workers=args.workers or m.workers,
        resume=args.resume,
        keep_failures=args.keep_failures,
        quiet=args.quiet,
        fmt=args.format,
    )
    return SoakRunner(opts).run()


def _replay(m: Matrix, args: argparse.Namespace) -> int:
    mt = re.fullmatch(r"r(\d{6})", args.replay)
    if not mt:
        raise SoakError(f"--replay: expected a run id like r000017, got {args.replay!r}")
    spec = run_spec(m, int(mt.group(1)), args.seed)
    out = args.out or Path("runs/soak") / f"{m.name}-replay-{spec.run_id}"
    if out.exists() and any(out.iterdir()):
        raise SoakError(f"{out}: exists and is not empty; use another --out")
    out.mkdir(parents=True, exist_ok=True)
    opts = SoakOptions(matrix=m, out=out, seed=args.seed, runs=0, keep_all=True)
    runner = SoakRunner(opts)
    runner.work = out
    rec = runner._fly_one(spec)
    print(json.dumps(rec, indent=2, default=_json_default))
    print(f"{spec.run_id} (seed {spec.seed}, {spec.cell.key}): {rec.get('status')}"
          f"{': ' + '; '.join(rec.get('reasons') or []) if rec.get('reasons') else ''}",
          file=sys.stderr)  # fmt: skip
    return EXIT_OK if rec.get("status") == "pass" else EXIT_FAILED


class _Parser(argparse.ArgumentParser):
    def error(self, message: str):  # type: ignore[override]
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


if __name__ == "__main__":
    sys.exit(main())
