"""The harness as the clock master of a lockstep vehicle (the grant protocol: docs/lockstep.md).

Sim time advances only when every task that uses the clock (a *participant*: the mission,
fault timers) is waiting on it. Then the clock grants the vehicle the time up to the earliest
wake-up, at most ``MAX_GRANT_S`` (``NAMED_VALUE_INT "LOCKSTEP"`` with the target in
``time_boot_ms``), waits for the vehicle's step-done marker, lets the telemetry sent before the
marker reach the stream callbacks, and wakes the tasks that are due. The vehicle's ticks inside
a grant drive ``every`` (the sampler's rows), which takes no part. A task busy with anything
else (a MAVSDK request, sending a setpoint, its own computation) holds time still, so a stall of
Python, MAVSDK or the machine stops time instead of bending it.

With ``pipeline`` (the default) one grant is kept ahead: when the tasks wait, the vehicle has
already been granted the next period, which it flies while the harness takes in the last
marker and the tasks compute; a setpoint computed from the state at t applies from t plus one
period. What the vehicle sends after a marker is held in the inbox until the tasks woken at
it wait again, so they see the vehicle as it was at the marker. Without it, one grant is out at
a time: the setpoint computed at t applies from t, and the two processes take turns.

The interface is ``simclock.SimClockView``'s, so the runner is the same for both clocks.
"""

from __future__ import annotations

import asyncio
import contextlib
import math
import time
from collections import deque
from collections.abc import Awaitable, Callable, Coroutine
from typing import Any, TypeVar

from .simclock import EPS_S, ClockStalled, SimTimeout, grid_after

T = TypeVar("T")

GRANT_RESEND_WALL_S = 1.0  # no marker after this long: send the same grant again (idempotent)
MAX_GRANT_S = 0.25  # the longest grant (at a speed cap, sim time comes in bursts this long)
WAIT_POLL_S = 0.25  # how often a wait checks its condition: it ends up to this much later
ACT_PERIOD_S = 0.05  # a sleeper's next wake-up is expected on this grid, unless it says
IDLE_GRANT_S = 0.05  # the grant when a task waits on a request (no wake-up time)
REQUEST_FLOW_SPEED = 10.0  # the pace of sim time while a request waits on a faulty link


class _Grant:
    """One grant out: its number, its end (ms), the future its marker resolves, and the
    timer that re-sends it after ``GRANT_RESEND_WALL_S`` of wall time without the marker."""

    def __init__(self, k: int, target_ms: int, fut: asyncio.Future) -> None:
        self.k, self.target_ms, self.fut = k, target_ms, fut
        self.target_s = target_ms * 1e-3
        self._timer: asyncio.TimerHandle | None = None

    def watch(self, clock: LockstepClock, send: Callable[[int, int], None]) -> None:
        sent = time.monotonic()
        loop = self.fut.get_loop()

        def no_marker() -> None:  # no marker for GRANT_RESEND_WALL_S: re-send, or fail
            if self.fut.done():
                return
            if self.k > clock.awaited:
                # A grant ahead while the tasks are busy: its marker may well be in, held in
                # the inbox. A re-send would only make the vehicle repeat the marker at a time
                # that depends on the wall clock: look again later.
                self._timer = loop.call_later(GRANT_RESEND_WALL_S, no_marker)
                return
            try:
                exited = clock.vehicle_exit()
            except Exception:  # a timer callback must not raise: not known to have exited
                exited = None
            if exited is not None:  # the vehicle's process is gone: no marker will come
                self.fail(ClockStalled(f"{exited}: the lockstep marker did not come"))
                return
            if clock.silent_for() > clock.stall_wall_s:
                self.fail(
                    ClockStalled(
                        f"no timestamp from the vehicle for {time.monotonic() - sent:.0f} s "
                        "(wall): the lockstep marker did not come"
                    )
                )
                return
            try:
                send(self.k, self.target_ms)
            except Exception as e:  # a timer callback must not raise: the grant fails
                self.fail(ClockStalled(f"cannot re-send the lockstep grant: {e}"))
                return
            self._timer = loop.call_later(GRANT_RESEND_WALL_S, no_marker)

        self._timer = loop.call_later(GRANT_RESEND_WALL_S, no_marker)

    def fail(self, error: BaseException) -> None:
        if not self.fut.done():
            self.fut.set_exception(error)
            self.fut.exception()  # a grant ahead may have nobody awaiting it: not an error
        self.stop()

    def stop(self) -> None:
        if self._timer is not None:
            self._timer.cancel()
            self._timer = None


