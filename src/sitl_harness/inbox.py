"""MAVSDK's stream callbacks, applied on the event loop in the order they arrived.

MAVSDK calls every subscription callback of every plugin from its one callback thread, in
arrival order. ``Inbox.post`` (on that thread) only appends to one queue; the event loop
applies the whole queue in that order, woken once per batch rather than once per message (one
``call_soon_threadsafe``, not one per message and stream as ``mavsdk.asyncio``'s generators
do). So when a lockstep marker is applied, everything the vehicle sent before it has been
applied too, by construction rather than by counting loop turns.

While a lockstep grant is out (``deferring``), only the marker wakes the loop: what the
vehicle sends during the grant is queued and applied, in order, when its marker is, since no
task runs before the marker anyway. That saves a wake-up (a self-pipe write, an epoll return,
two reads, a loop turn) for each datagram MAVSDK hands over apart. A deferred item still counts
as the vehicle heard (``on_deferred``, on MAVSDK's thread), so the stall rule sees a vehicle that
heartbeats while its marker is late.

The first post from a thread keeps that thread's Python thread state (``_KeptState``): ctypes
would otherwise make and delete one for every callback MAVSDK's thread runs.
"""

from __future__ import annotations

import asyncio
import ctypes
import logging
import threading
from collections import deque
from collections.abc import Callable
from typing import Any

log = logging.getLogger(__name__)

STATES_MADE: dict[int, int] = {}
"""Python thread states made on each thread (by native thread id) that has posted to an inbox:
with the state kept (:class:`_KeptState`), one per thread."""


class _KeptState(threading.local):
    """Keeps the Python thread state of a thread Python did not start (MAVSDK's callback
    thread) from one callback to the next.

    ctypes enters every callback with ``PyGILState_Ensure`` and leaves it with
    ``PyGILState_Release``. On a foreign thread that pair creates and deletes a whole thread
    state each time: an allocation, a frame stack mapped and unmapped (so a TLB shoot-down on
    every core, the fake autopilot's too), a few futexes. :meth:`keep`, in a thread state
    that is new (this object's attributes are per thread state), makes one more ``Ensure``,
    never released, so the state stays: later callbacks only take and drop the GIL. A kept
    state lives until the process ends, a few KiB for each MAVSDK connection it has made."""

    def __init__(self) -> None:  # once in each thread state that touches this object
        tid = threading.get_native_id()
        STATES_MADE[tid] = STATES_MADE.get(tid, 0) + 1
        self.kept = threading.get_ident() == threading.main_thread().ident

    def keep(self) -> None:
        if not self.kept:
            self.kept = True
            ctypes.pythonapi.PyGILState_Ensure()  # harmless on a Python thread: it stays anyway


_kept = _KeptState()


class Inbox:
    """A FIFO of ``(apply, item)`` posted from MAVSDK's thread, drained on ``loop``."""

    def __init__(
        self,
        loop: asyncio.AbstractEventLoop,
        on_batch: Callable[[], None],
        on_deferred: Callable[[], None] | None = None,
    ) -> None:
        self._loop = loop
        self._on_batch = on_batch  # once per drain: something arrived from the vehicle
        self._on_deferred = on_deferred or (lambda: None)  # thread-safe: MAVSDK's thread
        self._queue: deque[tuple[Callable[[Any], Any], Any]] = deque()
        self._scheduled = False
        self.closed = False
        self.deferring = False
        """Set by the loop when it sends a grant, cleared when a ``wakes`` item is applied (on
        the loop, inside the drain): meanwhile only ``wakes`` subscribers wake the loop."""
        self.held = False
        """Set when a ``wakes`` item's apply returns True (a lockstep marker with a grant
        ahead): the drain stops there and what follows waits for :meth:`release`."""

    def subscriber(
        self, apply: Callable[[Any], Any], wakes: bool = False
    ) -> Callable[[Any, Any], None]:
        """A MAVSDK callback ``(data, user_data)`` that posts ``data`` for ``apply``;
        ``wakes``: it wakes the loop even while ``deferring`` and, applied, ends the
        deferring (the lockstep marker); if its ``apply`` returns True the inbox holds."""
        if wakes:
            apply = self._ending_deferral(apply)

        def callback(data: Any, _user_data: Any = None) -> None:
            self.post(apply, data, wakes)

        return callback

    def _ending_deferral(self, apply: Callable[[Any], Any]) -> Callable[[Any], bool]:
        def first_end_deferral(item: Any) -> bool:
            self.deferring = False  # first: what is posted from now on wakes the loop again
            return apply(item) is True

        return first_end_deferral

    def post(self, apply: Callable[[Any], Any], item: Any, wakes: bool = False) -> None:
        """On MAVSDK's callback thread: queue ``item``; wake the loop if it is not yet woken
        and not ``deferring`` (or if this item ``wakes``). A post racing a drain at worst
        wakes the loop once more for an empty queue; none is left behind: the item is queued
        before ``deferring`` is read, and the drain clears ``deferring`` before it looks at
        the queue for the last time."""
        if self.closed:
            return
        _kept.keep()
        self._queue.append((apply, item))
        if (self.deferring and not wakes) or self.held:  # the marker, or release, drains it
            self._on_deferred()
            return
        if not self._scheduled:
            self._scheduled = True
            try:
                self._loop.call_soon_threadsafe(self.drain)
            except RuntimeError:  # the loop is closed: the drone is gone
                self.closed = True

    def drain(self) -> None:
        """On the loop: apply everything queued, in order (up to a marker that holds)."""
        self._scheduled = False
        queue = self._queue
        if not queue or self.held:
            return
        while queue:
            apply, item = queue.popleft()
            try:
                if apply(item) is True:
                    self.held = True
                    break
            except Exception:  # a bad message must not stop the others
                log.exception("telemetry callback %s failed", getattr(apply, "__name__", apply))
        self._on_batch()

    def release(self) -> None:
        """On the loop: apply what a marker held, up to the next marker that holds."""
        self.held = False
        self.drain()
