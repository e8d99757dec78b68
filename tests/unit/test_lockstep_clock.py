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


async def _attached(pipeline: bool = False) -> tuple[LockstepClock, Vehicle]:
    """The grid rules, one grant at a time (the pipeline's grant ahead: at the end)."""
    clock = LockstepClock(pipeline=pipeline)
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


@pytest.mark.parametrize("pipeline", [False, True])
async def test_detach_fails_the_grant_in_flight_and_no_resend_fires_after(monkeypatch, pipeline):
    """The drone closes while a grant waits for its marker (the vehicle went quiet): the
    waiter learns it at once and no re-send timer fires into a destroyed MAVSDK (with the
    pipeline, that of the grant ahead neither, which nobody awaits)."""
    import sitl_harness.lockstep as lockstep
    from sitl_harness.simclock import ClockStalled

    monkeypatch.setattr(lockstep, "GRANT_RESEND_WALL_S", 0.01)
    clock, vehicle = await _attached(pipeline)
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


class ManualVehicle(Vehicle):
    """Notes each grant and answers only when told to (``answer``): the test sees what the
    clock has sent before any marker comes back."""

    def __init__(self, clock: LockstepClock) -> None:
        super().__init__(clock)
        self.out: list[tuple[int, int]] = []

    def send(self, k: int, target_ms: int) -> None:
        self.grants.append(target_ms)
        self.out.append((k, target_ms))

    def answer(self) -> bool:
        k, target_ms = self.out.pop(0)
        return self.clock.on_marker(k, target_ms)


async def _settle() -> None:
    for _ in range(10):
        await asyncio.sleep(0)


async def test_the_pipeline_keeps_one_grant_ahead_of_the_marker_awaited():
    """The vehicle gets the next period before the marker of this one is in, so it flies
    while the harness handles a marker; its marker holds the inbox (the tasks woken then
    see the vehicle as it was at the marker), an earlier one does not."""
    clock = LockstepClock(pipeline=True)
    vehicle = ManualVehicle(clock)
    attach = asyncio.ensure_future(clock.attach(vehicle.send))
    await _settle()
    assert vehicle.answer() is True  # the first grant (0 ms), answered: it holds
    await attach
    vehicle.grants.clear()
    sleeper = asyncio.ensure_future(clock.sleep_until(0.12))
    await _settle()
    assert vehicle.grants == [50, 100], "no grant ahead of the one awaited"
    assert vehicle.answer() is True and clock.granted_ahead
    await _settle()
    assert clock.now() == pytest.approx(0.05)
    assert vehicle.grants == [50, 100, 120]  # the next one ahead, to the earliest wake-up
    assert vehicle.answer() is True
    await _settle()
    assert vehicle.answer() is True
    await sleeper
    assert clock.now() == pytest.approx(0.12)


async def test_without_the_pipeline_one_grant_is_out_at_a_time_and_nothing_holds():
    clock = LockstepClock(pipeline=False)
    vehicle = ManualVehicle(clock)
    attach = asyncio.ensure_future(clock.attach(vehicle.send))
    await _settle()
    assert vehicle.answer() is False
    await attach
    vehicle.grants.clear()
    sleeper = asyncio.ensure_future(clock.sleep_until(0.12))
    await _settle()
    assert vehicle.grants == [50]
    assert vehicle.answer() is False
    await _settle()
    assert vehicle.grants == [50, 100]
    vehicle.answer()
    await _settle()
    vehicle.answer()
    await sleeper
    assert vehicle.grants == [50, 100, 120]


async def test_wait_for_in_the_pipeline_makes_no_grant_of_no_time():
    """The inbox holds what follows a marker, so a wait's first check reads the vehicle as it
    was then, whatever the threads' timing: the no-time grant is not needed (and behind a
    grant ahead it could not be one)."""
    clock = LockstepClock(pipeline=True)
    vehicle = Vehicle(clock)
    await clock.attach(vehicle.send)
    vehicle.grants.clear()
    await clock.wait_for(lambda: True, 1.0, "anything")
    assert vehicle.grants == []


async def test_the_grant_ahead_is_not_re_sent_while_the_tasks_are_busy(monkeypatch):
    """While the tasks woken at a marker are busy (a request, a stall), the grant ahead's
    marker may be in and held: a re-send would only make the vehicle repeat it at a time the
    wall clock picks. It is re-sent once its marker is awaited and still does not come."""
    import sitl_harness.lockstep as lockstep

    monkeypatch.setattr(lockstep, "GRANT_RESEND_WALL_S", 0.01)
    clock = LockstepClock(pipeline=True)
    vehicle = ManualVehicle(clock)
    attach = asyncio.ensure_future(clock.attach(vehicle.send))
    await _settle()
    vehicle.answer()
    await attach
    vehicle.grants.clear()
    go = asyncio.Event()

    async def task() -> None:
        await clock.sleep_until(0.05)
        await go.wait()  # busy, holding time
        await clock.sleep_until(0.1)

    t = asyncio.ensure_future(task())
    await _settle()
    assert vehicle.grants == [50, 100]
    vehicle.answer()  # 50: the task wakes and stays busy
    await asyncio.sleep(0.05)
    assert vehicle.grants == [50, 100], "the grant ahead was re-sent while the task was busy"
    go.set()  # it waits again: the marker of 100 is awaited, and it does not come
    await asyncio.sleep(0.05)
    assert vehicle.grants.count(100) >= 2
    t.cancel()
