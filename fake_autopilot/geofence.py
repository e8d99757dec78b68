"""Geofence: the breach check and its action, as PX4's geofence and failsafe
(``navigator/geofence.cpp``, ``commander/failsafe``).

Inside = within ``GF_MAX_HOR_DIST`` of home horizontally and below ``GF_MAX_VER_DIST`` above
home (each 0 = off), inside at least one inclusion area (if there is any) and outside every
exclusion area of ``Geofence.areas`` (PX4's ``isInsidePolygonOrCircle``). A breach while
armed in the air runs ``GF_ACTION`` once (until the vehicle is inside again): 0 none, 1 warn
(a status text), 2 Hold, 3 Return, 4 flight termination, 5 Land.
A goto (DO_REPOSITION) whose target is outside is not applied, as PX4's navigator.

``areas`` comes from the uploaded fence plan (MISSION_ITEM_INT of mission type FENCE, the
mission protocol's; ``areas_from_plan``): ``CircleArea`` and ``PolygonArea`` objects in NED
metres about the simulation's origin; the check reads them on every step.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Protocol

from . import modes

if TYPE_CHECKING:
    from .commander import Commander

# GF_ACTION (PX4 geofence_params.c)
NONE, WARN, HOLD, RTL, TERMINATE, LAND = 0, 1, 2, 3, 4, 5


class FenceArea(Protocol):
    @property
    def inclusion(self) -> bool: ...

    def contains(self, n: float, e: float) -> bool: ...


@dataclass(frozen=True)
class CircleArea:
    """MAV_CMD_NAV_FENCE_CIRCLE_INCLUSION (5003) / _EXCLUSION (5004)."""

    n: float
    e: float
    radius_m: float
    inclusion: bool = True

    def contains(self, n: float, e: float) -> bool:
        return math.hypot(n - self.n, e - self.e) <= self.radius_m


@dataclass(frozen=True)
class PolygonArea:
    """MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION (5001) / _EXCLUSION (5002): (n, e) vertices."""

    vertices: tuple[tuple[float, float], ...]
    inclusion: bool = True

    def contains(self, n: float, e: float) -> bool:
        inside = False
        pts = self.vertices
        for (n1, e1), (n2, e2) in zip(pts, pts[1:] + pts[:1], strict=True):
            if (e1 > e) != (e2 > e) and n < n1 + (e - e1) * (n2 - n1) / (e2 - e1):
                inside = not inside
        return inside


POLY_INCL, POLY_EXCL, CIRCLE_INCL, CIRCLE_EXCL = 5001, 5002, 5003, 5004  # MAV_CMD_NAV_FENCE_*


class PlanItem(Protocol):
    """What a fence item carries (``mission_transfer.Item``): x, y in degE7."""

    command: int
    param1: float
    x: int
    y: int


def areas_from_plan(
    items: Sequence[PlanItem], to_ne: Callable[[float, float], tuple[float, float]]
):
    """The areas of a fence plan: each run of ``param1`` polygon vertices one polygon (as PX4
    groups them), each circle item a circle of radius ``param1``; other items (a return point)
    are not areas. ``to_ne(lat, lon)`` maps degrees to NED metres."""
    areas: list[FenceArea] = []
    i = 0
    while i < len(items):
        it = items[i]
        if it.command in (POLY_INCL, POLY_EXCL):
            count = max(3, int(it.param1))
            run = items[i : i + count]
            if len(run) == count and all(v.command == it.command for v in run):
                verts = tuple(to_ne(v.x * 1e-7, v.y * 1e-7) for v in run)
                areas.append(PolygonArea(verts, inclusion=it.command == POLY_INCL))
            i += count
            continue
        if it.command in (CIRCLE_INCL, CIRCLE_EXCL):
            n, e = to_ne(it.x * 1e-7, it.y * 1e-7)
            areas.append(CircleArea(n, e, it.param1, inclusion=it.command == CIRCLE_INCL))
        i += 1
    return areas


@dataclass
class Geofence:
    """The parameter limits (read from the commander's parameters) plus uploaded areas."""

    areas: list[FenceArea] = field(default_factory=list)
    breached: bool = False

    def violation(self, c: Commander, n: float, e: float, d: float) -> str | None:
        """What (n, e, d) breaks (distance, altitude, inclusion or exclusion area), or None;
        None too before home is set."""
        if c.home_ned is None:
            return None
        p = c.params.values
        hn, he, hd = c.home_ned
        max_hor, max_ver = p["GF_MAX_HOR_DIST"], p["GF_MAX_VER_DIST"]
        if max_hor > 0 and math.hypot(n - hn, e - he) > max_hor:
            return "distance"
        if max_ver > 0 and hd - d > max_ver:
            return "altitude"
        inclusions = [a for a in self.areas if a.inclusion]
        if inclusions and not any(a.contains(n, e) for a in inclusions):
            return "inclusion area"
        if any(a.contains(n, e) for a in self.areas if not a.inclusion):
            return "exclusion area"
        return None

    def active(self, c: Commander) -> bool:
        p = c.params.values
        return bool(self.areas) or p["GF_MAX_HOR_DIST"] > 0 or p["GF_MAX_VER_DIST"] > 0

    def allows(self, c: Commander, n: float, e: float, d: float) -> bool:
        """Whether a goto to (n, e, d) may be applied."""
        return not self.active(c) or self.violation(c, n, e, d) is None

    def check(self, c: Commander) -> None:
        """Once per control step: a new breach runs GF_ACTION; back inside re-arms it."""
        if not c.armed or not c.in_air or not self.active(c):
            self.breached = False
            return
        if not c.local_position_ok():
            return  # no position, no fence (the position-loss failsafe is in charge)
        est = c.sim.est
        why = self.violation(c, est.pn, est.pe, est.pd)
        if why is None:
            self.breached = False
            return
        if self.breached:
            return
        self.breached = True
        action = int(c.params["GF_ACTION"])
        if action == NONE:
            return
        from .commander import CRITICAL, WARNING

        words = {WARN: "", HOLD: ", holding", RTL: ", returning", TERMINATE: ", terminating",
                 LAND: ", landing"}  # fmt: skip
        severity = WARNING if action == WARN else CRITICAL
        c.status(severity, f"Geofence breached ({why}){words.get(action, '')}")
        if action == HOLD:  # brake and hold here (also out of a Hold flying to a target)
            c.failsafe_to(modes.HOLD, restart=True)
        elif action == RTL:
            c.failsafe_to(modes.RTL)
        elif action == LAND:
            c.failsafe_to(modes.LAND)
        elif action == TERMINATE:
            c.disarm(True, "flight termination (geofence)")
