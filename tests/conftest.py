"""The suite's async tests run on the harness's event loop (uvloop; ``SITL_UVLOOP=0`` for
asyncio's own), the loop the CLI, the soak and the plugin's flights run on: the plugin gives
it only to tests of its own fixtures, this gives it to every test here."""

from __future__ import annotations

import asyncio
from collections.abc import Callable

import pytest

from sitl_harness import event_loop


@pytest.hookimpl(optionalhook=True)
def pytest_asyncio_loop_factories(
    config: pytest.Config, item: pytest.Item
) -> dict[str, Callable[[], asyncio.AbstractEventLoop]]:
    return event_loop.named_factory()
