"""GPS and link faults end to end: the real fake-autopilot process, real UDP, real MAVSDK.

Each GPS fault kind is injected the way PX4's own tests do it (``SYS_FAILURE_EN = 1`` with the
Param plugin, then ``Failure.inject``), and what MAVSDK reports must change the way the kind
says. Then whole missions: each GPS-loss policy of the runner, the estimator's position-loss
failsafe after ``EKF2_NOAID_TOUT``, and link loss firing the offboard-loss failsafe.
"""

from __future__ import annotations

import asyncio
import bisect
import contextlib
import csv
import itertools
import json
import math
from pathlib import Path

import pytest
from mavsdk.asyncio.plugins.failure import FailureError, FailureResult, FailureType, FailureUnit
from mavsdk.asyncio.plugins.telemetry import FixType, FlightMode

from fake_autopilot import simspeed
from fake_autopilot.launcher import LaunchOptions, launch
from sitl_harness.drone import Drone
from sitl_harness.geo import GeoPoint, TrackFrame
from sitl_harness.mission import FlightOptions, fly
from sitl_harness.scenario import load_scenario, resolve_scenario
from sitl_harness.soak import Cell, Criteria, Onset, judge, outcome_of

pytestmark = pytest.mark.sitl

SPEED = simspeed.MAX  # lockstep: the bounds below are in sim time, whatever the machine does
LINE = "soak/lines/line40_velocity"


# -- helpers ----------------------------------------------------------------------------------


async def _enable(drone: Drone, **params: float) -> None:
    await drone.param.set_param_int("SYS_FAILURE_EN", 1)
    for name, value in params.items():
        await drone.param.set_param_float(name, value)
    await drone.clock.sleep(1.0)  # the re-broadcast reaches MAVSDK's Failure plugin cache


async def _inject(drone: Drone, ftype: FailureType) -> float:
    """Inject (GPS, ftype); returns the sim time it was accepted."""
    for _ in range(20):
        try:
            await drone.failure.inject(FailureUnit.SENSOR_GPS, ftype, 0)
            return drone.clock.now()
        except FailureError as e:
            if e.result != FailureResult.DISABLED:
                raise
            await asyncio.sleep(0.02)
    raise AssertionError("Failure plugin still thinks SYS_FAILURE_EN is 0")


class RawGps:
    """Collects GPS_RAW_INT (MAVSDK raw_gps) and gps_info with the sim time they arrived."""

    def __init__(self, drone: Drone) -> None:
        self.drone = drone
        self.raw: list[tuple[float, object]] = []
        self.info: list[tuple[float, int, int]] = []
        self._tasks = [
            asyncio.create_task(self._pump(drone.telemetry.subscribe_raw_gps(), self.raw)),
            asyncio.create_task(self._info()),
        ]

    async def _pump(self, gen, into) -> None:
        async for item in gen:
            into.append((self.drone.clock.now(), item))

    async def _info(self) -> None:
        async for g in self.drone.telemetry.subscribe_gps_info():
            self.info.append((self.drone.clock.now(), int(g.fix_type), g.num_satellites))

    def between(self, t0: float, t1: float):
        return [r for t, r in self.raw if t0 <= t < t1]

    async def close(self) -> None:
        for task in self._tasks:
            task.cancel()
        for task in self._tasks:
            with contextlib.suppress(BaseException):
                await task


def _ne(lat: float, lon: float, ref: GeoPoint) -> tuple[float, float]:
    frame = TrackFrame(ref, GeoPoint(ref.lat_deg + 1e-3, ref.lon_deg))
    n, e, _ = frame.to_ned(lat, lon, 0.0)
    return n, e


async def _airborne(drone: Drone, alt: float = 3.0) -> None:
    await drone.wait_until_ready(30.0)
    await drone.set_takeoff_altitude(alt)
    await drone.arm()
    await drone.takeoff(None, 30.0, target=alt)


async def _fly_velocity(drone: Drone, vn: float, ve: float, seconds: float, yaw: float = 0.0):
    """Stream a velocity setpoint at 20 Hz of sim time (offboard must be on)."""
    t_end = drone.clock.now() + seconds
    while drone.clock.now() < t_end:
        await drone.set_velocity_ned(vn, ve, 0.0, yaw)
        await drone.clock.sleep(0.05)


