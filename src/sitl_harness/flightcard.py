"""A flight-card API for tests, in the spirit of PX4's ``mavsdk_tests``.

    await card.wait_until_ready()
    await card.arm()
    await card.takeoff()
    await card.track(a1, a2)
    await card.land()
    await card.wait_until_disarmed()
    card.assert_within(a2, 0.5)

The mechanics live in ``Drone`` (connection, waits) and ``MissionRunner`` (the tracking
stages); the card only sequences them and checks, so a test reads like the flight it flies.
"""

from __future__ import annotations

import math
from typing import Any

from .drone import Drone
from .geo import GeoPoint, TrackFrame
from .mission import line_scenario
from .records import RunRecorder
from .runner import MissionError, MissionRunner

Point = GeoPoint | tuple[float, float]


def _pt(p: Point) -> GeoPoint:
    return p if isinstance(p, GeoPoint) else GeoPoint(p[0], p[1])


class FlightCard:
    def __init__(self, drone: Drone, recorder: RunRecorder | None = None) -> None:
        self.drone = drone
        self.rec = recorder
        self.last_runner: MissionRunner | None = None

    @property
    def tel(self):
        return self.drone.tel

    async def wait_until_ready(self, timeout_s: float = 30.0) -> None:
        await self.drone.wait_until_ready(timeout_s)

    async def arm(self) -> None:
        await self.drone.arm()

    async def takeoff(self, alt_m: float | None = None, timeout_s: float = 30.0) -> None:
        await self.drone.takeoff(alt_m, timeout_s)

    async def track(self, a1: Point, a2: Point, **scenario: Any) -> MissionRunner:
        """Climb to A1, fly offboard along A1->A2 with the guidance law, hold at A2.

        Keyword arguments go to ``line_scenario`` (``altitude_m``, ``speed_m_s``, ``control``,
        ``guidance={...}``, ...)."""
        p1, p2 = _pt(a1), _pt(a2)
        sc = line_scenario((p1.lat_deg, p1.lon_deg), (p2.lat_deg, p2.lon_deg), **scenario)
        runner = MissionRunner(sc, self.drone, self.drone.url, self.rec)
        self.last_runner = runner
        try:
            runner.check_start_distance()
            await runner.fly_line()
        except MissionError as e:
            raise AssertionError(f"track {p1} -> {p2} failed at {e}") from None
        return runner

    async def land(self, timeout_s: float = 60.0) -> None:
        await self.drone.land(timeout_s)

    async def wait_until_disarmed(self, timeout_s: float = 15.0) -> None:
        await self.drone.wait_until_disarmed(timeout_s)

    def distance_to(self, point: Point) -> float:
        """Horizontal metres from the vehicle's reported position to ``point``."""
        p = _pt(point)
        frame = TrackFrame(p, GeoPoint(p.lat_deg + 1e-3, p.lon_deg))
        n, e, _ = frame.to_ned(self.tel.lat, self.tel.lon, 0.0)
        return math.hypot(n, e)

    def assert_within(self, point: Point, radius_m: float) -> None:
        d = self.distance_to(point)
        assert d <= radius_m, f"vehicle is {d:.2f} m from {_pt(point)}, expected <= {radius_m} m"

    def assert_home_within(self, radius_m: float) -> None:
        self.assert_within((self.tel.home_lat, self.tel.home_lon), radius_m)
