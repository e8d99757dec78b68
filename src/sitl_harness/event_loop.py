"""The event loop the harness runs on: uvloop (libuv, in C) where it is installed, else
asyncio's own. ``SITL_UVLOOP=0`` picks asyncio's own loop (for a debugger, or to compare).

In lockstep a sim second is some twenty grants, and each grant is a few loop turns: MAVSDK's
callback thread waking the loop (``call_soon_threadsafe``), the marker's future, the tasks it
wakes, the next grant. asyncio runs each turn in Python (``_run_once``, the selector, the
self-pipe); uvloop runs them in C, which makes the paper flights' harness cheaper per sim
second (figures in docs/lockstep.md). Which loop runs never changes a flight: sim time comes
from the vehicle's markers, not from the loop's clock, so the files are byte-identical
(``tests/e2e/test_lockstep.py``).

Every entry point that flies (the CLI, the soak's mission processes, the pytest plugin's
flights, the benchmarks) starts its loop here: :func:`run`, or :func:`named_factory` for
pytest-asyncio.
"""

from __future__ import annotations

import asyncio
import os
from collections.abc import Callable, Coroutine
from typing import Any, TypeVar

T = TypeVar("T")

ENV = "SITL_UVLOOP"


def loop_factory() -> Callable[[], asyncio.AbstractEventLoop]:
    """uvloop's ``new_event_loop`` unless ``SITL_UVLOOP=0`` or uvloop is not installed (it
    does not exist on Windows), else asyncio's."""
    if os.environ.get(ENV, "1") != "0":
        try:
            import uvloop
        except ImportError:
            pass
        else:
            return uvloop.new_event_loop
    return asyncio.new_event_loop


def _name_of(factory: Callable[[], asyncio.AbstractEventLoop]) -> str:
    return "asyncio" if factory is asyncio.new_event_loop else "uvloop"


def name() -> str:
    """``uvloop`` or ``asyncio``: which loop :func:`run` would start."""
    return _name_of(loop_factory())


def named_factory() -> dict[str, Callable[[], asyncio.AbstractEventLoop]]:
    """``{name(): loop_factory()}``, the form pytest-asyncio's ``pytest_asyncio_loop_factories``
    hook returns (the plugin's and the suite's)."""
    factory = loop_factory()
    return {_name_of(factory): factory}


def run(main: Coroutine[Any, Any, T]) -> T:
    """``asyncio.run(main)`` on :func:`loop_factory`'s loop (the same Ctrl-C handling: the
    first cancels ``main``, a second raises ``KeyboardInterrupt``)."""
    with asyncio.Runner(loop_factory=loop_factory()) as runner:
        return runner.run(main)
