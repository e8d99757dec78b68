"""The soak's process supervisor, on real processes (no flying): a result is read, a hang is
killed with its whole group, and what a worker leaves behind (a process in its group, a
process holding its UDP port) is found, reported and killed; a port the kernel has given to
another running worker is not a leak. Part of the default test run."""

from __future__ import annotations

import json
import sys
import textwrap
import threading
import time
from pathlib import Path

from fake_autopilot import proc
from sitl_harness.soak.supervisor import RESULT_PREFIX, Supervisor

PY = sys.executable


def _py(code: str) -> list[str]:
    return [PY, "-c", textwrap.dedent(code)]


def _gone(pid: int, within_s: float = 3.0) -> bool:
    end = time.monotonic() + within_s
    while time.monotonic() < end:
        if not proc.alive(pid):
            return True
        time.sleep(0.05)
    return False


def test_a_clean_worker_gives_its_result_and_leaves_nothing():
    sup = Supervisor()
    code = f"import sys; print({RESULT_PREFIX!r} + sys.stdin.read())"
    fin = sup.run(_py(code), json.dumps({"run_id": "r1", "status": "pass"}).encode(), 30)
    assert not fin.hung and fin.returncode == 0
    assert fin.result() == {"run_id": "r1", "status": "pass"}
    assert sup.leaks(fin.pid, None) == []


def test_a_hang_is_killed_with_its_whole_group(tmp_path):
    pidfile = tmp_path / "child"
    code = f"""
        import subprocess, time
        from pathlib import Path
        child = subprocess.Popen(["sleep", "60"], stdout=subprocess.DEVNULL)
        Path({str(pidfile)!r}).write_text(str(child.pid))
        time.sleep(60)
    """
    fin = Supervisor().run(_py(code), b"", 3)
    assert fin.hung and fin.result() == {}
    assert _gone(int(pidfile.read_text()))


def test_a_process_left_in_the_group_is_a_leak_and_is_killed(tmp_path):
    pidfile = tmp_path / "child"
    code = f"""
        import subprocess
        from pathlib import Path
        child = subprocess.Popen(["sleep", "60"], stdout=subprocess.DEVNULL)
        Path({str(pidfile)!r}).write_text(str(child.pid))
    """
    sup = Supervisor()
    fin = sup.run(_py(code), b"", 30)
    pid = int(pidfile.read_text())
    leaks = sup.leaks(fin.pid, None)
    assert (
        len(leaks) == 1 and leaks[0].startswith("processes left running") and str(pid) in leaks[0]
    )
    assert _gone(pid)


HOLD_PORT = """
    import socket, sys, time
    from pathlib import Path
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    Path(sys.argv[1]).write_text(str(s.getsockname()[1]))
    time.sleep(60)
"""


def _wait_port(path: Path) -> int:
    end = time.monotonic() + 20
    while not (path.exists() and path.read_text()):
        assert time.monotonic() < end, "no port"
        time.sleep(0.05)
    return int(path.read_text())


def test_a_process_escaped_from_the_group_holding_the_port_is_a_leak(tmp_path):
    portfile = tmp_path / "port"
    code = f"""
        import subprocess, sys
        holder = subprocess.Popen([sys.executable, "-c", {textwrap.dedent(HOLD_PORT)!r},
                                   {str(portfile)!r}], start_new_session=True,
                                  stdout=subprocess.DEVNULL)
        print(holder.pid)
    """
    sup = Supervisor()
    fin = sup.run(_py(code), b"", 30)
    holder = int(fin.stdout.split()[0])
    port = _wait_port(portfile)
    assert proc.pgid_of(holder) != fin.pid  # not in the worker's group: only the port shows it
    leaks = sup.leaks(fin.pid, port)
    assert leaks == [f"UDP port {port} still bound by [{holder}]"]
    assert _gone(holder) and not proc.udp_port_bound(port)


def test_a_port_held_by_another_running_worker_is_not_a_leak(tmp_path):
    portfile = tmp_path / "port"
    sup = Supervisor()
    other = threading.Thread(
        target=sup.run, args=([PY, "-c", textwrap.dedent(HOLD_PORT), str(portfile)], b"", 20)
    )
    other.start()
    try:
        port = _wait_port(portfile)  # as if the kernel gave a finished fake's port to it
        fin = sup.run(_py("pass"), b"", 30)
        assert sup.leaks(fin.pid, port) == []
        assert proc.udp_port_bound(port)  # and it was left alone
    finally:
        sup.kill_all()
        other.join(30)


def test_waiting_for_descendants_skips_pythons_resource_tracker_not_a_real_child():
    """Dask's cluster starts multiprocessing's resource tracker, which lives as long as this
    process: waiting for it cost every campaign its whole 5 s timeout."""
    import subprocess
    from multiprocessing import resource_tracker

    resource_tracker.ensure_running()
    sup = Supervisor()
    t0 = time.monotonic()
    assert sup.wait_descendants_gone(timeout_s=3.0) == []
    assert time.monotonic() - t0 < 1.0
    child = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(30)"])
    try:
        assert sup.wait_descendants_gone(timeout_s=0.3) == [child.pid]
    finally:
        child.kill()
        child.wait()