def _events(run_dir: Path) -> list[dict]:
    return [json.loads(x) for x in (run_dir / "events.jsonl").read_text().splitlines()]


def _truth(run_dir: Path) -> list[dict]:
    with open(run_dir / "truth.csv", newline="") as f:
        return list(csv.DictReader(f))


# -- each fault kind, as MAVSDK sees it --------------------------------------------------------


@pytest.mark.sitl_destructive
async def test_off_no_fix_unhealthy_then_position_stops_and_comes_back(drone: Drone):
    await drone.wait_until_ready(30.0)
    await _enable(drone)
    t0 = await _inject(drone, FailureType.OFF)
    await drone.wait_until(
        lambda: drone.tel.gps_fix <= int(FixType.NO_FIX) and drone.tel.gps_sats == 0,
        2.0,
        "GPS_RAW_INT: no fix",
    )
    await drone.wait_until(lambda: not drone.tel.global_position_ok, 3.0, "GPS health cleared")
    # Dead reckoning: the estimate keeps coming until EKF2_NOAID_TOUT (5 s), then stops.
    await drone.clock.sleep(3.0)
    assert drone.clock.now() - drone.tel.position_t < 0.5, "position stopped before the timeout"
    await drone.wait_until(
        lambda: drone.saw_status("EKF: position invalid", since=t0), 4.0, "invalid text"
    )
    t_invalid = next(t for t, x in drone.tel.status_texts if x.startswith("EKF: position inv"))
    assert 4.8 <= t_invalid - t0 <= 5.6
    await drone.clock.sleep(1.0)
    assert drone.clock.now() - drone.tel.position_t > 0.8, "GLOBAL_POSITION_INT still flowing"
    assert drone.saw_status("EKF: GPS fusion stopped", since=t0)
    t1 = await _inject(drone, FailureType.OK)
    await drone.wait_until(
        lambda: drone.tel.gps_fix >= int(FixType.FIX_3D) and drone.tel.global_position_ok,
        3.0,
        "GPS back and healthy",
    )
    await drone.wait_until(lambda: drone.clock.now() - drone.tel.position_t < 0.3, 2.0, "pos")
    assert drone.saw_status("EKF: GPS fusion resumed", since=t1)


@pytest.mark.sitl_destructive
async def test_stuck_freezes_the_raw_fix(drone: Drone):
    await drone.wait_until_ready(30.0)
    await _enable(drone, SIM_GPS_NOISE=0.3)  # so that a live fix visibly moves on the ground
    gps = RawGps(drone)
    try:
        t_a = drone.clock.now()
        await drone.clock.sleep(2.0)
        live = {(r.latitude_deg, r.longitude_deg) for r in gps.between(t_a, t_a + 2.0)}
        assert len(live) >= 5, "the live fix should change from message to message"
        t0 = await _inject(drone, FailureType.STUCK)
        await drone.clock.sleep(3.0)
        stuck = gps.between(t0 + 0.5, t0 + 3.0)
        assert len(stuck) >= 8
        assert len({(r.latitude_deg, r.longitude_deg) for r in stuck}) == 1
        assert drone.tel.gps_fix >= int(FixType.FIX_3D)  # a stuck receiver still claims 3D
        await _inject(drone, FailureType.OK)
        t1 = drone.clock.now()
        await drone.clock.sleep(1.5)
        assert len({(r.latitude_deg, r.longitude_deg) for r in gps.between(t1 + 0.3, t1 + 1.5)}) > 3
    finally:
        await gps.close()


@pytest.mark.sitl_destructive
async def test_jump_steps_the_fix_then_the_estimator_resets_to_it(drone: Drone):
    await drone.wait_until_ready(30.0)
    await _enable(drone, SIM_GPS_JUMP=8.0, SIM_GPS_BEAR=90.0, SIM_GPS_DRIFT=0.0)
    ref = GeoPoint(drone.tel.home_lat, drone.tel.home_lon)
    gps = RawGps(drone)
    try:
        await drone.clock.sleep(1.0)
        est0 = _ne(drone.tel.lat, drone.tel.lon, ref)
        t0 = await _inject(drone, FailureType.WRONG)
        await drone.clock.sleep(1.0)
        after = [_ne(r.latitude_deg, r.longitude_deg, ref) for r in gps.between(t0 + 0.4, t0 + 1)]
        assert after and all(7.0 < e - est0[1] < 9.0 and abs(n - est0[0]) < 1.0 for n, e in after)
        # Outside the innovation gate: rejected (health drops), then reset to after 3 s.
        await drone.wait_until(lambda: not drone.tel.global_position_ok, 3.0, "fusion stopped")
        await drone.wait_until(
            lambda: drone.saw_status("EKF: position reset to GPS", since=t0), 4.0, "reset"
        )
        await drone.wait_until(lambda: drone.tel.global_position_ok, 3.0, "healthy again")
        est1 = _ne(drone.tel.lat, drone.tel.lon, ref)
        assert est1[1] - est0[1] == pytest.approx(8.0, abs=1.0), "the estimate jumped with it"
    finally:
        await gps.close()


