"""The harness's view of the vehicle's sim clock.

The autopilot owns the clock; the harness reads it from MAVLink timestamps (ATTITUDE
``time_boot_ms``, in sim time on the fake autopilot and real time on PX4 or a real vehicle),
estimates the speed factor from how fast they advance against the wall clock, and converts
sim-second waits into wall-clock sleeps. So every rate and timeout in a mission means sim
seconds at any speed.
"""

from __future__ import annotations

import asyncio
import math
import time
from collections import deque
from collections.abc import Awaitable, Callable, Coroutine
from dataclasses import dataclass, field
from typing import Any, TypeVar

T = TypeVar("T")

EPS_S = 1e-6  # a time this close to a wake-up or a grid point has reached it (grants: whole ms)


def grid_after(t: float, step: float) -> float:
    """The first multiple of ``step`` after ``t``: the clocks' grants, polls and periodic calls
    (and the vehicle's ticks) on one grid."""
    return (math.floor((t + EPS_S) / step) + 1) * step


class SimTimeout(TimeoutError):
    """A wait ran past its sim-time budget."""


class ClockStalled(SimTimeout):
    """No timestamp arrived for ``stall_wall_s`` of wall time: the vehicle or link is gone."""


@dataclass
class SimClockView:
    sim_speed: float = 1.0  # the vehicle's pace as far as known: a hint until measured
    stall_wall_s: float = 3.0  # MAVSDK's own heartbeat timeout
    _samples: deque[tuple[float, float]] = field(default_factory=lambda: deque(maxlen=64))
    _first: tuple[float, float] | None = None
    _floor: float = 0.0  # the latest time now() returned: it never goes back

    def observe(self, sim_s: float, wall_s: float | None = None) -> None:
        """Feed one timestamp (sim seconds) as it arrives."""
        wall = time.monotonic() if wall_s is None else wall_s
        if self._samples and sim_s < self._samples[-1][1] - 1.0:
            self._samples.clear()  # the vehicle rebooted its clock
            self._first = None
            self._floor = 0.0
        self._samples.append((wall, sim_s))
        if self._first is None:
            self._first = (wall, sim_s)

    @property
    def synced(self) -> bool:
        return bool(self._samples)

    @property
    def speed(self) -> float:
        """Recent speed factor (sim s per wall s), from the last ~64 timestamps."""
        if len(self._samples) >= 8:
            (w0, s0), (w1, s1) = self._samples[0], self._samples[-1]
            if w1 - w0 > 0.05 and s1 > s0:
                return (s1 - s0) / (w1 - w0)
        return self.sim_speed

    def achieved_speed(self) -> float:
        """Speed factor averaged since the first timestamp."""
        if self._first is None or not self._samples:
            return float("nan")
        (w0, s0), (w1, s1) = self._first, self._samples[-1]
        return (s1 - s0) / (w1 - w0) if w1 > w0 else float("nan")

    def now(self) -> float:
        """Current sim time, extrapolated from the last timestamp; never earlier than a time
        it returned before (when the vehicle runs slower than the estimated speed, the next
        timestamp can be behind the extrapolation: time then stands until it catches up)."""
        if not self._samples:
            return 0.0
        wall, sim = self._samples[-1]
        # Extrapolate at most 0.5 s of sim past the last sample (a stalled link stalls time).
        t = sim + min((time.monotonic() - wall) * self.speed, 0.5)
        if t < self._floor:
            return self._floor
        self._floor = t
        return t

    def wall_for(self, sim_seconds: float) -> float:
        return max(0.0, sim_seconds) / max(self.speed, 1e-3)

    def join(self, task: asyncio.Task) -> None:
        """Lockstep's participant registration; time here runs on its own."""

    def heard(self) -> None:
        """Lockstep's liveness note; here the timestamps themselves say it."""

    async def sync(self) -> None:
        """Lockstep's no-time grant; here messages arrive as they come."""

    async def shielded(self, coro: Coroutine[Any, Any, T]) -> T:
        return await asyncio.shield(coro)

    async def delegate(self, aw: Awaitable[T]) -> T:
        """Lockstep hands time to other tasks meanwhile; here time runs anyway."""
        return await aw

    async def while_waiting(self, aw: Awaitable[T]) -> T:
        """Lockstep lets time flow during such a wait; here it flows anyway."""
        return await aw

    async def sleep(self, sim_seconds: float, then: float | None = None) -> None:
        await self.sleep_until(self.now() + sim_seconds)

    async def every(
        self, period_s: float, fn: Callable[[], None], after: Callable[[], None] | None = None
    ) -> None:
        """Call ``fn()`` at each multiple of ``period_s`` of sim time, then ``after()`` if given
        (no grant to wait for here), until cancelled (or a callback raises)."""
        t_next = grid_after(self.now(), period_s)
        while True:
            await self.sleep_until(t_next)
            fn()
            if after is not None:
                after()
            t_next += period_s

    def newest(self) -> float:
        """The newest timestamp itself (sim s; 0 before the first), not extrapolated."""
        return self._samples[-1][1] if self._samples else 0.0

    def silent_for(self) -> float:
        """Wall seconds since the last timestamp arrived (inf before the first)."""
        return time.monotonic() - self._samples[-1][0] if self._samples else float("inf")

    def _check_stall(self) -> None:
        if self._samples and time.monotonic() - self._samples[-1][0] > self.stall_wall_s:
            raise ClockStalled(f"no timestamp from the vehicle for {self.stall_wall_s:g} s (wall)")

    async def sleep_until(self, sim_t: float, then: float | None = None) -> None:
        """Sleep to sim time ``sim_t`` (``then``: lockstep's hint, unused here)."""
        while True:
            left = sim_t - self.now()
            if left <= 0:
                return
            self._check_stall()
            await asyncio.sleep(min(self.wall_for(left), 0.2))

    async def wait_for(
        self, predicate: Callable[[], bool], timeout_s: float, what: str, poll_s: float = 0.05
    ) -> None:
        """Wait until ``predicate()`` holds, at most ``timeout_s`` sim seconds."""
        deadline = self.now() + timeout_s
        wall_deadline = time.monotonic() + self.wall_for(timeout_s) * 3 + 5.0
        while not predicate():
            self._check_stall()
            if self.now() >= deadline or time.monotonic() > wall_deadline:
                raise SimTimeout(f"{what}: not within {timeout_s:g} s (sim)")
            await asyncio.sleep(max(0.002, min(self.wall_for(poll_s), 0.1)))
