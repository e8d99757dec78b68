"""Command-line value types (argparse ``type=`` callables) and the options built on them,
shared by the CLI and the soak.

Each type raises ``argparse.ArgumentTypeError`` with a message naming the value and the rule,
which the parsers print as one line (exit code 2). Sim speed and seed follow the one spec in
``fake_autopilot.simspeed`` (the fake autopilot's own parser uses it too). ``add_sim_speed``,
``add_seed`` and ``add_format`` add an option the ``sitl-harness`` commands and the soak share
(one flag, one type, one set of choices); each command words its own help and default.
"""

from __future__ import annotations

import argparse
import math
import re
from collections.abc import Callable
from typing import Any, Protocol

from fake_autopilot import simspeed

# Limits, shared with the scenario schema (scenario.py); the bundled vehicle's MPC_XY_VEL_MAX is
# 12 m/s.
ALTITUDE_CEILING_M = 120.0
MAX_SPEED_M_S = 12.0


def number(text: str, what: str) -> float:
    """A finite float; ``what`` names it in the error."""
    try:
        v = float(text.strip())
    except ValueError:
        raise argparse.ArgumentTypeError(f"{what} is not a number: {text!r}") from None
    if not math.isfinite(v):
        raise argparse.ArgumentTypeError(f"{what} must be finite, got {text!r}")
    return v


def latlon(text: str) -> tuple[float, float]:
    """``"LAT,LON"`` in decimal degrees -> (lat, lon), range-checked."""
    parts = text.split(",")
    if len(parts) != 2 or not all(p.strip() for p in parts):
        raise argparse.ArgumentTypeError(f"expected LAT,LON in decimal degrees, got {text!r}")
    lat = number(parts[0], "latitude")
    lon = number(parts[1], "longitude")
    if not -90.0 <= lat <= 90.0:
        raise argparse.ArgumentTypeError(f"latitude {lat:g} is outside [-90, 90]")
    if not -180.0 <= lon <= 180.0:
        raise argparse.ArgumentTypeError(f"longitude {lon:g} is outside [-180, 180]")
    return lat, lon


def sim_speed(text: str) -> float:
    """``max`` (``math.inf``) or a factor in ``simspeed.RANGE``."""
    try:
        return simspeed.parse_speed(text)
    except ValueError as e:
        raise argparse.ArgumentTypeError(str(e)) from None


def seed(text: str) -> int:
    try:
        return simspeed.parse_seed(text)
    except ValueError as e:
        raise argparse.ArgumentTypeError(str(e)) from None


def positive_up_to(what: str, hi: float, unit: str, why: str = "") -> Callable[[str], float]:
    """An argparse type: a number in (0, ``hi``] ``unit``; ``what`` names it in the error and
    ``why``, if given, says where ``hi`` comes from."""

    def parse(text: str) -> float:
        v = number(text, what)
        if not 0.0 < v <= hi:
            rule = f"> 0 and <= {hi:g} {unit} ({why})" if why else f"in (0, {hi:g}] {unit}"
            raise argparse.ArgumentTypeError(f"{what} must be {rule}, got {v:g}")
        return v

    return parse


altitude = positive_up_to("altitude", ALTITUDE_CEILING_M, "m", "the ceiling")
speed = positive_up_to("speed", MAX_SPEED_M_S, "m/s", "the vehicle's limit")
timeout = positive_up_to("timeout", 3600.0, "s")
start_distance = positive_up_to("distance", 100_000.0, "m")


def name_problem(name: str) -> str | None:
    """What makes ``name`` unfit to name a run directory (it must stay one path component
    under ``runs/`` or ``--out``), or None."""
    if not name.strip():
        return "must not be empty"
    if any(c in name for c in "/\\\0"):
        return f"must not contain '/', '\\' or NUL (it names a run directory), got {name!r}"
    if name in (".", ".."):
        return f"must not be {name!r} (it names a run directory)"
    return None


def run_name(text: str) -> str:
    """A flight's name (``--name``): one path component, see :func:`name_problem`."""
    problem = name_problem(text)
    if problem:
        raise argparse.ArgumentTypeError(f"name {problem}")
    return text


def wind(text: str) -> tuple[float, float, float]:
    """``VN,VE[,GUST]`` m/s: the air moving toward north/east, gust 1-sigma."""
    parts = text.split(",")
    if len(parts) not in (2, 3) or not all(p.strip() for p in parts):
        raise argparse.ArgumentTypeError(f"expected VN,VE[,GUST] in m/s, got {text!r}")
    vn = number(parts[0], "wind north")
    ve = number(parts[1], "wind east")
    gust = number(parts[2], "gust") if len(parts) == 3 else 0.0
    for name, v in (("wind north", vn), ("wind east", ve)):
        if abs(v) > 30.0:
            raise argparse.ArgumentTypeError(f"{name} must be within +-30 m/s, got {v:g}")
    if not 0.0 <= gust <= 10.0:
        raise argparse.ArgumentTypeError(f"gust must be in [0, 10] m/s, got {gust:g}")
    return vn, ve, gust


def count(what: str, hi: int) -> Callable[[str], int]:
    """An argparse type: an integer in [1, ``hi``]; ``what`` names it in the error."""

    def parse(text: str) -> int:
        try:
            v = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{what} must be an integer, got {text!r}") from None
        if not 1 <= v <= hi:
            raise argparse.ArgumentTypeError(f"{what} must be in [1, {hi}], got {v}")
        return v

    return parse


def duration(text: str) -> float:
    """``2h``, ``90m``, ``45s``, ``1h30m``, or plain seconds; in (0, 30 days]."""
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


# --- options shared by the sitl-harness commands and the soak ----------------------------------

#: ``--format`` of a report on stdout (``scenario run``, ``report``, ``soak``).
REPORT_FORMATS = ("text", "markdown", "json")


class Options(Protocol):
    """Where options are added: an ``argparse.ArgumentParser`` or one of its argument groups."""

    def add_argument(self, *name_or_flags: str, **kwargs: Any) -> argparse.Action: ...


def add_sim_speed(p: Options, metavar: str, help: str) -> None:
    """``--sim-speed``: ``max`` or a factor of real time (:func:`sim_speed`)."""
    p.add_argument("--sim-speed", type=sim_speed, metavar=metavar, help=help)


def add_seed(p: Options, metavar: str, help: str, default: int | None = None) -> None:
    """``--seed``: the seed of the fake autopilot's random sources (:func:`seed`)."""
    p.add_argument("--seed", type=seed, default=default, metavar=metavar, help=help)


def add_format(p: Options, help: str) -> None:
    """``--format text|markdown|json`` (default text) of the report printed on stdout."""
    p.add_argument("--format", choices=REPORT_FORMATS, default="text", help=help)