@pytest.mark.sitl_destructive
async def test_drift_walks_the_fix_and_the_estimate_follows_unnoticed(drone: Drone):
    await drone.wait_until_ready(30.0)
    await _enable(drone, SIM_GPS_DRIFT=1.0, SIM_GPS_BEAR=0.0)
    ref = GeoPoint(drone.tel.home_lat, drone.tel.home_lon)
    est0 = _ne(drone.tel.lat, drone.tel.lon, ref)
    t0 = await _inject(drone, FailureType.WRONG)
    await drone.clock.sleep(5.0)
    est1 = _ne(drone.tel.lat, drone.tel.lon, ref)
    age = drone.clock.now() - t0
    assert est1[0] - est0[0] == pytest.approx(1.0 * age, abs=1.2)  # walked north at 1 m/s
    assert drone.tel.vn == pytest.approx(1.0, abs=0.3)  # with a velocity to match: spoofing
    assert drone.tel.global_position_ok and drone.tel.gps_fix >= int(FixType.FIX_3D)


@pytest.mark.sitl_destructive
async def test_degraded_grows_hdop_loses_satellites_drops_to_2d(drone: Drone):
    await drone.wait_until_ready(30.0)
    await _enable(drone, SIM_GPS_EPH_RT=1.0)
    gps = RawGps(drone)
    try:
        await drone.clock.sleep(0.5)
        hdop0 = gps.raw[-1][1].hdop
        t0 = await _inject(drone, FailureType.GARBAGE)
        await drone.wait_until(lambda: not drone.tel.global_position_ok, 6.0, "quality fails")
        assert drone.saw_status("EKF: GPS fusion stopped (quality", since=t0)
        await drone.wait_until(lambda: drone.tel.gps_fix == int(FixType.FIX_2D), 14.0, "2D fix")
        later = [r for t, r in gps.raw if t > t0 + 10.0]
        assert later[-1].hdop > hdop0 + 8.0
        assert drone.tel.gps_sats < 6
    finally:
        await gps.close()


@pytest.mark.sitl_destructive
async def test_intermittent_flaps(drone: Drone):
    await drone.wait_until_ready(30.0)
    await _enable(drone, SIM_GPS_PERIOD=2.0, SIM_GPS_DUTY=0.5)
    gps = RawGps(drone)
    try:
        t0 = await _inject(drone, FailureType.INTERMITTENT)
        await drone.clock.sleep(6.0)
        fixes = [f for t, f, _ in gps.info if t > t0 + 0.3]
        flips = sum(1 for a, b in itertools.pairwise(fixes) if (a >= 3) != (b >= 3))
        assert flips >= 4, f"fix type flipped {flips} times in 6 s of a 2 s on/off cycle"
    finally:
        await gps.close()


def _truth_north(path: Path, ref: GeoPoint):
    """The fake's truth log as a function: sim time -> metres north of ``ref`` (interpolated)."""
    with open(path, newline="") as f:
        rows = [(float(r["t"]), float(r["lat"]), float(r["lon"])) for r in csv.DictReader(f)]
    ts = [r[0] for r in rows]
    ns = [_ne(lat, lon, ref)[0] for _, lat, lon in rows]

    def north(t: float) -> float:
        i = max(1, min(len(ts) - 1, bisect.bisect_left(ts, t)))
        w = (t - ts[i - 1]) / (ts[i] - ts[i - 1])
        return ns[i - 1] + w * (ns[i] - ns[i - 1])

    return north


