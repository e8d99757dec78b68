"""The offboard setpoint interfaces, one control period at a time (pure: no vehicle)."""

from __future__ import annotations

import math
from types import SimpleNamespace

import pytest

from sitl_harness.guidance import GuidanceInput, GuidanceParams, guidance_step
from sitl_harness.scenario import ControlMode
from sitl_harness.setpoints import (
    AttitudeInterface,
    TrackState,
    VelocityInterface,
    interface_for,
)

LAW = guidance_step(GuidanceParams().validate(), GuidanceInput(1.0, 5.0, 0.3, 0.0, 2.0))


def _state(*, vn=0.0, ve=0.0, yaw_deg=0.0, chi=0.0, v_cmd=0.0, hover=False, lost=False):
    watch = SimpleNamespace(vn=vn, ve=ve, fresh=True, lost=lost, frozen=False)
    tel = SimpleNamespace(vn=vn, ve=ve, vd=0.0, yaw_deg=yaw_deg)
    return TrackState(tel, watch, LAW, chi, v_cmd, 0.0, 0.0, hover, 0.05)


def test_interface_for_each_control_mode():
    assert isinstance(interface_for(ControlMode.VELOCITY, 0.5, 0.5), VelocityInterface)
    assert isinstance(interface_for(ControlMode.ATTITUDE, 0.5, 0.5), AttitudeInterface)


def test_velocity_flies_the_commanded_course_and_speed():
    sp = VelocityInterface().step(_state(chi=math.radians(30.0), v_cmd=2.0))
    assert (sp.vn, sp.ve) == pytest.approx((2.0 * math.cos(math.pi / 6), 1.0))
    assert sp.yaw_deg == pytest.approx(30.0) and sp.vd == 0.0
    assert set(sp.log()) == {"sp_vn", "sp_ve", "sp_vd", "sp_yaw"}


def test_attitude_rolls_by_the_laws_tilt_while_tracking():
    sp = AttitudeInterface(0.5, math.radians(30.0)).step(_state(vn=2.0, v_cmd=2.0))
    assert sp.roll_deg == pytest.approx(math.degrees(LAW.tilt_rad))
    assert set(sp.log()) == {"sp_roll", "sp_pitch", "sp_yaw", "sp_thrust"}


def test_attitude_hover_rolls_and_pitches_against_the_drift():
    """Hovering facing north while carried east and north: roll left (negative), pitch up
    (positive: nose up brakes a northward drift), growing with the integral."""
    iface = AttitudeInterface(0.5, math.radians(30.0))
    first = iface.step(_state(vn=0.5, ve=1.0, hover=True))
    for _ in range(20):
        later = iface.step(_state(vn=0.5, ve=1.0, hover=True))
    assert first.roll_deg < 0 and later.roll_deg < first.roll_deg
    assert first.pitch_deg > 0 and later.pitch_deg > first.pitch_deg
