"""The lockstep clock's scheduling rules (docs/lockstep.md), against a vehicle stand-in that
answers each grant with its marker at once: time advances only while every participant waits,
in grants of at most 250 ms on one grid; a busy participant holds time; a delegating one does
not, until what it awaits is done; the grant ahead is one period of the tasks due; ``every``
calls back at each period from the vehicle's ticks, costing no grant.

Pure code: the real vehicle and MAVSDK are in tests/e2e/test_lockstep.py."""

from __future__ import annotations

import asyncio

import pytest

from sitl_harness.lockstep import LockstepClock
from sitl_harness.simclock import SimTimeout


class Vehicle:
    """Answers grant k for T ms with marker (k, T), and notes each grant; ``quiet``: notes
    it and does not answer; ``broken``: the send raises (a destroyed MAVSDK plugin). Once
    asked for a tick period (``tick_period``), it ticks at each multiple of it inside a grant,
    as the fake autopilot does (``fake_autopilot.lockstep``)."""

    def __init__(self, clock: LockstepClock) -> None:
        self.clock = clock
        self.grants: list[int] = []
        self.quiet = self.broken = False
        self.tick_ms = 0
        self.reached_ms = 0

    def tick_period(self, period_ms: int) -> None:
        self.tick_ms = period_ms

    def send(self, k: int, target_ms: int) -> None:
        if self.broken:
            raise RuntimeError("plugin destroyed")
        self.grants.append(target_ms)
        if not self.quiet:
            loop = asyncio.get_running_loop()
            if self.tick_ms:
                t = (self.reached_ms // self.tick_ms + 1) * self.tick_ms
                for t_ms in range(t, target_ms, self.tick_ms):
                    loop.call_soon(self.clock.on_tick, t_ms)
            self.reached_ms = max(self.reached_ms, target_ms)
            loop.call_soon(self.clock.on_marker, k, target_ms)


async def _attached(pipeline: bool = False, ticks: bool = False) -> tuple[LockstepClock, Vehicle]:
    """The grid rules, one grant at a time (the pipeline's grant ahead: at the end)."""
    clock = LockstepClock(pipeline=pipeline)
    vehicle = Vehicle(clock)
    await clock.attach(vehicle.send, send_tick_period=vehicle.tick_period if ticks else None)
    vehicle.grants.clear()
    return clock, vehicle


async def test_time_advances_in_grants_of_at_most_250_ms_on_one_grid():
    clock, vehicle = await _attached()
    await clock.sleep_until(0.62)
    assert clock.now() == pytest.approx(0.62)
    assert vehicle.grants == [250, 500, 620]
    await clock.sleep(0.5)  # from 0.62: to the grid first, then on it
    assert vehicle.grants[3:] == [750, 1000, 1120]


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
    with pytest.raises(SimTimeout, match=r"^landed: not within 0.6 s \(sim\)$"):
        await clock.wait_for(lambda: False, 0.6, "landed")
    assert clock.now() == pytest.approx(0.6)
    assert vehicle.grants == [0, 250, 500, 600]  # the sync, then the polls, then the deadline
    checked: list[float] = []

    def check() -> bool:
        checked.append(clock.now())
        return clock.now() >= 0.7

    await clock.wait_for(check, 1.0, "at 0.7 s", poll_s=0.05)  # a finer poll, on its grid
    assert checked == pytest.approx([0.6, 0.65, 0.7])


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


async def _attached_manually() -> tuple[LockstepClock, ManualVehicle]:
    """A pipelined clock attached to a vehicle that answers when told; its grants noted
    from the first after the attach's."""
    clock = LockstepClock(pipeline=True)
    vehicle = ManualVehicle(clock)
    attach = asyncio.ensure_future(clock.attach(vehicle.send))
    await _settle()
    vehicle.answer()
    await attach
    vehicle.grants.clear()
    return clock, vehicle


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

    async def periodic() -> None:  # a control loop at 20 Hz (the default period)
        for t in (0.05, 0.1, 0.15):
            await clock.sleep_until(t)

    task = asyncio.ensure_future(periodic())
    await _settle()
    assert vehicle.grants == [50, 100], "no grant ahead of the one awaited"
    assert vehicle.answer() is True and clock.granted_ahead
    await _settle()
    assert clock.now() == pytest.approx(0.05)
    assert vehicle.grants == [50, 100, 150]  # the next one ahead: the loop's next period
    assert vehicle.answer() is True
    await _settle()
    assert vehicle.answer() is True
    await task
    assert clock.now() == pytest.approx(0.15)


async def test_without_the_pipeline_one_grant_is_out_at_a_time_and_nothing_holds():
    clock = LockstepClock(pipeline=False)
    vehicle = ManualVehicle(clock)
    attach = asyncio.ensure_future(clock.attach(vehicle.send))
    await _settle()
    assert vehicle.answer() is False
    await attach
    vehicle.grants.clear()
    sleeper = asyncio.ensure_future(clock.sleep_until(0.62))
    await _settle()
    assert vehicle.grants == [250]
    assert vehicle.answer() is False
    await _settle()
    assert vehicle.grants == [250, 500]
    vehicle.answer()
    await _settle()
    vehicle.answer()
    await sleeper
    assert vehicle.grants == [250, 500, 620]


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
    clock, vehicle = await _attached_manually()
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


@pytest.mark.parametrize(
    ("then", "ahead_ms"), [(None, 100), (0.07, 70), (0.3, 250)], ids=["20Hz", "50Hz", "long"]
)
async def test_the_grant_ahead_ends_at_the_next_wake_up_the_tasks_expect(then, ahead_ms):
    """When the tasks due at the end of the grant out expect to wake next at ``then`` (by
    default the next multiple of 50 ms: a 20 Hz control loop), the vehicle is granted up to
    it, at most 250 ms on the grid, so the loop's next wake-up is not overrun."""
    clock, vehicle = await _attached_manually()
    sleeper = asyncio.ensure_future(clock.sleep_until(0.05, then))
    await _settle()
    assert vehicle.grants == [50, ahead_ms]
    vehicle.answer()
    await sleeper


async def test_the_grant_ahead_of_a_wait_is_its_poll():
    clock, vehicle = await _attached_manually()
    waiter = asyncio.ensure_future(clock.wait_for(lambda: clock.now() >= 9, 0.6, "never"))
    await _settle()
    assert vehicle.grants == [250, 500], "a wait's grant ahead is one poll"
    vehicle.answer()
    await _settle()
    assert vehicle.grants == [250, 500, 600], "the wait's deadline was overrun"
    vehicle.answer()
    await _settle()
    vehicle.answer()
    with pytest.raises(SimTimeout):
        await waiter
    assert clock.now() == pytest.approx(0.6)


async def test_every_calls_back_at_each_period_from_the_ticks_without_a_grant():
    """A 250 ms grant with the vehicle's ticks: the observer runs at each 50 ms, with the time
    it was reached, and the grants are those of the sleeper alone."""
    clock, vehicle = await _attached(ticks=True)
    seen: list[float] = []
    observer = asyncio.ensure_future(clock.every(0.05, lambda: seen.append(clock.now())))
    await _settle()
    assert vehicle.tick_ms == 50
    await clock.sleep_until(0.62)
    assert vehicle.grants == [250, 500, 620]
    assert seen == pytest.approx([0.05 * i for i in range(1, 13)])
    observer.cancel()
    with pytest.raises(asyncio.CancelledError):
        await observer
    await clock.sleep(0.1)
    assert len(seen) == 12, "a cancelled observer was called"


async def test_every_after_runs_once_the_next_grant_is_out_with_what_fn_took():
    """``after`` (the sampler's writing) runs when the next grant has been sent, not in the
    marker's drain: the rows taken since, each at its own time; and once more at the end."""
    clock, vehicle = await _attached(ticks=True)
    taken: list[float] = []
    writes: list[tuple[list[float], int]] = []

    def write() -> None:
        writes.append((list(taken), len(vehicle.grants)))
        taken.clear()

    observer = asyncio.ensure_future(clock.every(0.05, lambda: taken.append(clock.now()), write))
    await _settle()
    await clock.sleep_until(0.62)
    assert vehicle.grants == [250, 500, 620]
    rows = [0.05 * i for i in range(1, 6)], [0.05 * i for i in range(6, 11)]  # markers too
    assert [w[0] for w in writes] == [pytest.approx(r) for r in rows]
    assert [w[1] for w in writes] == [2, 3], "a write before the next grant was out"
    observer.cancel()
    with pytest.raises(asyncio.CancelledError):
        await observer
    assert writes[-1][0] == pytest.approx([0.55, 0.6]), "rows left unwritten at the end"


async def test_every_raises_what_its_after_raised():
    clock, _ = await _attached(ticks=True)

    def fail() -> None:
        raise OSError("records: disk full")

    observer = asyncio.ensure_future(clock.every(0.05, lambda: None, fail))
    await _settle()
    await clock.sleep_until(0.62)
    assert observer.done()
    with pytest.raises(OSError, match="disk full"):
        observer.result()


async def test_every_without_ticks_sees_the_markers_only():
    clock, _ = await _attached(ticks=False)
    seen: list[float] = []
    observer = asyncio.ensure_future(clock.every(0.05, lambda: seen.append(clock.now())))
    await _settle()
    await clock.sleep_until(0.62)
    assert seen == pytest.approx([0.25, 0.5, 0.62])
    observer.cancel()


async def test_every_raises_what_its_callback_raised_and_time_goes_on():
    clock, _ = await _attached(ticks=True)

    def fail() -> None:
        if clock.now() > 0.12:
            raise RuntimeError("records: disk full")

    observer = asyncio.ensure_future(clock.every(0.05, fail))
    await _settle()
    await clock.sleep_until(0.3)
    assert observer.done()
    with pytest.raises(RuntimeError, match="disk full"):
        observer.result()
    assert clock.now() == pytest.approx(0.3)
    observer2 = asyncio.ensure_future(clock.every(0.05, lambda: None))  # one at a time: free again
    await _settle()
    assert not observer2.done()
    observer2.cancel()