async def test_slow_and_delayed_seen_in_flight(tmp_path):
    """In flight north at 2 m/s: 'slow' leaves GPS_RAW_INT repeating one fix for a second,
    'delayed' makes the raw fix lag the ground truth by the extra delay.

    The lag is measured in sim time on both sides: each raw fix against the fake's truth log
    at the fix's own stamp (GPS_RAW_INT.time_usec, when the receiver output it), so how late
    the stream reaches Python does not enter."""
    truth_log = tmp_path / "truth.csv"
    with launch(LaunchOptions(lockstep=True, truth_log=truth_log)) as ap:
        drone = Drone(SPEED, lockstep=True)
        await drone.connect(ap.mavsdk_url)
        try:
            await _airborne(drone)
            await _enable(drone, SIM_GPS_SLOW_HZ=1.0, SIM_GPS_DELAY=1.0)
            gps = RawGps(drone)
            ref = GeoPoint(drone.tel.home_lat, drone.tel.home_lon)
            try:
                await drone.set_velocity_ned(2.0, 0.0, 0.0, 0.0)
                await drone.start_offboard()
                await _fly_velocity(drone, 2.0, 0.0, 3.0)
                t_a = drone.clock.now()
                await _fly_velocity(drone, 2.0, 0.0, 2.0)
                distinct_live = len({r.latitude_deg for r in gps.between(t_a, t_a + 2.0)})
                t0 = await _inject(drone, FailureType.SLOW)
                await _fly_velocity(drone, 2.0, 0.0, 4.0)
                distinct_slow = len({r.latitude_deg for r in gps.between(t0 + 1.2, t0 + 4.0)})
                await _inject(drone, FailureType.OK)
                await _fly_velocity(drone, 2.0, 0.0, 2.0)
                t_b = drone.clock.now()
                await _fly_velocity(drone, 2.0, 0.0, 2.0)
                t1 = await _inject(drone, FailureType.DELAYED)
                await _fly_velocity(drone, 2.0, 0.0, 4.0)
                await drone.stop_offboard()
            finally:
                await gps.close()
        finally:
            await drone.close()
        north = _truth_north(truth_log, ref)

    assert distinct_live >= 7 and distinct_slow <= 4, (distinct_live, distinct_slow)

    def lag_m(t0_: float, t1_: float) -> float:
        """Mean distance north the raw fix is behind the ground truth at the fix's stamp."""
        stamped = {r.timestamp_us: r for t, r in gps.raw if t0_ <= t < t1_}  # distinct fixes
        lags = [north(us * 1e-6) - _ne(r.latitude_deg, r.longitude_deg, ref)[0]
                for us, r in stamped.items()]  # fmt: skip
        assert len(lags) >= 5, (t0_, t1_, len(lags))
        return sum(lags) / len(lags)

    lag_live = lag_m(t_b, t_b + 2.0)
    lag_delayed = lag_m(t1 + 1.5, t1 + 4.0)
    # Live, the fix is the position one nominal latency (0.1 s: 0.2 m) before its stamp.
    assert lag_live == pytest.approx(0.2, abs=0.15), f"live fix {lag_live:.2f} m behind"
    assert lag_delayed - lag_live == pytest.approx(2.0, abs=0.3), (lag_live, lag_delayed)


async def test_timeline_faults_from_the_launch():
    """The other trigger: a sim-time timeline given at launch (the scenario's at_s faults)."""
    opts = LaunchOptions(
        lockstep=True,
        faults=[
            {"kind": "off", "at_s": 6.0, "duration_s": 2.0},
            {"kind": "link_outage", "at_s": 10.0, "duration_s": 1.5},
        ],
    )
    with launch(opts) as ap:
        d = Drone(SPEED, lockstep=True)
        await d.connect(ap.mavsdk_url)
        try:
            await d.wait_until(lambda: d.clock.now() > 6.3, 10.0, "6.3 s")
            assert d.tel.gps_fix <= int(FixType.NO_FIX)
            assert d.saw_status("GPS fault injected: off (timeline)")
            await d.wait_until(lambda: d.clock.now() > 8.5, 5.0, "8.5 s")
            assert d.tel.gps_fix >= int(FixType.FIX_3D)
            assert d.saw_status("GPS fault cleared (timeline)")
            # The outage: nothing arrives from 10 s to 11.5 s of sim time.
            await d.wait_until(lambda: d.clock.now() > 13.0, 8.0, "13 s")
            await d.clock.sleep(0.5)
            gap_texts = [t for t, _ in d.tel.status_texts if 10.05 < t < 11.45]
            assert not gap_texts
        finally:
            await d.close()


