"""Can the bundled vehicle fly a scenario on one battery? The range check every command runs
before anything starts, computed from the simulator's own battery model (``fake_autopilot.
battery.Battery`` draining for ``fake_autopilot.vehicle.QuadParams``); see ``docs/cli.md``."""

from __future__ import annotations

import math

from fake_autopilot.battery import Battery
from fake_autopilot.vehicle import QuadParams

from .scenario import Scenario, ScenarioError

__all__ = ["BATTERY_RESERVE", "battery_range_m", "check_battery_range"]

BATTERY_RESERVE = 0.20  # land with >= 20 % of the usable capacity left (PX4 BAT_LOW_THR 15 %)
TAKEOFF_SPEED_M_S = 1.5  # MPC_TKO_SPEED
LAND_SPEED_M_S = 0.7  # MPC_LAND_SPEED (the whole descent, conservatively)
GROUND_MARGIN_S = 60.0  # settling at A1 and A2, turns, the approach: airborne time off the line


def battery_range_m(
    speed_m_s: float,
    altitude_m: float,
    wind_m_s: float = 0.0,
    hold_s: float = 2.0,
    reserve: float = BATTERY_RESERVE,
) -> float:
    """The longest line the bundled vehicle can fly on one battery, in metres.

    From ``fake_autopilot.vehicle.QuadParams`` and its ``Battery`` model (the 4S 5000 mAh pack,
    80 % usable, ~300 W in hover: 11.6 min): the pack is drained first by the airborne time off
    the line at hover thrust in the wind (takeoff at 1.5 m/s, descent at 0.7 m/s, ``hold_s``
    and a 60 s margin), then at the thrust of level flight at ``speed_m_s`` into a headwind
    ``wind_m_s`` (thrust = sqrt(W^2 + drag^2)) until only ``reserve`` of the usable capacity is
    left; range = speed x that time. Forward-flight induced-power savings are not modelled, so
    the estimate is conservative.
    """
    p = QuadParams()
    w = p.weight_n
    hover = math.hypot(w, p.horizontal_drag_n(abs(wind_m_s)))
    cruise = math.hypot(w, p.horizontal_drag_n(speed_m_s + abs(wind_m_s)))
    bat = Battery(p)
    overhead = (
        altitude_m / TAKEOFF_SPEED_M_S + altitude_m / LAND_SPEED_M_S + hold_s + GROUND_MARGIN_S
    )
    dt = 1.0
    t = 0.0
    while t < overhead:
        bat.step(dt, hover)
        t += dt
    cruise_s = 0.0
    while bat.soc > reserve and cruise_s < 86_400.0:
        bat.step(dt, cruise)
        cruise_s += dt
    return speed_m_s * cruise_s


def check_battery_range(sc: Scenario, label: str) -> None:
    """Raise :class:`ScenarioError` if the scenario's line (plus its start offset) is longer
    than :func:`battery_range_m` in the scenario's wind (gusts counted as 2 sigma)."""
    length = sc.frame.length_m
    m = sc.mission
    wind = math.hypot(sc.environment.wind_north_m_s, sc.environment.wind_east_m_s)
    wind += 2.0 * sc.environment.gust_std_m_s
    dist = length + abs(m.start_offset_m)
    limit = battery_range_m(m.speed_m_s, m.altitude_m, wind, m.hold_s)
    if dist > limit:
        raise ScenarioError(
            f"{label}: A1->A2 is {dist:.0f} m, longer than the {limit:.0f} m the vehicle can fly "
            f"on its battery at {m.speed_m_s:g} m/s and {m.altitude_m:g} m"
            + (f" in {wind:.1f} m/s of wind" if wind else "")
            + f" (keeping a {BATTERY_RESERVE:.0%} reserve)"
        )
