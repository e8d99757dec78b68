"""The plan of a soak: run ``k`` (id ``r{k:06d}``) flies cell ``order[k % n]`` with seed
``S + k // n``; lazy, so a ``--duration`` soak has no end and a big one is never in memory."""

from __future__ import annotations

import functools
import itertools
import random
import re
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from fake_autopilot import simspeed

from .matrix import Cell, Matrix, SoakError


@dataclass(frozen=True)
class RunSpec:
    """Run ``k`` of a soak: its id, cell, pass over the matrix (``rep``) and seed."""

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


def payload(m: Matrix, spec: RunSpec, run_dir: Path) -> dict[str, Any]:
    """Everything the mission task needs (JSON; it never reads the matrix file)."""
    return {
        "run_id": spec.run_id,
        "k": spec.k,
        "rep": spec.rep,
        "seed": spec.seed,
        "cell": spec.cell.to_dict(),
        "scenario_path": str(m.scenario_paths[spec.cell.scenario]),
        "knobs": m.knobs,
        "params": m.params,
        "sim_speed": simspeed.format_speed(m.sim_speed),
        "criteria": m.criteria.to_dict(),
        "run_dir": str(run_dir),
    }


def run_index(run_id: str) -> int:
    """``r000017`` -> 17 (``SoakError`` otherwise)."""
    mt = re.fullmatch(r"r(\d{6})", run_id)
    if not mt:
        raise SoakError(f"expected a run id like r000017, got {run_id!r}")
    return int(mt.group(1))