# -- the estimator's position-loss failsafe ------------------------------------------------------


@pytest.mark.sitl_destructive
@pytest.mark.parametrize(
    ("navl", "text", "mode"),
    [
        (1, "Failsafe: no position estimate, landing", FlightMode.LAND),
        (0, "Failsafe: no position estimate, holding altitude", FlightMode.ALTCTL),
    ],
)
async def test_position_loss_failsafe_after_the_noaid_timeout(drone: Drone, navl, text, mode):
    await drone.param.set_param_int("COM_POSCTL_NAVL", navl)
    await _airborne(drone)
    await drone.telemetry.set_rate_ground_truth(10.0)
    await _enable(drone)
    await drone.set_velocity_ned(0.0, 0.0, 0.0, 0.0)
    await drone.start_offboard()
    await _fly_velocity(drone, 0.0, 0.0, 1.0)
    t0 = await _inject(drone, FailureType.OFF)
    # Keep streaming setpoints: only the position loss may end offboard.
    task = asyncio.create_task(_fly_velocity(drone, 0.0, 0.0, 12.0))
    try:
        await drone.wait_until(lambda: drone.saw_status(text, since=t0), 9.0, "failsafe")
        t_fs = next(t for t, x in drone.tel.status_texts if t >= t0 and x == text)
        # EKF2_NOAID_TOUT 5 s, then COM_POS_FS_DELAY 1 s.
        assert 5.6 <= t_fs - t0 <= 6.8, f"failsafe {t_fs - t0:.2f} s after the dropout"
        await drone.wait_until(lambda: drone.tel.flight_mode == mode, 2.0, f"mode {mode}")
    finally:
        task.cancel()
        with contextlib.suppress(BaseException):
            await task
    h0 = drone.tel.truth_alt
    await drone.clock.sleep(3.0)
    if navl == 1:
        assert drone.tel.truth_alt < h0 - 1.0, "descending without a position"
        await drone.wait_until(lambda: not drone.tel.armed, 15.0, "landed and disarmed")
    else:
        assert abs(drone.tel.truth_alt - h0) < 0.5, "holding altitude on the barometer"
    t1 = await _inject(drone, FailureType.OK)
    if navl == 0:  # still in the air, holding altitude: the position comes back
        await drone.wait_until(
            lambda: drone.saw_status("Position estimate recovered", since=t1), 5.0, "recovered"
        )
    else:
        await drone.wait_until(
            lambda: drone.saw_status("EKF: GPS fusion resumed", since=t1), 5.0, "GPS back"
        )


# -- link faults ------------------------------------------------------------------------------


@pytest.mark.sitl_destructive
async def test_link_outage_fires_the_offboard_loss_failsafe(drone: Drone):
    await _airborne(drone)
    await drone.set_velocity_ned(0.0, 0.0, 0.0, 0.0)
    await drone.start_offboard()
    await _fly_velocity(drone, 0.0, 0.0, 1.0)
    t_out = drone.clock.now() + 1.0
    await drone.param.set_param_float("SIM_LINK_OUT_S", 3.0)
    await drone.param.set_param_float("SIM_LINK_OUT_AT", t_out)
    task = asyncio.create_task(_fly_velocity(drone, 0.0, 0.0, 8.0))
    try:
        await drone.wait_until(lambda: drone.clock.now() > t_out + 4.0, 8.0, "after the outage")
    finally:
        task.cancel()
        with contextlib.suppress(BaseException):
            await task
    # Nothing arrived during the outage; afterwards the vehicle is in Hold (COM_OBL_RC_ACT 5)
    # although the setpoints never stopped on our side: they did not reach it.
    await drone.wait_until(lambda: drone.tel.flight_mode == FlightMode.HOLD, 2.0, "Hold")
    assert drone.tel.in_air
    assert not [t for t, _ in drone.tel.status_texts if t_out + 0.1 < t < t_out + 2.9]


async def test_lossy_link_mission_completes_through_mavsdk_retries(tmp_path):
    sc = load_scenario(resolve_scenario(LINE)).with_overrides(**{"environment.seed": 3})
    out = await fly(
        sc,
        FlightOptions(
            sim_speed=10.0,
            run_dir=tmp_path / "run",
            extra_params={"SIM_LINK_LOSS": 15.0, "SIM_LINK_LAT": 0.05, "SIM_LINK_JIT": 0.03},
        ),
    )
    assert out.ok, f"{out.result.stage}: {out.result.reason}"
    assert out.truth is not None and out.truth.final_error_m < 0.5


