"""The harness as the clock master of a lockstep vehicle (the grant protocol: docs/lockstep.md).

Sim time advances only when every task that uses the clock (a *participant*: the mission, the
sampler, fault timers) is waiting on it. Then the clock grants the vehicle the time up to the
earliest wake-up (``NAMED_VALUE_INT "LOCKSTEP"`` with the target in ``time_boot_ms``), waits for
the vehicle's step-done marker, lets the telemetry sent before the marker reach the stream
callbacks, and wakes the tasks that are due. A task busy with anything else (a MAVSDK request,
sending a setpoint, its own computation) holds time still, so the setpoint for step k is always
applied at step k and a stall of Python, MAVSDK or the machine stops time instead of bending it.

The interface is ``simclock.SimClockView``'s, so the runner is the same for both clocks.
"""

from __future__ import annotations

import asyncio
import math
import time
from collections import deque
from collections.abc import Awaitable, Callable, Coroutine
from typing import Any, TypeVar

from .simclock import ClockStalled, SimTimeout

T = TypeVar("T")

EPS_S = 1e-6  # a wake-up this close to the time reached is due (grants are whole ms)
GRANT_RESEND_WALL_S = 1.0  # no marker after this long: send the same grant again (idempotent)
MAX_GRANT_S = 0.05  # the longest grant: what arrives during one is stamped with its start
IDLE_GRANT_S = 0.05  # the grant when only tasks waiting on a request (no wake-up time) wait
REQUEST_FLOW_SPEED = 10.0  # the pace of sim time while a request waits on a faulty link


def grid_after(t: float, step: float) -> float:
    """The first multiple of ``step`` after ``t``: grants and polls on one grid, so the
    sampler, the waits and the tracking loop share their grants."""
    return (math.floor((t + EPS_S) / step) + 1) * step


