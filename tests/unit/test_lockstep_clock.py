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
    """Answers grant k for T ms with marker (k, T), and notes each grant; ``quiet``: notes
    it and does not answer; ``broken``: the send raises (a destroyed MAVSDK plugin)."""

    def __init__(self, clock: LockstepClock) -> None:
        self.clock = clock
        self.grants: list[int] = []
        self.quiet = self.broken = False

    def send(self, k: int, target_ms: int) -> None:
        if self.broken:
            raise RuntimeError("plugin destroyed")
        self.grants.append(target_ms)
        if not self.quiet:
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


async def test_detach_fails_the_grant_in_flight_and_no_resend_fires_after(monkeypatch):
    """The drone closes while a grant waits for its marker (the vehicle went quiet): the
    waiter learns it at once and the re-send timer does not fire into a destroyed MAVSDK."""
    import sitl_harness.lockstep as lockstep
    from sitl_harness.simclock import ClockStalled

    monkeypatch.setattr(lockstep, "GRANT_RESEND_WALL_S", 0.01)
    clock, vehicle = await _attached()
    vehicle.quiet = True  # it stopped answering
    sleeper = asyncio.ensure_future(clock.sleep_until(0.05))
    await asyncio.sleep(0.03)
    assert len(vehicle.grants) >= 2 and not sleeper.done()  # granted, and re-sent
    clock.detach()
    with pytest.raises(ClockStalled, match="closed"):
        await sleeper
    n = len(vehicle.grants)
    await asyncio.sleep(0.05)
    assert len(vehicle.grants) == n, "a grant was re-sent after detach"
    with pytest.raises(ClockStalled):
        await clock.sleep(0.1)  # and later waits fail at once


async def test_a_resend_that_raises_fails_the_grant_not_the_loop(monkeypatch):
    import sitl_harness.lockstep as lockstep
    from sitl_harness.simclock import ClockStalled

    monkeypatch.setattr(lockstep, "GRANT_RESEND_WALL_S", 0.01)
    clock, vehicle = await _attached()
    vehicle.quiet = True
    sleeper = asyncio.ensure_future(clock.sleep_until(0.05))
    while not vehicle.grants:  # the grant is out, its marker never comes
        await asyncio.sleep(0)
    vehicle.broken = True  # by the time the grant is re-sent
    with pytest.raises(ClockStalled, match="cannot re-send the lockstep grant: plugin destroyed"):
        await asyncio.wait_for(sleeper, 2.0)
