"""Busy loops for the tests that load the machine on purpose: each spins in a process of its
own, optionally pinned to one CPU, until the block ends or the test process is gone (a killed
pytest leaves none spinning)."""

from __future__ import annotations

import contextlib
import subprocess
import sys
import time
from collections.abc import Iterator

SPIN = (
    "import os, sys\n"
    "if len(sys.argv) > 1:\n    os.sched_setaffinity(0, {int(sys.argv[1])})\n"
    "parent = os.getppid()\n"
    "while os.getppid() == parent:\n    for _ in range(100000): pass"
)


@contextlib.contextmanager
def busy_loops(n: int, cpu: int | None = None) -> Iterator[None]:
    """``n`` spinning processes (on ``cpu`` only, if given) for the duration of the block."""
    pin = [] if cpu is None else [str(cpu)]
    procs = [subprocess.Popen([sys.executable, "-c", SPIN, *pin]) for _ in range(n)]
    try:
        time.sleep(0.2)  # started and spinning before the block measures anything
        yield
    finally:
        for p in procs:
            p.kill()
            p.wait()