class LockstepClock:
    """Sim time granted step by step; ``max_speed`` caps it (``math.inf``: as fast as the two
    processes compute)."""

    def __init__(self, max_speed: float = math.inf, stall_wall_s: float = 3.0) -> None:
        self._max_speed = max_speed
        self._pace: tuple[float, float] | None = None  # (wall, sim) the cap counts from
        self.stall_wall_s = stall_wall_s  # no marker or heartbeat this long: the vehicle is gone
        self._send: Callable[[int, int], None] | None = None
        self._t = 0.0
        self._k = 0
        self._synced = False
        self._participants: set[asyncio.Task] = set()
        self._sleepers: dict[asyncio.Task, tuple[float, asyncio.Future]] = {}
        self._open_ended: set[asyncio.Task] = set()  # waiting on something that needs time
        self._delegating: set[asyncio.Task] = set()  # waiting on another participant
        self._driver: asyncio.Task | None = None
        self._marker: tuple[int, asyncio.Future] | None = None
        self._granting = asyncio.Lock()
        self._failure: BaseException | None = None
        self._heard_wall = time.monotonic()
        self._first: tuple[float, float] | None = None  # (wall, sim) of the first marker
        self._recent: deque[tuple[float, float]] = deque(maxlen=64)

    @property
    def max_speed(self) -> float:
        """At most this many sim seconds per wall second (``math.inf``: no cap)."""
        return self._max_speed

    @max_speed.setter
    def max_speed(self, value: float) -> None:
        self._max_speed = value
        self._pace = None  # the new cap counts from the next grant

    # -- the link ------------------------------------------------------------------------------
    async def attach(self, send_grant: Callable[[int, int], None]) -> None:
        """Start granting through ``send_grant(k, target_ms)`` (it only queues the message):
        a grant of the time already reached answers with the vehicle's clock (and proves it
        is in lockstep). The marker must reach ``on_marker`` after every message the vehicle
        sent before it (``inbox.Inbox``)."""
        self._send = send_grant
        await self._grant(0.0)
        self._synced = True

    def detach(self) -> None:
        """The link is going away (the drone closes): no more grants, no re-send timer left to
        fire on a destroyed MAVSDK; a wait from now on fails at once (``ClockStalled``)."""
        self._send = None
        if self._failure is None:
            self._failure = ClockStalled("the drone was closed")
        for _, fut in list(self._sleepers.values()):
            if not fut.done():
                fut.set_exception(self._failure)
        self._sleepers.clear()
        if self._marker is not None and not self._marker[1].done():
            self._marker[1].set_exception(self._failure)  # its grant's re-send timer stops

    def on_marker(self, k: int, t_ms: int) -> None:
        """The vehicle's step-done marker for grant ``k`` (from the MAVLink stream)."""
        self.heard()
        if self._marker is not None and self._marker[0] == k and not self._marker[1].done():
            self._marker[1].set_result(t_ms * 1e-3)

    def heard(self) -> None:
        """Anything arrived from the vehicle (its heartbeats arrive while time stands). One
        attribute store: safe from MAVSDK's thread too (``Inbox.on_deferred``)."""
        self._heard_wall = time.monotonic()

    def observe(self, sim_s: float, wall_s: float | None = None) -> None:
        """Vehicle timestamps do not drive this clock (the markers do)."""

    # -- SimClockView's interface ----------------------------------------------------------------
    @property
    def synced(self) -> bool:
        return self._synced

    def now(self) -> float:
        """The sim time the vehicle has reached (it stands while any participant is busy)."""
        return self._t

    def newest(self) -> float:
        return self._t

    def silent_for(self) -> float:
        return time.monotonic() - self._heard_wall

    @property
    def speed(self) -> float:
        """Recent achieved speed factor (sim s per wall s over the last ~64 grants)."""
        if len(self._recent) >= 2:
            (w0, s0), (w1, s1) = self._recent[0], self._recent[-1]
            if w1 > w0:
                return (s1 - s0) / (w1 - w0)
        return math.nan

    def achieved_speed(self) -> float:
        if self._first is None or not self._recent:
            return math.nan
        (w0, s0), (w1, s1) = self._first, self._recent[-1]
        return (s1 - s0) / (w1 - w0) if w1 > w0 else math.nan

    def wall_for(self, sim_seconds: float) -> float:
        """Wall time a sim interval takes at most, for polling loops that wait on MAVSDK."""
        return max(0.0, sim_seconds) / self._max_speed if math.isfinite(self._max_speed) else 0.0

    def join(self, task: asyncio.Task) -> None:
        """Make ``task`` a participant now (before it first runs): time stands until it waits."""
        if task not in self._participants:
            self._participants.add(task)
            task.add_done_callback(self._left)

    async def sleep(self, sim_seconds: float) -> None:
        await self.sleep_until(self._t + sim_seconds)

    async def sleep_until(self, sim_t: float) -> None:
        self._raise_failure()
        task = asyncio.current_task()
        assert task is not None
        self.join(task)
        if sim_t <= self._t + EPS_S:
            await asyncio.sleep(0)
            return
        fut = asyncio.get_running_loop().create_future()
        self._sleepers[task] = (sim_t, fut)
        self._kick()
        try:
            await fut
        finally:
            self._sleepers.pop(task, None)

    async def wait_for(
        self, predicate: Callable[[], bool], timeout_s: float, what: str, poll_s: float = 0.05
    ) -> None:
        """Wait until ``predicate()`` holds, at most ``timeout_s`` sim seconds, checking it
        every ``poll_s`` of sim time (on the grid of its multiples). The first check comes
        after a ``sync``: what the vehicle sent in answer to the caller's last request (a
        mode change's heartbeat) is then in the cache whatever the threads' timing."""
        await self.sync()
        deadline = self._t + timeout_s
        while not predicate():
            if self._t >= deadline - EPS_S:
                raise SimTimeout(f"{what}: not within {timeout_s:g} s (sim)")
            await self.sleep_until(min(deadline, grid_after(self._t, poll_s)))

    async def sync(self) -> None:
        """A grant of no time: when it returns, every message the vehicle sent before its
        marker has reached the stream callbacks."""
        self._raise_failure()
        if self._send is not None:
            await self._grant(self._t)

    async def while_waiting(self, aw: Awaitable[T]) -> T:
        """Await ``aw`` (a request the link may delay) with time flowing meanwhile."""
        return await self._away(self._open_ended, aw)

    async def delegate(self, aw: Awaitable[T]) -> T:
        """Await ``aw`` (other participants doing the work) without holding time; when it is
        done the caller holds time again until it waits or ends, so what it does next (tear
        down, cancel the sampler) happens before any further grant."""
        return await self._away(self._delegating, aw)

    async def _away(self, group: set[asyncio.Task], aw: Awaitable[T]) -> T:
        """The calling participant counts as waiting (in ``group``) while it awaits ``aw``."""
        task = asyncio.current_task()
        assert task is not None
        self.join(task)
        group.add(task)
        self._kick()
        try:
            return await aw
        finally:
            group.discard(task)

    async def shielded(self, coro: Coroutine[Any, Any, T]) -> T:
        """``asyncio.shield(coro)`` for a participant: the shielded task takes its place, so a
        cancelled mission's make-safe path still gets time."""
        inner = asyncio.get_running_loop().create_task(coro)
        self.join(inner)
        return await self.delegate(asyncio.shield(inner))

    # -- the scheduler -----------------------------------------------------------------------------
    def _left(self, task: asyncio.Task) -> None:
        self._participants.discard(task)
        self._kick()

    def _all_waiting(self) -> bool:
        busy = self._participants - self._sleepers.keys() - self._open_ended - self._delegating
        return not busy and bool(self._sleepers or self._open_ended)

    def _kick(self) -> None:
        if self._driver is None and self._send is not None and self._all_waiting():
            self._driver = asyncio.get_running_loop().create_task(self._drive())

    async def _drive(self) -> None:
        try:
            while self._all_waiting():
                wakes = [w for w, _ in self._sleepers.values()]
                limit = grid_after(self._t, MAX_GRANT_S)
                target = min(min(wakes), limit) if wakes else grid_after(self._t, IDLE_GRANT_S)
                t0 = self._t
                await self._grant(target)
                due = [(tk, f) for tk, (w, f) in self._sleepers.items() if w <= self._t + EPS_S]
                for task, fut in due:
                    del self._sleepers[task]
                    if not fut.done():
                        fut.set_result(None)
                if due:
                    break  # the woken tasks run; the last to wait again kicks the next grant
                if self._open_ended:
                    # A request waits on a link that delays or drops: time flows at most
                    # REQUEST_FLOW_SPEED x real time, or MAVSDK's wall-clock retries would
                    # let whole stages of sim time pass before one ACK gets through.
                    await asyncio.sleep((self._t - t0) / REQUEST_FLOW_SPEED)
        except BaseException as e:  # the vehicle is gone: every waiter learns it
            self._failure = e if isinstance(e, SimTimeout) else ClockStalled(str(e))
            for _, fut in list(self._sleepers.values()):
                if not fut.done():
                    fut.set_exception(self._failure)
            self._sleepers.clear()
        finally:
            self._driver = None

    async def _grant(self, target_s: float) -> None:
        """Grant up to ``target_s`` (whole ms, rounded up) and wait for the marker; one grant
        is in flight at a time."""
        async with self._granting:
            await self._grant_now(target_s)

    async def _grant_now(self, target_s: float) -> None:
        send = self._send
        assert send is not None
        target_ms = max(0, math.ceil((target_s - EPS_S) * 1000.0))
        await self._throttle(target_ms * 1e-3)
        self._k += 1
        k = self._k
        loop = asyncio.get_running_loop()
        fut = loop.create_future()
        self._marker = (k, fut)
        sent = time.monotonic()
        resend: list[asyncio.TimerHandle] = []

        def no_marker() -> None:  # GRANT_RESEND_WALL_S without the marker: re-send or fail
            if fut.done():
                return
            if self.silent_for() > self.stall_wall_s:
                fut.set_exception(
                    ClockStalled(
                        f"no timestamp from the vehicle for {time.monotonic() - sent:.0f} s "
                        "(wall): the lockstep marker did not come"
                    )
                )
                return
            try:
                send(k, target_ms)
            except Exception as e:  # a timer callback must not raise: the grant fails
                fut.set_exception(ClockStalled(f"cannot re-send the lockstep grant: {e}"))
                return
            resend[0] = loop.call_later(GRANT_RESEND_WALL_S, no_marker)

        send(k, target_ms)
        resend.append(loop.call_later(GRANT_RESEND_WALL_S, no_marker))
        try:
            t = await fut
        finally:
            resend[0].cancel()
        self._t = max(self._t, t)
        wall = time.monotonic()
        if self._first is None:
            self._first = (wall, self._t)
        self._recent.append((wall, self._t))

    async def _throttle(self, target_s: float) -> None:
        """At most ``max_speed`` x real time (sleeping between grants does not change a flight)."""
        if not math.isfinite(self._max_speed):
            return
        if self._pace is None:
            self._pace = (time.monotonic(), self._t)
        w0, s0 = self._pace
        early = w0 + (target_s - s0) / self._max_speed - time.monotonic()
        if early > 0:
            await asyncio.sleep(early)

    def _raise_failure(self) -> None:
        if self._failure is not None:
            raise self._failure