# -- the runner's GPS-loss policies, whole missions ------------------------------------------


def _fault_scenario(policy: str, control: str = "velocity", **fault):
    sc = load_scenario(resolve_scenario(f"soak/lines/line40_{control}"))
    spec = {"kind": "off", "duration_s": 5.0, "at_along_fraction": 0.4, **fault}
    spec = {k: v for k, v in spec.items() if v is not None}
    return sc.with_overrides(**{"gps_loss.policy": policy, "environment.seed": 7, "faults": [spec]})


async def _fly_judged(sc, tmp_path: Path, speed: float = SPEED):
    out = await fly(sc, FlightOptions(sim_speed=speed, run_dir=tmp_path / "run"))
    f = sc.faults[0]
    trig = next(k for k in ("at_along_fraction", "at_stage", "at_s") if getattr(f, k) is not None)
    label = {"at_along_fraction": "along", "at_stage": "stage", "at_s": "at"}[trig]
    cell = Cell(0, "line", f.kind, Onset(label, getattr(f, trig)), f.duration_s, (0.0, 0.0), None)
    return out, judge(outcome_of(sc, out, None), cell, Criteria())


async def test_continue_policy_5s_dropout_mid_track_resumes_and_ends_at_a2(tmp_path):
    sc = _fault_scenario("continue")
    out, verdict = await _fly_judged(sc, tmp_path)
    assert out.ok, f"{out.result.stage}: {out.result.reason}"
    m = verdict["metrics"]
    assert m["fault_s"] == pytest.approx(5.0, abs=0.3)
    assert m["xt_fault_max_m"] <= Criteria().bound_m("continue", 5.0)  # 2.25 m
    words = [w for _, w in out.result.gps_transitions]
    assert words[0] == "lost" and "regained" in words
    t_regained = max(t for t, w in out.result.gps_transitions if w == "regained")
    arrived = next(e for e in _events(out.run_dir) if e["kind"] == "arrived")
    assert t_regained < arrived["t"], "tracking resumed on GPS before the arrival"
    assert out.truth.final_error_m < 0.5
    assert verdict["status"] == "pass", verdict["reasons"]
    # Every transition is logged, with why.
    gps = [e for e in _events(out.run_dir) if e["kind"] == "gps"]
    assert gps[0]["state"] == "lost" and gps[0]["reason"] and gps[0]["policy"] == "continue"
    assert gps[-1]["state"] == "regained" and gps[-1]["dr_error_m"] < 2.0


async def test_continue_policy_long_dropout_never_flies_on_a_stale_position(tmp_path):
    """10 s: the vehicle's estimate goes invalid and GLOBAL_POSITION_INT stops after 5 s. With
    the attitude interface (no position-loss failsafe in PX4 offboard attitude) the runner
    dead-reckons on its own, says so, and picks the GPS up again."""
    sc = _fault_scenario("continue", control="attitude", duration_s=10.0)
    out, verdict = await _fly_judged(sc, tmp_path)
    assert out.ok, f"{out.result.stage}: {out.result.reason}"
    states = [e["state"] for e in _events(out.run_dir) if e["kind"] == "gps"]
    assert states[:2] == ["lost", "stale"] and states[-1] == "regained"
    assert verdict["metrics"]["xt_fault_max_m"] <= Criteria().bound_m("continue", 10.0)
    assert verdict["status"] == "pass", verdict["reasons"]


