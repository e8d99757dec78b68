"""AUTO.MISSION in process (navigator.py on the real commander, control cascade and 6-DOF
dynamics, no socket): the line between waypoints is flown as a line, items complete in order;
and the mission-transfer state machine (mission_transfer.py) on parsed MAVLink messages."""

from __future__ import annotations

import math
import random

import pytest

from fake_autopilot import mission_transfer as mt
from fake_autopilot import modes
from fake_autopilot.commander import Commander
from fake_autopilot.geodesy import GeoOrigin
from fake_autopilot.mavlink import mav
from fake_autopilot.navigator import LineTracker
from fake_autopilot.params import ParamTable
from fake_autopilot.simulation import Simulation

ORIGIN = GeoOrigin(47.397742, 8.545594, 488.0)
NAN = float("nan")


class Vehicle:
    def __init__(self, **params: float) -> None:
        self.params = ParamTable()
        for k, v in params.items():
            self.params.set(k, v)
        self.sim = Simulation(ORIGIN, self.params, random.Random(1), dt=0.004)
        self.texts: list[str] = []
        self.c = Commander(self.params, self.sim, lambda s, t: self.texts.append(t), lambda: None)

    def step(self, seconds: float, until=lambda: False) -> None:
        for _ in range(round(seconds / self.sim.dt)):
            sp = self.c.update(self.sim.dt)
            self.sim.step(sp, self.c.armed, landed=not self.c.in_air)
            if until():
                return


def _wp(seq: int, n: float, e: float, alt: float, cmd: int = 16, p1: float = 0.0) -> mt.Item:
    lat, lon, _ = ORIGIN.to_geodetic(n, e, 0.0)
    return mt.Item(seq, 6, cmd, int(seq == 0), 1, p1, 0.0, 0.0, NAN,
                   round(lat * 1e7), round(lon * 1e7), alt)  # fmt: skip


def test_line_tracker_trapezoid_ends_at_b_within_the_vertical_limit():
    tr = LineTracker((0.0, 0.0, -10.0), (30.0, 40.0, -20.0))
    assert tr.speed_limit(5.0, 1.0, 1.5) == pytest.approx(1.0 * tr.length / 10.0)
    peak = 0.0
    for _ in range(20000):
        tr.step(0.004, 5.0)
        peak = max(peak, tr.v)
    assert tr.point == pytest.approx((30.0, 40.0, -20.0)) and tr.v == 0.0
    assert peak == pytest.approx(5.0)
    assert tr.cross_track((15.0, 20.0, 0.0)) == pytest.approx(0.0, abs=1e-9)
    assert tr.cross_track((0.0, 10.0, 0.0)) == pytest.approx(6.0)


@pytest.mark.parametrize("wind_e", [0.0, 4.0])
def test_the_vehicle_flies_the_line_between_waypoints_not_a_pursuit(wind_e):
    """A dog-leg mission, calm and in a 4 m/s wind: between waypoints (3 m from each end) the
    vehicle stays within 0.5 m of the straight line from the previous waypoint. A pursuit of
    each waypoint from where the last one was accepted (3 m short, NAV_ACC_RAD) would start
    the second leg 2.8 m off its line and the third 2.4 m off."""
    v = Vehicle(SIM_WIND_E=wind_e, SIM_GPS_NOISE=0.0, NAV_ACC_RAD=3.0)
    v.step(5.0)
    pts = [(0, 0, 10), (50, 0, 10), (50, 40, 15), (0, 0, 10)]
    v.c.mission_loaded([_wp(i, *p) for i, p in enumerate(pts)], 0)
    assert v.c.arm(False) == 0 and v.c.set_mode(4, 4) == 0
    nav = v.c.navigator
    worst: dict[int, float] = {}
    while v.sim.t < 150 and not nav.finished:
        v.step(0.004)
        tr, s = nav.tracker, v.sim.truth
        if tr is not None and nav._phase == "track" and nav.current > 0 and tr.length > 1:
            along = (s.pn - tr.a[0]) * tr.unit[0] + (s.pe - tr.a[1]) * tr.unit[1]
            if 3.0 < along < tr.length - 3.0:
                xt = tr.cross_track((s.pn, s.pe, s.pd))
                worst[nav.current] = max(worst.get(nav.current, 0.0), xt)
    assert nav.finished and v.c.mode == modes.HOLD
    assert nav.reached == 3
    assert set(worst) == {1, 2, 3}
    assert max(worst.values()) < 0.5, worst  # measured: 0.30 m calm, 0.31 m in the wind


