"""Which event loop the harness runs on (sitl_harness/event_loop.py)."""

from __future__ import annotations

import asyncio

from sitl_harness import event_loop


def test_uvloop_by_default_and_asyncio_with_sitl_uvloop_0(monkeypatch):
    monkeypatch.delenv(event_loop.ENV, raising=False)
    assert event_loop.name() == "uvloop"
    assert event_loop.run(_loop_module()).startswith("uvloop")
    monkeypatch.setenv(event_loop.ENV, "0")
    assert event_loop.name() == "asyncio"
    assert event_loop.loop_factory() is asyncio.new_event_loop
    assert event_loop.run(_loop_module()) == "asyncio.unix_events"


def test_named_factory_is_the_one_run_uses(monkeypatch):
    monkeypatch.delenv(event_loop.ENV, raising=False)
    assert event_loop.named_factory() == {"uvloop": event_loop.loop_factory()}
    monkeypatch.setenv(event_loop.ENV, "0")
    assert event_loop.named_factory() == {"asyncio": asyncio.new_event_loop}


async def test_the_suites_async_tests_run_on_the_harness_loop():
    """tests/conftest.py gives pytest-asyncio the harness's loop for every test here (uvloop,
    or asyncio's own under SITL_UVLOOP=0)."""
    on_uvloop = type(asyncio.get_running_loop()).__module__.startswith("uvloop")
    assert on_uvloop == (event_loop.name() == "uvloop")


async def _loop_module() -> str:
    return type(asyncio.get_running_loop()).__module__
