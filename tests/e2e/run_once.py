"""One run shared by the tests that read it, once per pytest run, also under pytest-xdist.

A module-scoped fixture runs again in every xdist worker that gets one of its tests (``make
test`` spreads a module's tests over the workers), so a flight or a soak campaign the tests
share would be flown up to once per worker. :func:`run_once` runs ``produce`` in the first
worker that asks, under a file lock in the run's shared temporary directory; the others wait for
it and read what it returned (JSON) and the files it left there.
"""

from __future__ import annotations

import fcntl
import json
import os
import tempfile
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest


def run_once(
    tmp_path_factory: pytest.TempPathFactory, name: str, produce: Callable[[Path], Any]
) -> Any:
    """``produce(directory)`` (its result JSON-serialisable), run once per pytest run: in this
    process without xdist, else in the first worker to ask (the others block until it is done,
    then get the same result; if it raised, the next one to ask runs it again)."""
    if not os.environ.get("PYTEST_XDIST_WORKER"):
        return json.loads(json.dumps(produce(tmp_path_factory.mktemp(name))))  # as under xdist
    root = tmp_path_factory.getbasetemp().parent  # shared by the workers of this run
    with open(root / f"{name}.lock", "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)  # released when the file is closed
        done = root / f"{name}.json"
        if done.is_file():
            return json.loads(done.read_text())
        result = produce(Path(tempfile.mkdtemp(prefix=f"{name}-", dir=root)))
        text = json.dumps(result)
        done.write_text(text)
        return json.loads(text)  # the same values the other workers read