def test_mission_started_on_the_ground_climbs_to_mis_takeoff_alt_first():
    v = Vehicle(MIS_TAKEOFF_ALT=6.0, SIM_GPS_NOISE=0.0)
    v.step(5.0)
    v.c.mission_loaded([_wp(0, 20, 0, 3.0), _wp(1, 20, 20, 3.0)], 0)
    v.c.arm(False)
    v.c.set_mode(4, 4)
    v.step(30.0, until=lambda: v.sim.est.pd < -5.5)
    n, e = v.sim.truth.pn, v.sim.truth.pe
    assert math.hypot(n, e) < 0.3, "climbs in place before flying to the first waypoint"
    v.step(60.0, until=lambda: v.c.navigator.finished)
    assert v.c.navigator.finished and abs(v.sim.truth.pd + 3.0) < 0.8


def _reached(v: Vehicle) -> list[int]:
    return [m.seq for m in v.c.navigator.out if m.get_type() == "MISSION_ITEM_REACHED"]


def test_do_set_mission_current_224_answers_and_jump_reset_as_px4():
    """MAV_CMD_DO_SET_MISSION_CURRENT: DENIED for bad params, FAILED without a mission or out
    of range, ACCEPTED otherwise (-1 keeps the item); after a finished mission it flies again
    from the item, and param2 = 1 resets the DO_JUMP counters (the jump is flown again)."""
    v = Vehicle(SIM_GPS_NOISE=0.0)
    nav = v.c.navigator
    ok, denied, failed = mav.MAV_RESULT_ACCEPTED, mav.MAV_RESULT_DENIED, mav.MAV_RESULT_FAILED
    assert nav.set_current_command(0.0, 0.0) == failed, "no mission"
    v.step(5.0)
    jump = mt.Item(2, 2, 177, 0, 1, 1.0, 1.0, 0.0, 0.0, 0, 0, 0.0)  # DO_JUMP to 1, once
    v.c.mission_loaded([_wp(0, 0, 0, 5.0), _wp(1, 8, 0, 5.0), jump], 0)
    for p1, p2 in ((NAN, 0.0), (-2.0, 0.0), (1.0, 0.5), (1.0, NAN)):
        assert nav.set_current_command(p1, p2) == denied, (p1, p2)
    assert nav.set_current_command(3.0, 0.0) == failed, "out of range"
    assert nav.set_current_command(1.0, 0.0) == ok and nav.current == 1
    assert nav.set_current_command(-1.0, 0.0) == ok and nav.current == 1, "-1 keeps it"
    assert nav.set_current_command(0.0, 0.0) == ok and nav.current == 0
    assert v.c.arm(False) == 0 and v.c.set_mode(4, 4) == 0
    v.step(120.0, until=lambda: nav.finished)
    assert nav.finished and _reached(v) == [0, 1, 1]  # wp, wp, (jump) wp again
    nav.out.clear()
    assert nav.set_current_command(1.0, 0.0) == ok and not nav.finished
    assert v.c.set_mode(4, 4) == 0
    v.step(60.0, until=lambda: nav.finished)
    assert nav.finished and _reached(v) == [1], "the jump was used up: not flown again"
    nav.out.clear()
    assert nav.set_current_command(1.0, 1.0) == ok and not nav.finished
    assert v.c.set_mode(4, 4) == 0
    v.step(60.0, until=lambda: nav.finished)
    assert nav.finished and _reached(v) == [1, 1], "param2 = 1 reset the jump counter"


