"""``proc.cpu_seconds``: a process's own CPU time, and that of the children it has reaped, read
from /proc (the benchmarks count the fakes' CPU with it)."""

from __future__ import annotations

import os
import subprocess
import sys
import time

from fake_autopilot import proc


def test_own_cpu_grows_with_work_and_a_gone_pid_counts_nothing():
    before = proc.cpu_seconds(os.getpid())
    end = time.process_time() + 0.2
    while time.process_time() < end:
        pass
    assert proc.cpu_seconds(os.getpid()) - before >= 0.15
    assert proc.cpu_seconds(None) == 0.0
    child = subprocess.Popen([sys.executable, "-c", "pass"])
    child.wait()
    assert proc.cpu_seconds(child.pid) == 0.0  # reaped: gone


def test_reaped_children_count_once_reaped():
    spin = "import time\nend = time.process_time() + 0.3\nwhile time.process_time() < end: pass"
    before = proc.cpu_seconds(os.getpid(), reaped_children=True)
    subprocess.run([sys.executable, "-c", spin], check=True)
    assert proc.cpu_seconds(os.getpid(), reaped_children=True) - before >= 0.25
