"""What PX4 answers beside offboard, flown with real MAVSDK against the real fake in lockstep:
DO_ORBIT (``action.do_orbit``), a goto while still taking off, and the IMU stream on request."""

from __future__ import annotations

import asyncio
import csv
import itertools
import math
from pathlib import Path

import pytest
from mavsdk.asyncio.plugins.action import OrbitYawBehavior
from mavsdk.asyncio.plugins.telemetry import FlightMode

from fake_autopilot.autopilot import PX4_SITL_HOME
from fake_autopilot.geodesy import GeoOrigin
from fake_autopilot.launcher import LaunchOptions, launch
from sitl_harness.drone import Drone

pytestmark = pytest.mark.sitl

M_PER_DEG_LAT = 111_320.0
# Radius held within 0.3 m: the estimate the orbit is flown on carries the GPS model's error
# (SIM_GPS_NOISE 0.05 m 1-sigma, Gauss-Markov) plus the estimator's lag, ~0.1 m together at 3
# sigma; the position loop tracks the centripetal feed-forward (v^2/r = 0.5 m/s^2, a 3 deg
# bank) with a small steady lag. 0.3 m is three times that budget and a tenth of NAV_ACC_RAD
# times three; a controller that ignored the centripetal term or flew a pursuit would leave
# the circle by metres (r * (1 - cos) of a chord).
RADIUS_BOUND_M = 0.3


def _truth(path: Path) -> list[dict[str, str]]:
    with path.open() as f:
        return list(csv.DictReader(f))


async def _flying(tmp_path: Path, alt: float = 5.0, **launch_kw) -> tuple:
    ap = launch(LaunchOptions(lockstep=True, seed=4, truth_log=tmp_path / "truth.csv", **launch_kw))
    drone = Drone(math.inf, lockstep=True)
    await drone.connect(ap.mavsdk_url)
    await drone.wait_until_ready()
    await drone.arm()
    await drone.takeoff(alt)
    return ap, drone


async def test_do_orbit_holds_radius_speed_and_centre(tmp_path):
    radius, speed = 8.0, 2.0
    ap, drone = await _flying(tmp_path)
    try:
        t = drone.tel
        # Centre 12 m north of the vehicle: it first flies 4 m to the circle, then circles.
        c_lat, c_lon = t.lat + 12.0 / M_PER_DEG_LAT, t.lon
        await drone.action.do_orbit(
            radius, speed, OrbitYawBehavior.HOLD_FRONT_TO_CIRCLE_CENTER, c_lat, c_lon,
            t.home_alt + 6.0,
        )  # fmt: skip
        await drone.wait_until(lambda: t.flight_mode == FlightMode.POSCTL, 2.0, "Orbit mode")
        await drone.wait_until(lambda: abs(t.rel_alt - 6.0) < 0.2, 15.0, "orbit altitude")
        await drone.clock.sleep(12.0)  # approach flown, speed ramped up, settled
        t0 = drone.clock.now()
        period = 2 * math.pi * radius / speed
        await drone.clock.sleep(period)
        t1 = drone.clock.now()
        assert t.flight_mode == FlightMode.POSCTL
    finally:
        await drone.close()
        ap.stop()
    rows = [r for r in _truth(tmp_path / "truth.csv") if t0 <= float(r["t"]) <= t1]
    assert rows and all(r["mode"] == "Orbit" for r in rows)
    cn, ce, _ = GeoOrigin(*PX4_SITL_HOME).to_ned(c_lat, c_lon, 0.0)  # the fake's own frame
    pts = [(float(r["n"]) - cn, float(r["e"]) - ce) for r in rows]
    rho = [math.hypot(a, b) for a, b in pts]
    worst = max(abs(x - radius) for x in rho)
    assert worst < RADIUS_BOUND_M, f"radius off by up to {worst:.3f} m"
    # Centre: the mean of one full orbit's points is the circle's centre.
    mn = sum(a for a, _ in pts) / len(pts)
    me = sum(b for _, b in pts) / len(pts)
    assert math.hypot(mn, me) < 0.3, f"orbit centred {mn:.2f} N {me:.2f} E off the command"
    speeds = [math.hypot(float(r["vn"]), float(r["ve"])) for r in rows]
    assert abs(sum(speeds) / len(speeds) - speed) < 0.1
    # Clockwise seen from above (positive radius): the bearing from the centre increases, by a
    # full turn over the period.
    swept = sum(
        math.remainder(math.atan2(b2, a2) - math.atan2(b1, a1), math.tau)
        for (a1, b1), (a2, b2) in itertools.pairwise(pts)
    )
    assert swept == pytest.approx(math.tau, rel=0.05)
    # Nose to the centre: the yaw points from the vehicle to the centre.
    yaw_err = [
        abs(math.remainder(float(r["yaw"]) - math.atan2(-b, -a), math.tau))
        for r, (a, b) in zip(rows, pts, strict=True)
    ]
    assert max(yaw_err) < math.radians(5.0)
    assert abs(float(rows[-1]["d"]) - float(rows[0]["d"])) < 0.2