@pytest.mark.parametrize("control", ["velocity", "attitude"])
@pytest.mark.parametrize(("kind", "duration_s"), [("off", 5.0), ("stuck", 3.0), ("jump", 3.0)])
async def test_hover_policy_holds_still_in_a_crosswind_then_finishes(
    tmp_path, control, kind, duration_s
):
    """The GPS goes bad mid-track (gone, frozen, or jumped 5 m) under a 1.5 m/s crosswind:
    the vehicle stops and holds still over the ground (ground truth) until the runner trusts
    the position again, then finishes at A2. A frozen fix is the hard one: the vehicle's
    estimator fuses its frozen velocity, so a loop closed on the vehicle's velocity estimate
    flies away (before: 8 m cross-track with the attitude interface, 18-20 m of drift with
    the velocity one)."""
    sc = _fault_scenario("hover", control, kind=kind, duration_s=duration_s, at_along_fraction=0.3)
    sc = sc.with_overrides(**{"environment.wind_east_m_s": 1.5})
    out, verdict = await _fly_judged(sc, tmp_path)
    assert out.ok, f"{out.result.stage}: {out.result.reason}"
    lost = next(t for t, w in out.result.gps_transitions if w == "lost")
    back = next(t for t, w in out.result.gps_transitions if w == "regained")
    fr = sc.frame
    truth = _truth(out.run_dir)
    hovering = [r for r in truth if lost + 2.5 <= float(r["t"]) <= back]
    assert len(hovering) > 20, "no samples while hovering"
    with open(out.run_dir / "telemetry.csv", newline="") as f:
        sent = [r for r in csv.DictReader(f) if lost + 2.5 <= float(r["t"]) <= back]
    if control == "attitude":  # the runner holds it: rolled into the wind, not level
        assert sent and max(abs(float(r["sp_roll"])) for r in sent) > 1.0
    at = [fr.track(*fr.to_ned(float(r["lat"]), float(r["lon"]), 0.0)[:2]) for r in hovering]
    drift = max(math.dist(p, q) for p in at[:: max(1, len(at) // 40)] for q in at)
    # The whole fault and the recovery after it stay near the line (truth).
    t_end = verdict["metrics"]["fault_clear_s"] + 5.0
    cross = max(abs(fr.track(*fr.to_ned(float(r["lat"]), float(r["lon"]), 0.0)[:2])[1])
                for r in truth if lost <= float(r["t"]) <= t_end)  # fmt: skip
    print(f"{control} {kind}: true drift {drift:.2f} m hovering, max cross-track {cross:.2f} m")
    assert drift < 1.5, f"drifted {drift:.2f} m over the ground while hovering"
    assert cross < 1.0, f"{cross:.2f} m off the line (truth)"
    assert out.truth.final_error_m < 0.5


async def test_land_policy_lands_where_the_gps_was_lost(tmp_path):
    sc = _fault_scenario("land", duration_s=30.0)
    out, verdict = await _fly_judged(sc, tmp_path)
    assert out.result.status.value == "gps_land"
    assert out.result.gps_transitions[0][1] == "lost"
    last = _truth(out.run_dir)[-1]
    assert last["armed"] == "0" and abs(float(last["d"])) < 0.05, "landed and disarmed"
    along, _ = sc.frame.track(*sc.frame.to_ned(float(last["lat"]), float(last["lon"]), 0.0)[:2])
    assert 0.3 * sc.frame.length_m < along < 0.7 * sc.frame.length_m, f"landed at {along:.1f} m"
    assert verdict["metrics"]["touchdown_m_s"] < 1.5
    assert verdict["status"] == "pass", verdict["reasons"]


async def test_abort_policy_aborts_at_once(tmp_path):
    sc = _fault_scenario("abort")
    out = await fly(sc, FlightOptions(sim_speed=SPEED, run_dir=tmp_path / "run"))
    assert out.result.status.value == "gps_abort"
    assert "policy: abort" in out.result.reason
    ev = _events(out.run_dir)
    lost = next(e for e in ev if e["kind"] == "gps")
    safe = next(e for e in ev if e["kind"] == "safe")
    assert safe["action"] == "land" and 0 <= safe["t"] - lost["t"] < 1.0


async def test_stage_relative_fault_fires_at_the_stage(tmp_path):
    sc = _fault_scenario("continue", at_along_fraction=None, at_stage="hold", duration_s=2.0)
    out = await fly(sc, FlightOptions(sim_speed=SPEED, run_dir=tmp_path / "run"))
    ev = _events(out.run_dir)
    hold = next(e["t"] for e in ev if e["kind"] == "stage" and e["stage"] == "hold")
    inj = next(e for e in ev if e["kind"] == "fault" and e["action"] == "inject")
    clr = next(e for e in ev if e["kind"] == "fault" and e["action"] == "clear")
    assert 0 <= inj["t"] - hold < 0.5
    assert clr["t"] - inj["t"] == pytest.approx(2.0, abs=0.3)
    assert out.ok, f"{out.result.stage}: {out.result.reason}"
