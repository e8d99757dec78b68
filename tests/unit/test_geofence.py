"""The geofence areas' geometry, the areas an uploaded fence plan makes, and PX4's rule for
several of them (inside one inclusion area at least, outside every exclusion area)."""

from __future__ import annotations

from dataclasses import dataclass

from fake_autopilot.geofence import (
    CIRCLE_EXCL,
    POLY_INCL,
    CircleArea,
    Geofence,
    PolygonArea,
    areas_from_plan,
)
from fake_autopilot.params import ParamTable


def test_circle_contains():
    c = CircleArea(10.0, -5.0, 3.0)
    assert c.contains(10.0, -5.0) and c.contains(12.9, -5.0)
    assert not c.contains(13.1, -5.0) and not c.contains(10.0, -8.5)


def test_polygon_contains_convex_and_concave():
    square = PolygonArea(((0.0, 0.0), (10.0, 0.0), (10.0, 10.0), (0.0, 10.0)))
    assert square.contains(5.0, 5.0) and square.contains(0.1, 9.9)
    assert not square.contains(-0.1, 5.0) and not square.contains(5.0, 10.1)
    # An L: the notch (7, 7) is outside, the arms are inside.
    ell = PolygonArea(((0.0, 0.0), (10.0, 0.0), (10.0, 4.0), (4.0, 4.0), (4.0, 10.0), (0.0, 10.0)))
    assert ell.contains(8.0, 2.0) and ell.contains(2.0, 8.0)
    assert not ell.contains(7.0, 7.0)
    # Vertex order (clockwise or not) does not matter.
    assert PolygonArea(tuple(reversed(square.vertices))).contains(5.0, 5.0)


@dataclass
class _Item:
    command: int
    param1: float
    x: int
    y: int


def _ne(lat: float, lon: float) -> tuple[float, float]:
    return lat * 100.0, lon * 100.0  # a toy projection: 0.01 deg = 1 m


def test_a_fence_plan_becomes_its_polygons_and_circles():
    square = [
        _Item(POLY_INCL, 4, x, y) for x, y in ((0, 0), (10**6, 0), (10**6, 10**6), (0, 10**6))
    ]
    plan = [*square, _Item(CIRCLE_EXCL, 2.0, 5 * 10**5, 5 * 10**5), _Item(5000, 0, 0, 0)]
    areas = areas_from_plan(plan, _ne)
    assert len(areas) == 2
    poly, circle = areas
    assert isinstance(poly, PolygonArea) and poly.inclusion
    assert poly.vertices == ((0.0, 0.0), (10.0, 0.0), (10.0, 10.0), (0.0, 10.0))
    assert isinstance(circle, CircleArea) and not circle.inclusion
    assert (circle.n, circle.e, circle.radius_m) == (5.0, 5.0, 2.0)
    assert areas_from_plan(square[:3], _ne) == []  # a polygon cut short is no area


class _Vehicle:
    home_ned = (0.0, 0.0, 0.0)
    params = ParamTable()


def test_inside_one_inclusion_area_is_enough_and_any_exclusion_area_breaks_it():
    fence = Geofence(
        [
            PolygonArea(((0.0, 0.0), (10.0, 0.0), (10.0, 10.0), (0.0, 10.0))),
            CircleArea(0.0, 0.0, 0.0),  # MAVSDK's example's "no circle": an empty inclusion
            CircleArea(5.0, 5.0, 1.0, inclusion=False),
        ]
    )
    v = _Vehicle()
    assert fence.violation(v, 2.0, 2.0, 0.0) is None
    assert fence.violation(v, 20.0, 2.0, 0.0) == "inclusion area"
    assert fence.violation(v, 5.0, 5.5, 0.0) == "exclusion area"
    only_exclusions = Geofence([CircleArea(0.0, 0.0, 3.0, inclusion=False)])
    assert only_exclusions.violation(v, 9.0, 9.0, 0.0) is None  # outside them is inside
