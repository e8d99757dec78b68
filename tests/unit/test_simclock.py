"""The harness's view of the sim clock: speed from timestamps, sim waits as wall sleeps."""

from __future__ import annotations

import asyncio
import time

import pytest

from sitl_harness.simclock import ClockStalled, SimClockView, SimTimeout


def test_speed_is_estimated_from_timestamps():
    c = SimClockView(sim_speed=1.0)
    assert c.speed == 1.0 and not c.synced
    for i in range(20):
        c.observe(sim_s=i * 0.5, wall_s=100.0 + i * 0.025)  # 0.5 sim s every 25 ms: 20x
    assert c.speed == pytest.approx(20.0)
    assert c.achieved_speed() == pytest.approx(20.0)
    assert c.wall_for(2.0) == pytest.approx(0.1)


def test_a_clock_reset_is_detected():
    c = SimClockView()
    for i in range(10):
        c.observe(100.0 + i, 10.0 + i)
    c.observe(0.5, 21.0)  # the vehicle rebooted: sim time went back
    assert c.synced and len(c._samples) == 1


def test_now_never_runs_far_past_a_stalled_link():
    c = SimClockView(sim_speed=10.0)
    c.observe(5.0, time.monotonic() - 10.0)  # last timestamp 10 s of wall ago
    assert c.now() == pytest.approx(5.5)  # at most 0.5 sim s of extrapolation
    assert c.newest() == 5.0  # the timestamp itself
    assert c.silent_for() == pytest.approx(10.0, abs=0.5)


def test_now_never_goes_back_when_the_vehicle_slows_down():
    c = SimClockView(sim_speed=10.0)
    w = time.monotonic()
    for i in range(20):
        c.observe(i * 0.1, w - 0.2 + i * 0.01)  # 10x until 10 ms ago
    t0 = c.now()  # extrapolated at 10x past the last timestamp (1.9 s)
    assert t0 > 1.9
    c.observe(1.905)  # the vehicle slowed down: its newest timestamp is behind that
    assert c.now() >= t0
    c.observe(0.5)  # a reboot (more than 1 s back) resets the clock
    assert c.now() == pytest.approx(0.5, abs=0.01)


def test_before_the_first_timestamp():
    c = SimClockView(sim_speed=10.0)
    assert c.newest() == 0.0 and c.now() == 0.0 and c.silent_for() == float("inf")


async def _feed(c: SimClockView, speed: float) -> None:
    """Timestamps as a vehicle at ``speed`` would send them, every 10 ms of wall."""
    w0 = time.monotonic()
    while True:
        c.observe((time.monotonic() - w0) * speed)
        await asyncio.sleep(0.01)


async def test_sleep_and_wait_are_in_sim_seconds():
    c = SimClockView(sim_speed=20.0)
    feeder = asyncio.ensure_future(_feed(c, 20.0))
    try:
        await asyncio.sleep(0.05)
        t0 = time.monotonic()
        await c.sleep(2.0)  # 2 sim s at 20x = 100 ms of wall
        assert 0.08 < time.monotonic() - t0 < 0.5
        with pytest.raises(SimTimeout, match=r"never: not within 0\.4 s"):
            await c.wait_for(lambda: False, 0.4, "never")
        flag = time.monotonic() + 0.02
        await c.wait_for(lambda: time.monotonic() > flag, 5.0, "soon")
    finally:
        feeder.cancel()


async def test_a_dead_link_raises_instead_of_hanging():
    c = SimClockView(sim_speed=20.0, stall_wall_s=0.3)
    c.observe(1.0)
    t0 = time.monotonic()
    with pytest.raises(ClockStalled):
        await c.sleep(10.0)
    assert time.monotonic() - t0 < 1.0
    with pytest.raises(ClockStalled):
        await c.wait_for(lambda: False, 100.0, "anything")
