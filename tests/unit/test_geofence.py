"""The geofence areas' geometry (the hook an uploaded fence plan fills)."""

from __future__ import annotations

from fake_autopilot.geofence import CircleArea, PolygonArea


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