class _Observer:
    """``every``'s callbacks: its period, the next multiple of it due, ``after`` and whether it
    is owed, and the future that ends ``every`` with what a callback raised."""

    def __init__(
        self,
        period_s: float,
        due_s: float,
        fn: Callable[[], None],
        after: Callable[[], None] | None,
        fut: asyncio.Future,
    ) -> None:
        self.period_s, self.due_s, self.fn, self.after, self.fut = period_s, due_s, fn, after, fut
        self.owed = False  # ``fn`` ran since ``after`` last did

    def fail(self, e: BaseException) -> None:
        if not self.fut.done():
            self.fut.set_exception(e)

    def run_after(self) -> None:
        """``after()``, if ``fn`` ran since it last did."""
        if self.owed and self.after is not None:
            self.owed = False
            self.after()


class LockstepClock:
    """Sim time granted step by step; ``max_speed`` caps it (``math.inf``: as fast as the two
    processes compute)."""

    def __init__(
        self, max_speed: float = math.inf, stall_wall_s: float = 3.0, pipeline: bool = True
    ) -> None:
        self._max_speed = max_speed
        self.pipeline = pipeline
        """One grant ahead: the vehicle flies the next period while the harness handles the
        last one (what the harness sends in answer to time t applies from the next grant on)."""
        self._pace: tuple[float, float] | None = None  # (wall, sim) the cap counts from
        self.stall_wall_s = stall_wall_s  # no marker or heartbeat this long: the vehicle is gone
        self.vehicle_exit: Callable[[], str | None] = lambda: None
        """How the vehicle's process ended, None while it runs (``LaunchedAutopilot.exit_reason``
        for the bundled fake): a grant without a marker fails with it at its first re-send."""
        self._send: Callable[[int, int], None] | None = None
        self._send_ticks: Callable[[int], None] | None = None
        self._observer: _Observer | None = None
        self._release: Callable[[], None] = lambda: None
        self._t = 0.0
        self._k = 0
        self._synced = False
        self._participants: set[asyncio.Task] = set()
        # task -> (wake-up, its future, the wake-up it expects next: the grant ahead's end)
        self._sleepers: dict[asyncio.Task, tuple[float, asyncio.Future, float]] = {}
        self._open_ended: set[asyncio.Task] = set()  # waiting on something that needs time
        self._delegating: set[asyncio.Task] = set()  # waiting on another participant
        self._driver: asyncio.Task | None = None
        self._out: deque[_Grant] = deque()  # grants sent, their markers not yet applied
        self._release_to = 0  # markers of grants before this one do not hold the inbox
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
    async def attach(
        self,
        send_grant: Callable[[int, int], None],
        release: Callable[[], None] | None = None,
        send_tick_period: Callable[[int], None] | None = None,
    ) -> None:
        """Start granting through ``send_grant(k, target_ms)`` (it only queues the message):
        a grant of the time already reached answers with the vehicle's clock (and proves it
        is in lockstep). The marker must reach ``on_marker`` after every message the vehicle
        sent before it (``inbox.Inbox``); with ``pipeline``, what arrives after a marker is
        held until ``release()`` (``Inbox.release``): then the next marker is awaited.
        ``send_tick_period(ms)`` asks the vehicle for a tick (``on_tick``) at each multiple of
        ``ms`` inside a grant, for ``every``; without it ``every`` sees the markers only."""
        self._send = send_grant
        self._send_ticks = send_tick_period
        if release is not None:
            self._release = release
        await self._grant(0.0)
        self._synced = True

    def detach(self) -> None:
        """The link is going away (the drone closes): no more grants, no re-send timer left to
        fire on a destroyed MAVSDK; a wait from now on fails at once (``ClockStalled``)."""
        self._send = None
        self._fail_all(self._failure or ClockStalled("the drone was closed"))

    def _fail_all(self, error: BaseException) -> None:
        """From now on every wait fails with ``error``: the sleepers at once, and every grant
        out (the one ahead too), whose re-send timers stop."""
        self._failure = error
        for _, fut, _ in list(self._sleepers.values()):
            if not fut.done():
                fut.set_exception(error)
        self._sleepers.clear()
        for g in self._out:
            g.fail(error)

    def on_marker(self, k: int, t_ms: int) -> bool:
        """The vehicle's step-done marker for grant ``k`` (from the MAVLink stream). Returns
        whether the inbox is to hold what arrived after it (``pipeline``: until the tasks
        due have run and waited again, so they see the vehicle as it was at the marker)."""
        self.heard()
        for g in self._out:
            if g.k == k:
                if not g.fut.done():
                    self._reached(t_ms * 1e-3)
                    g.fut.set_result(t_ms * 1e-3)
                return self.pipeline and k >= self._release_to
        return False  # the marker of a grant re-sent and already answered

    def on_tick(self, t_ms: int) -> None:
        """The vehicle's tick: inside a grant, it reached ``t_ms``, a multiple of the tick
        period, and everything it sent before was sent at or before then."""
        self.heard()
        if self._out:  # a tick outside any grant would be a vehicle's bug: time stands
            self._reached(t_ms * 1e-3)

    def _reached(self, t: float) -> None:
        """Sim time ``t`` reached, in the order the vehicle sent it (inside the inbox's drain,
        no task runs meanwhile): ``every``'s callback runs if a multiple of its period is."""
        if t > self._t:
            self._t = t
        ob = self._observer
        if ob is not None and t + EPS_S >= ob.due_s:
            ob.due_s = grid_after(t, ob.period_s)
            try:
                ob.fn()
                ob.owed = True
            except Exception as e:
                self._observer = None
                ob.fail(e)

    def _after_grant(self) -> None:
        """A grant is out: ``every``'s ``after``, if ``fn`` ran since it last did."""
        ob = self._observer
        if ob is None:
            return
        try:
            ob.run_after()
        except Exception as e:
            self._observer = None
            ob.fail(e)

    @property
    def awaited(self) -> int:
        """The newest grant whose marker is awaited (the inbox is released up to it)."""
        return self._release_to

    @property
    def granted_ahead(self) -> bool:
        """A grant is out whose marker has not been applied (the inbox defers meanwhile)."""
        return any(not g.fut.done() for g in self._out)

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

    async def every(
        self, period_s: float, fn: Callable[[], None], after: Callable[[], None] | None = None
    ) -> None:
        """Call ``fn()`` at each multiple of ``period_s`` (whole ms) of sim time the vehicle
        reaches, from its ticks and markers, with ``now()`` that time and the cache as the
        vehicle was then: one telemetry row per period however long the grants. The caller
        is no participant (it costs no grant). ``after()``, if given, runs once the next grant
        is out after ``fn`` ran, and when ``every`` ends: work that need not hold the vehicle
        back (writing the rows ``fn`` took) is done while it flies. Returns only by raising
        what a callback raised; one at a time."""
        if self._observer is not None:
            raise RuntimeError("the lockstep clock has a periodic observer already")
        period_ms = max(1, round(period_s * 1000.0))
        period = period_ms * 1e-3
        fut = asyncio.get_running_loop().create_future()
        ob = self._observer = _Observer(period, grid_after(self._t, period), fn, after, fut)
        try:
            if self._send_ticks is not None:
                self._send_ticks(period_ms)
            await fut
        finally:
            if self._observer is ob:
                self._observer = None
            with contextlib.suppress(Exception):  # the callers' own errors say what failed
                ob.run_after()  # what fn took is not left unwritten

    async def sleep(self, sim_seconds: float, then: float | None = None) -> None:
        await self.sleep_until(self._t + sim_seconds, then)

    async def sleep_until(self, sim_t: float, then: float | None = None) -> None:
        """Sleep to sim time ``sim_t``. ``then``: the wake-up the task expects next (its next
        control period; by default the next multiple of ``ACT_PERIOD_S``): with the pipeline
        the vehicle is granted up to it while the task computes."""
        self._raise_failure()
        task = asyncio.current_task()
        assert task is not None
        self.join(task)
        if sim_t <= self._t + EPS_S:
            await asyncio.sleep(0)
            return
        fut = asyncio.get_running_loop().create_future()
        if then is None:
            then = grid_after(sim_t, ACT_PERIOD_S)
        self._sleepers[task] = (sim_t, fut, then)
        self._kick()
        try:
            await fut
        finally:
            self._sleepers.pop(task, None)

    async def wait_for(
        self,
        predicate: Callable[[], bool],
        timeout_s: float,
        what: str,
        poll_s: float = WAIT_POLL_S,
    ) -> None:
        """Wait until ``predicate()`` holds, at most ``timeout_s`` sim seconds, checking it
        every ``poll_s`` of sim time (on the grid of its multiples): the wait ends up to
        ``poll_s`` after the condition came true, one grant each poll. The first check comes
        after a ``sync``: what the vehicle sent in answer to the caller's last request (a
        mode change's heartbeat) is then in the cache whatever the threads' timing. With the
        pipeline the first check reads the vehicle as at the last marker (the inbox holds the
        rest, whatever the threads' timing) and the answer comes with the next."""
        await self.sync()
        deadline = self._t + timeout_s
        while not predicate():
            if self._t >= deadline - EPS_S:
                raise SimTimeout(f"{what}: not within {timeout_s:g} s (sim)")
            wake = min(deadline, grid_after(self._t, poll_s))
            await self.sleep_until(wake, min(deadline, grid_after(wake, poll_s)))

    async def sync(self) -> None:
        """A grant of no time: when it returns, every message the vehicle sent before its
        marker has reached the stream callbacks. Nothing with the pipeline: behind the grant
        ahead no grant is of no time, and the held inbox already makes reads reproducible."""
        self._raise_failure()
        if self._send is not None and not self.pipeline:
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
        if (
            self._driver is None
            and self._send is not None
            and self._failure is None
            and self._all_waiting()
        ):
            self._driver = asyncio.get_running_loop().create_task(self._drive())

    def _target(self, after: float, ahead: bool = False) -> float:
        """The next grant's end after sim time ``after``: the earliest wake-up beyond it, at
        most ``MAX_GRANT_S`` on the grid (``IDLE_GRANT_S`` while a task waits on a request).
        ``ahead``: the grant ahead of the one ending at ``after``, while the tasks due then
        have not yet said when they wake next: at most to the earliest they expect (a task
        woken late, the grant out having passed that too, keeps its interval from ``after``:
        one late wake-up does not make the next ones late)."""
        limit = grid_after(after, IDLE_GRANT_S if self._open_ended else MAX_GRANT_S)
        for w, _, then in self._sleepers.values():
            if w > after + EPS_S:
                limit = min(limit, w)
            elif ahead:
                limit = min(limit, then if then > after + EPS_S else after + (then - w))
        return limit

    async def _drive(self) -> None:
        try:
            while self._all_waiting():
                t0 = self._t
                async with self._granting:
                    if not self._out:
                        await self._send_grant(self._target(self._t))
                    if self.pipeline and len(self._out) == 1:
                        # The vehicle flies the next period while the tasks handle this one.
                        await self._send_grant(self._target(self._out[0].target_s, ahead=True))
                    due = await self._reach(self._out[0])
                if due:
                    break  # the woken tasks run; the last to wait again kicks the next grant
                if self._open_ended:
                    # A request waits on a link that delays or drops: time flows at most
                    # REQUEST_FLOW_SPEED x real time, or MAVSDK's wall-clock retries would
                    # let whole stages of sim time pass before one ACK gets through.
                    await asyncio.sleep((self._t - t0) / REQUEST_FLOW_SPEED)
        except BaseException as e:  # the vehicle is gone: every waiter learns it
            self._fail_all(e if isinstance(e, SimTimeout) else ClockStalled(str(e)))
        finally:
            self._driver = None

    async def _grant(self, target_s: float) -> None:
        """Grant up to ``target_s`` (whole ms, rounded up) and wait for its marker, and for
        those of the grants out before it."""
        async with self._granting:
            await self._send_grant(target_s)
            await self._reach(self._out[-1])

    async def _reach(self, last: _Grant) -> bool:
        """Apply the markers of the grants out, up to ``last``, in order; after each, wake
        the tasks due. Returns whether any were."""
        woken = False
        while self._out and self._out[0].k <= last.k:
            g = self._out[0]
            self._release_to = last.k
            if not g.fut.done():
                self._release()  # what the inbox held (pipeline), up to this marker
            try:
                t = await g.fut
            finally:
                g.stop()
            self._out.popleft()
            self._t = max(self._t, t)
            wall = time.monotonic()
            if self._first is None:
                self._first = (wall, self._t)
            self._recent.append((wall, self._t))
            due = [(tk, f) for tk, (w, f, _) in self._sleepers.items() if w <= self._t + EPS_S]
            for task, fut in due:
                del self._sleepers[task]
                if not fut.done():
                    fut.set_result(None)
            woken = woken or bool(due)
        return woken

    async def _send_grant(self, target_s: float) -> None:
        """Send grant k+1 (whole ms, rounded up) and start its re-send timer."""
        send = self._send
        if send is None:
            raise ClockStalled("the drone was closed")
        target_ms = max(0, math.ceil((target_s - EPS_S) * 1000.0))
        await self._throttle(target_ms * 1e-3)
        g = _Grant(self._k + 1, target_ms, asyncio.get_running_loop().create_future())
        send(g.k, target_ms)  # first: a grant that could not be sent is not out
        self._k = g.k
        self._out.append(g)
        g.watch(self, send)
        self._after_grant()  # the vehicle flies it meanwhile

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
