"""The orbit task's setpoints: direction, centripetal feed-forward, yaw behaviours, approach."""

from __future__ import annotations

import math
from types import SimpleNamespace

import pytest

from fake_autopilot.orbit import OrbitTask, YawBehaviour


def _est(n: float, e: float, vn: float = 0.0, ve: float = 0.0):
    return SimpleNamespace(pn=n, pe=e, pd=-5.0, vn=vn, ve=ve, vd=0.0)


def _task(velocity: float, yaw: YawBehaviour, at=(10.0, 0.0)) -> OrbitTask:
    t = OrbitTask(0.0, 0.0, -5.0, 10.0, velocity, yaw, initial_yaw=0.3)
    t.start(*at, -5.0, 0.0, 0.0, 0.0)
    t.speed_now = velocity  # ramped up
    return t


def test_clockwise_north_of_centre_flies_east_pulled_to_the_centre():
    t = _task(2.0, YawBehaviour.FRONT_TO_CENTER)
    assert not t.approaching
    sp = t.setpoint(0.004, _est(10.0, 0.0, 0.0, 2.0), 5.0, 3.0, 1.5)
    assert sp.position[:2] == pytest.approx((10.0, 0.0), abs=1e-3)
    assert sp.velocity[:2] == pytest.approx((0.0, 2.0), abs=1e-3)
    assert sp.acceleration[:2] == pytest.approx((-0.4, 0.0), abs=1e-3)  # v^2/r to the centre
    assert math.remainder(sp.yaw - math.pi, math.tau) == pytest.approx(0.0, abs=1e-9)


@pytest.mark.parametrize(
    ("velocity", "yaw", "expected"),
    [
        (2.0, YawBehaviour.FRONT_TANGENT, math.pi / 2),  # clockwise: east at the north point
        (-2.0, YawBehaviour.FRONT_TANGENT, -math.pi / 2),  # counter-clockwise: west
        (2.0, YawBehaviour.INITIAL_HEADING, 0.3),
        (2.0, YawBehaviour.RC_CONTROLLED, 0.3),
    ],
)
def test_yaw_behaviours(velocity, yaw, expected):
    sp = _task(velocity, yaw).setpoint(0.004, _est(10.0, 0.0), 5.0, 3.0, 1.5)
    assert math.remainder(sp.yaw - expected, math.tau) == pytest.approx(0.0, abs=1e-9)
    assert math.copysign(1.0, sp.velocity[1]) == math.copysign(1.0, velocity)


def test_uncontrolled_yaw_is_free():
    sp = _task(2.0, YawBehaviour.UNCONTROLLED).setpoint(0.004, _est(10.0, 0.0), 5.0, 3.0, 1.5)
    assert math.isnan(sp.yaw)


def test_far_from_the_circle_it_approaches_first():
    t = _task(2.0, YawBehaviour.FRONT_TO_CENTER, at=(25.0, 0.0))
    assert t.approaching
    sp = t.setpoint(0.004, _est(25.0, 0.0), 5.0, 3.0, 1.5)
    assert sp.velocity[0] < 0.0 and abs(sp.velocity[1]) < 1e-9, "straight in towards the circle"
