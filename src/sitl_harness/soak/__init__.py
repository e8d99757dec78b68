"""Soak campaigns: hundreds of seeded missions across a matrix of GPS-dropout cases, in
parallel, resumable, with a report of what held and what broke (``docs/gps-faults.md``).

``sitl-harness soak MATRIX_FILE [--runs N | --duration 2h] [--workers W] [--seed S] [--out DIR]
[--resume] [--keep-passing none|worker|client]`` (also ``python -m sitl_harness.soak``). One
job a module:

* ``matrix``: the matrix file and its schema (scenario x fault kind x onset x duration x wind
  x GPS-loss policy cells, ``[soak]`` settings, ``Criteria``);
* ``plan``: run ``k`` flies cell ``order[k % n]`` with seed ``S + k // n`` (lazy);
* ``mission``: the mission task, flown in a worker process of its own (the only module that
  loads MAVSDK); ``outcome``: what a flight left behind; ``judge``: outcome -> verdict (pure);
* ``supervisor``: worker processes isolated (own session, wall timeout = *hang*, leaked
  processes or ports = *leak*), on ``fake_autopilot.proc``; ``forkserver``: they are forked
  from a server that has imported the mission already;
* ``store``: ``results.jsonl`` (appended, fsynced; torn lines skipped, each run id once),
  ``soak.json``, the exclusive ``--out`` lock (held by the workers too);
* ``dask_pool``: the cluster (embedded or ``--scheduler``), the task ``fly_remote`` and the
  run directories it ships back;
* ``campaign``: the soak loop, progress and resources; ``campaign_report``: its report
  (text, markdown, JSON, PNGs); ``report_html``: the same as one self-contained page;
* ``command``: the command line (``add_soak_parser`` for ``sitl-harness``, ``main``), which
  loads the campaign only once its input is good; ``usage``: the names it shares with it.
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

from .judge import judge
from .matrix import Cell, Criteria, Matrix, Onset, SoakError, cell_scenario, load_matrix
from .outcome import FlightOutcome, outcome_of, read_truth
from .plan import RunSpec, plan, run_spec
from .store import ResultsStore, lock_out, read_records

_PUBLIC = {
    "parse_duration": ("..argtypes", "duration"),
    "SoakOptions": (".campaign", None),
    "SoakRunner": (".campaign", None),
    "build_report": (".campaign_report", None),
    "render_report": (".campaign_report", None),
    "write_plots": (".campaign_report", None),
    "add_soak_parser": (".command", None),
    "main": (".command", None),
    "run_soak_command": (".command", None),
}
"""The campaign's names -> (module, its name there), loaded on first use (PEP 562): a mission
process imports ``soak.mission`` and what it needs, not the campaign, its report and Dask. The
light modules are imported here: ``plan`` and ``judge`` are also module names, and a lazy
function would be shadowed by its module once that is imported."""

__all__ = [
    "Cell",
    "Criteria",
    "FlightOutcome",
    "Matrix",
    "Onset",
    "ResultsStore",
    "RunSpec",
    "SoakError",
    "SoakOptions",
    "SoakRunner",
    "add_soak_parser",
    "build_report",
    "cell_scenario",
    "judge",
    "load_matrix",
    "lock_out",
    "main",
    "outcome_of",
    "parse_duration",
    "plan",
    "read_records",
    "read_truth",
    "render_report",
    "run_soak_command",
    "run_spec",
    "write_plots",
]


def __getattr__(name: str) -> Any:
    if name not in _PUBLIC:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    module, attr = _PUBLIC[name]
    value = getattr(importlib.import_module(module, __name__), attr or name)
    globals()[name] = value
    return value


if TYPE_CHECKING:
    from ..argtypes import duration as parse_duration
    from .campaign import SoakOptions, SoakRunner
    from .campaign_report import build_report, render_report, write_plots
    from .command import add_soak_parser, main, run_soak_command
