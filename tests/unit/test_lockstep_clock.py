"""The lockstep clock's scheduling rules (docs/lockstep.md), against a vehicle stand-in that
answers each grant with its marker at once: time advances only while every participant waits,
in grants of at most 50 ms on one grid; a busy participant holds time; a delegating one does
not, until what it awaits is done.

Pure code: the real vehicle and MAVSDK are in tests/e2e/test_lockstep.py."""

from __future__ import annotations

import asyncio

import pytest

from sitl_harness.lockstep import LockstepClock
from sitl_harness.simclock import SimTimeout


class Vehicle:
    """Answers grant k for T ms with marker (k, T), and notes each grant."""

    def __init__(self, clock: LockstepClock) -> None:
        self.clock = clock
        self.grants: list[int] = []

    def send(self, k: int, target_ms: int) -> None:
        self.grants.append(target_ms)
        asyncio.get_running_loop().call_soon(self.clock.on_marker, k, target_ms)


async def _attached() -> tuple[LockstepClock, Vehicle]:
    clock = LockstepClock()
    vehicle = Vehicle(clock)
    await clock.attach(vehicle.send)
    vehicle.grants.clear()
    return clock, vehicle


async def test_time_advances_in_grants_of_at_most_50_ms_on_one_grid():
    clock, vehicle = await _attached()
    await clock.sleep_until(0.12)
    assert clock.now() == pytest.approx(0.12)
    assert vehicle.grants == [50, 100, 120]
    await clock.sleep(0.1)  # from 0.12: to the grid first, then on it
    assert vehicle.grants[3:] == [150, 200, 220]


async def test_a_busy_participant_holds_time_until_it_waits():
    clock, vehicle = await _attached()
    go = asyncio.Event()

    async def busy() -> None:
        await clock.sleep(0.0)  # a participant now
        await go.wait()  # busy with something else (a request, say)
        await clock.sleep(0.05)

    other = asyncio.ensure_future(busy())
    await asyncio.sleep(0)
    sleeper = asyncio.ensure_future(clock.sleep_until(0.2))
    for _ in range(20):
        await asyncio.sleep(0)
    assert vehicle.grants == [] and clock.now() == 0.0, "time moved while a participant worked"
    go.set()
    await asyncio.gather(other, sleeper)
    assert clock.now() == pytest.approx(0.2)


async def test_wait_for_checks_on_the_grid_and_times_out_in_sim_seconds():
    clock, vehicle = await _attached()
    with pytest.raises(SimTimeout, match=r"^landed: not within 0.3 s \(sim\)$"):
        await clock.wait_for(lambda: False, 0.3, "landed")
    assert clock.now() == pytest.approx(0.3)
    assert vehicle.grants == [0, 50, 100, 150, 200, 250, 300]  # the sync, then the polls


async def test_a_delegating_task_gives_time_away_and_holds_it_when_done():
    """The mission task delegates to the flight body; when the body ends, no grant comes
    before the mission task waits again (nothing races the tear-down)."""
    clock, vehicle = await _attached()
    await clock.sleep(0.0)  # the mission task is a participant

    async def body() -> None:
        await clock.sleep_until(0.1)

    sampler_stop = asyncio.Event()

    async def sampler() -> None:
        while not sampler_stop.is_set():
            await clock.sleep(0.05)

    s = asyncio.ensure_future(sampler())
    await clock.delegate(asyncio.ensure_future(body()))
    reached = clock.now()
    n = len(vehicle.grants)
    for _ in range(20):
        await asyncio.sleep(0)
    assert len(vehicle.grants) == n and clock.now() == reached, "a grant raced the tear-down"
    sampler_stop.set()
    s.cancel()