class Wire:
    """Messages as the vehicle receives them: packed by a GCS (245/190) and parsed."""

    def __init__(self) -> None:
        self.gcs = mav.MAVLink(None, srcSystem=245, srcComponent=190)
        self.rx = mav.MAVLink(None)
        self.stored: list[list[mt.Item]] = []
        self.texts: list[str] = []
        self.tx = mt.MissionTransfer(
            lambda items, cur: self.stored.append(items), lambda seq: True,
            lambda sev, text: self.texts.append(text),
        )  # fmt: skip

    def send(self, msg, t: float = 0.0) -> list:
        parsed = self.rx.parse_char(msg.pack(self.gcs))
        assert self.tx.handle(parsed, t)
        out, self.tx.out = self.tx.out, []
        return out


def _item_msg(seq: int, cmd: int = 16, mtype: int = 0, frame: int = 6, p1: float = 0.0):
    return mav.MAVLink_mission_item_int_message(
        1, 1, seq, frame, cmd, 0, 1, p1, 0.0, 0.0, 0.0, 473977420, 85455940, 10.0, mtype
    )


def test_transfer_upload_then_the_last_item_again_is_acked_again():
    w = Wire()
    (req,) = w.send(mav.MAVLink_mission_count_message(1, 1, 2, 0))
    assert (req.get_type(), req.seq, req.target_system, req.target_component) == (
        "MISSION_REQUEST_INT", 0, 245, 190,
    )  # fmt: skip
    assert w.send(_item_msg(0))[0].seq == 1
    (ack,) = w.send(_item_msg(1))
    assert ack.type == mt.ACCEPTED and len(w.stored[-1]) == 2
    (ack,) = w.send(_item_msg(1))  # the client lost the ACK and re-sent the last item
    assert ack.type == mt.ACCEPTED and len(w.stored) == 1


def test_transfer_refusals():
    w = Wire()
    w.send(mav.MAVLink_mission_count_message(1, 1, 1, 0))
    assert w.send(_item_msg(0, cmd=31337))[0].type == mt.UNSUPPORTED
    w.send(mav.MAVLink_mission_count_message(1, 1, 1, 0))
    assert w.send(_item_msg(0, frame=1))[0].type == mt.UNSUPPORTED_FRAME
    w.send(mav.MAVLink_mission_count_message(1, 1, 1, 0))
    assert w.send(_item_msg(0, mtype=1, cmd=5001, p1=4))[0].type == mt.ERROR  # wrong type
    w.send(mav.MAVLink_mission_count_message(1, 1, 1, 0))
    off_earth = mav.MAVLink_mission_item_int_message(
        1, 1, 0, 6, 16, 0, 1, NAN, NAN, NAN, NAN, 2_000_000_000, 0, math.inf, 0
    )
    assert w.send(off_earth)[0].type == mt.INVALID_PARAM5
    assert w.send(mav.MAVLink_mission_count_message(1, 1, 2000, 0))[0].type == mt.NO_SPACE
    assert w.send(mav.MAVLink_mission_count_message(1, 1, 1, 7))[0].type == mt.INVALID
    w.send(mav.MAVLink_mission_count_message(1, 1, 2, 0))
    assert w.send(mav.MAVLink_mission_count_message(1, 1, 5, 0))[0].seq == 0  # repeat: re-request
    w.send(_item_msg(0))
    assert w.send(mav.MAVLink_mission_count_message(1, 1, 5, 0))[0].type == mt.ERROR  # busy
    assert w.send(mav.MAVLink_mission_clear_all_message(1, 1, 0)) == []  # busy: no ACK
    w.tx.tick(10.0)
    assert w.texts[-1] == "Operation timeout" and w.tx.state == mt.State.IDLE
    assert w.stored == []


@pytest.mark.parametrize(("radius", "result"), [(0.0, mt.ACCEPTED), (8.0, mt.ACCEPTED),
                                                (NAN, mt.INVALID_PARAM1),
                                                (-1.0, mt.INVALID_PARAM1)])  # fmt: skip
def test_a_fence_circle_of_radius_0_is_accepted_as_px4_stores_it(radius: float, result: int):
    """PX4's parser stores a circle's radius as it comes (an empty circle is no error)."""
    circle = mt.Item(0, 0, mt.NAV_FENCE_CIRCLE_INCL, 0, 1, radius, 0.0, 0.0, 0.0, 0, 0, 0.0,
                     mission_type=mt.FENCE)  # fmt: skip
    assert mt.check_item(circle, mt.FENCE) == result