async def test_do_orbit_refused_on_the_ground(tmp_path):
    ap = launch(LaunchOptions(lockstep=True))
    drone = Drone(math.inf, lockstep=True)
    try:
        await drone.connect(ap.mavsdk_url)
        await drone.wait_until_ready()
        t = drone.tel
        with pytest.raises(Exception, match="COMMAND_DENIED"):
            await drone.action.do_orbit(
                5.0, 1.0, OrbitYawBehavior.HOLD_FRONT_TO_CIRCLE_CENTER, t.lat, t.lon, t.alt_amsl
            )
    finally:
        await drone.close()
        ap.stop()


async def _armed(seed: int) -> tuple:
    """A lockstep fake launched, connected, ready and armed on the ground (closed on failure)."""
    ap = launch(LaunchOptions(lockstep=True, seed=seed))
    drone = Drone(math.inf, lockstep=True)
    try:
        await drone.connect(ap.mavsdk_url)
        await drone.wait_until_ready()
        await drone.arm()
    except BaseException:
        await drone.close()
        ap.stop()
        raise
    return ap, drone


async def test_goto_during_takeoff_is_accepted_and_flown(tmp_path):
    ap, drone = await _armed(seed=2)
    try:
        t = drone.tel
        await drone.action.takeoff()
        await drone.wait_until(lambda: t.flight_mode == FlightMode.TAKEOFF, 2.0, "Takeoff")
        await drone.clock.sleep(1.0)
        assert t.flight_mode == FlightMode.TAKEOFF and t.rel_alt < 2.0, "still climbing"
        lat, lon = t.home_lat + 10.0 / M_PER_DEG_LAT, t.home_lon
        await drone.goto(lat, lon, t.home_alt + 4.0, 0.0)  # PX4 accepts it in Takeoff
        await drone.wait_until(lambda: t.flight_mode == FlightMode.HOLD, 2.0, "Hold")
        n, e = 0.0, 0.0

        def there() -> bool:
            nonlocal n, e
            n = (t.lat - t.home_lat) * M_PER_DEG_LAT
            e = (t.lon - t.home_lon) * M_PER_DEG_LAT * math.cos(math.radians(t.home_lat))
            return math.hypot(n - 10.0, e) < 0.3 and abs(t.rel_alt - 4.0) < 0.3

        await drone.wait_until(there, 20.0, "at the goto target")
        assert t.in_air and t.flight_mode == FlightMode.HOLD
    finally:
        await drone.close()
        ap.stop()


async def test_goto_armed_on_the_ground_climbs_and_goes(tmp_path):
    ap, drone = await _armed(seed=5)
    try:
        t = drone.tel
        lat, lon = t.home_lat, t.home_lon + 6.0 / (M_PER_DEG_LAT * math.cos(math.radians(t.lat)))
        await drone.goto(lat, lon, t.home_alt + 3.0, 90.0)
        await drone.wait_until(lambda: t.in_air, 5.0, "lift-off")
        await drone.wait_until(
            lambda: (
                abs(t.rel_alt - 3.0) < 0.3
                and abs((t.lon - t.home_lon) * M_PER_DEG_LAT * math.cos(math.radians(t.lat)) - 6.0)
                < 0.3
            ),
            20.0,
            "at the goto target",
        )
    finally:
        await drone.close()
        ap.stop()


async def test_imu_on_request(tmp_path):
    ap, drone = await _flying(tmp_path, alt=3.0)
    samples = []
    try:
        await drone.clock.sleep(5.0)  # the climb's end settled: a steady hover
        await drone.telemetry.set_rate_imu(50.0)

        async def collect():
            async for imu in drone.telemetry.subscribe_imu():
                samples.append(imu)

        task = asyncio.create_task(collect())
        await drone.clock.sleep(1.0)
        task.cancel()
        samples.append(await drone.telemetry.imu())  # the getter: the latest sample
    finally:
        await drone.close()
        ap.stop()
    assert len(samples) > 40, f"{len(samples)} IMU samples in 1 s (sim) at 50 Hz"
    assert samples[-1].timestamp_us == samples[-2].timestamp_us, "imu() is the latest"
    stamps = [s.timestamp_us for s in samples[:-1]]
    gaps = sorted(b - a for a, b in itertools.pairwise(stamps))
    assert gaps[len(gaps) // 2] == pytest.approx(20_000, abs=2_000), "50 Hz of sim time"
    for s in samples:  # hovering: the specific force holds the vehicle up, no rotation
        a, w, m = s.acceleration_frd, s.angular_velocity_frd, s.magnetic_field_frd
        assert a.down_m_s2 == pytest.approx(-9.81, abs=0.4)
        assert math.hypot(a.forward_m_s2, a.right_m_s2) < 0.5
        assert max(abs(w.forward_rad_s), abs(w.right_rad_s), abs(w.down_rad_s)) < 0.2
        assert 0.25 < math.hypot(m.forward_gauss, m.right_gauss, m.down_gauss) < 0.65
        assert 0.0 < s.temperature_degc < 20.0
