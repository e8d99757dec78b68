"""Micro-benchmark of the physics and control hot loops.

Prints µs per ``QuadrotorDynamics.step`` and per ``ControlCascade.update`` (250 Hz
calls; the position loop runs on every 5th call), measured with
``time.perf_counter`` over ``--steps`` calls (default 100 000), and per whole
``FakeAutopilot.step`` of a vehicle hovering at 5 m (commander, simulation, telemetry, truth
log off)::

    python bench/bench_physics.py [--steps N]
    SITL_NATIVE=0 python bench/bench_physics.py   # the step modules as Python, not compiled
"""

from __future__ import annotations

import argparse
import math
import time

from fake_autopilot import native
from fake_autopilot.autopilot import AutopilotConfig, FakeAutopilot
from fake_autopilot.control import (
    AttitudeSetpoint,
    ControlCascade,
    ControlLimits,
    Estimate,
    RateSetpoint,
    TrajectorySetpoint,
)
from fake_autopilot.dynamics import QuadrotorDynamics
from fake_autopilot.mixer import QuadXMixer
from fake_autopilot.vehicle import QuadParams

DT = 0.004


def _hover_dynamics(params: QuadParams) -> QuadrotorDynamics:
    dyn = QuadrotorDynamics(params)
    dyn.reset(0.0, 0.0, -20.0, 0.0)
    w = params.motor_omega_max * math.sqrt(params.hover_thrust_fraction)
    dyn.state.motor_omega[:] = [w, w, w, w]
    return dyn


def bench_dynamics(n: int) -> float:
    """µs per dynamics step in free flight with slightly asymmetric commands and wind."""
    params = QuadParams()
    dyn = _hover_dynamics(params)
    h = params.hover_thrust_fraction
    cmd = [h + 0.001, h - 0.001, h + 0.0005, h - 0.0005]
    wind = (2.0, -1.0, 0.1)
    step = dyn.step
    t0 = time.perf_counter()
    for _ in range(n):
        step(DT, cmd, wind)
    return (time.perf_counter() - t0) / n * 1e6


def bench_cascade(n: int, setpoint: object) -> float:
    """µs per cascade update (closed loop with the dynamics, which is timed separately)."""
    params = QuadParams()
    dyn = _hover_dynamics(params)
    cas = ControlCascade(params, ControlLimits.for_vehicle(params))
    s = dyn.state
    est = Estimate.from_state(s)
    update = cas.update
    step = dyn.step
    wind = (0.0, 0.0, 0.0)
    total = 0.0
    clock = time.perf_counter
    for _ in range(n):
        est.pn, est.pe, est.pd, est.vn, est.ve, est.vd = s.pn, s.pe, s.pd, s.vn, s.ve, s.vd
        est.qw, est.qx, est.qy, est.qz, est.p, est.q, est.r = s.qw, s.qx, s.qy, s.qz, s.p, s.q, s.r
        t0 = clock()
        cmd = update(DT, est, setpoint)
        total += clock() - t0
        step(DT, cmd, wind)
    return total / n * 1e6


def bench_mixer(n: int) -> float:
    """µs per mixer call with a saturating demand."""
    mix = QuadXMixer(0.02).mix
    t0 = time.perf_counter()
    for _ in range(n):
        mix(0.3, -0.2, 0.8, 0.9)
    return (time.perf_counter() - t0) / n * 1e6


def bench_autopilot_step(n: int) -> float:
    """µs per whole fake step, hovering at 5 m (8 s on the ground, 10 s of takeoff first)."""
    ap = FakeAutopilot(AutopilotConfig(connect="udpin:127.0.0.1:0"))
    try:
        step = ap.step
        for _ in range(2000):  # 8 s on the ground: estimator settled, ready to arm
            step()
        ap.commander.arm(False)
        ap.commander.takeoff(ap.sim.origin.alt_m + 5.0)
        for _ in range(2500):  # 10 s: climbed and holding
            step()
        t0 = time.perf_counter()
        for _ in range(n):
            step()
        return (time.perf_counter() - t0) / n * 1e6
    finally:
        ap.close()


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=100_000)
    n = ap.parse_args().steps
    traj = TrajectorySetpoint(position=(30.0, 10.0, -25.0), yaw=0.5)
    att = AttitudeSetpoint.from_euler(0.05, -0.03, 0.2, 0.5)
    rate = RateSetpoint(0.1, -0.1, 0.05, 0.5)
    print(f"steps per measurement: {n}; {native.status()}")
    print(f"dynamics.step                      : {bench_dynamics(n):7.2f} µs")
    print(f"cascade.update (trajectory, 250 Hz): {bench_cascade(n, traj):7.2f} µs")
    print(f"cascade.update (attitude)          : {bench_cascade(n, att):7.2f} µs")
    print(f"cascade.update (rate)              : {bench_cascade(n, rate):7.2f} µs")
    print(f"mixer.mix                          : {bench_mixer(n):7.2f} µs")
    print(f"FakeAutopilot.step (hovering)      : {bench_autopilot_step(n // 5):7.2f} µs")


if __name__ == "__main__":
    main()
