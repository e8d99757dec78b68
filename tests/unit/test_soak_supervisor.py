"""The soak's process supervisor, on real processes (no flying): a result is read, a hang is
killed with its whole group, and what a worker leaves behind (a process in its group, a
process holding its UDP port) is found, reported and killed; a port the kernel has given to
another running worker is not a leak. Part of the default test run."""

from __future__ import annotations

import json
import os
import signal
import sys
import textwrap
import threading
import time
from pathlib import Path

import pytest

from fake_autopilot import forkserver, proc
from sitl_harness.soak.supervisor import PRELOAD, RESULT_PREFIX, Supervisor

PY = sys.executable


def _py(code: str) -> list[str]:
    return [PY, "-c", textwrap.dedent(code)]


@pytest.fixture(params=[True, False], ids=["forked", "exec"])
def fork(request):
    """Every test on both ways of starting a worker: forked from the fork server, exec'd."""
    return request.param


def _gone(pid: int, within_s: float = 3.0) -> bool:
    end = time.monotonic() + within_s
    while time.monotonic() < end:
        if not proc.alive(pid):
            return True
        time.sleep(0.05)
    return False


def test_a_clean_worker_gives_its_result_and_leaves_nothing(fork):
    sup = Supervisor(fork=fork)
    code = f"import sys; print({RESULT_PREFIX!r} + sys.stdin.read())"
    fin = sup.run(_py(code), json.dumps({"run_id": "r1", "status": "pass"}).encode(), 30)
    assert not fin.hung and fin.returncode == 0
    assert fin.result() == {"run_id": "r1", "status": "pass"}
    assert sup.leaks(fin.pid, None) == []


def test_a_hang_is_killed_with_its_whole_group(tmp_path, fork):
    pidfile = tmp_path / "child"
    code = f"""
        import subprocess, time
        from pathlib import Path
        child = subprocess.Popen(["sleep", "60"], stdout=subprocess.DEVNULL)
        Path({str(pidfile)!r}).write_text(str(child.pid))
        time.sleep(60)
    """
    fin = Supervisor(fork=fork).run(_py(code), b"", 3)
    assert fin.hung and fin.result() == {}
    assert _gone(int(pidfile.read_text()))


def test_a_process_left_in_the_group_is_a_leak_and_is_killed(tmp_path, fork):
    pidfile = tmp_path / "child"
    code = f"""
        import subprocess
        from pathlib import Path
        child = subprocess.Popen(["sleep", "60"], stdout=subprocess.DEVNULL)
        Path({str(pidfile)!r}).write_text(str(child.pid))
    """
    sup = Supervisor(fork=fork)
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


def test_a_process_escaped_from_the_group_holding_the_port_is_a_leak(tmp_path, fork):
    portfile = tmp_path / "port"
    code = f"""
        import subprocess, sys
        holder = subprocess.Popen([sys.executable, "-c", {textwrap.dedent(HOLD_PORT)!r},
                                   {str(portfile)!r}], start_new_session=True,
                                  stdout=subprocess.DEVNULL)
        print(holder.pid)
    """
    sup = Supervisor(fork=fork)
    fin = sup.run(_py(code), b"", 30)
    holder = int(fin.stdout.split()[0])
    port = _wait_port(portfile)
    assert proc.pgid_of(holder) != fin.pid  # not in the worker's group: only the port shows it
    leaks = sup.leaks(fin.pid, port)
    assert leaks == [f"UDP port {port} still bound by [{holder}]"]
    assert _gone(holder) and not proc.udp_port_bound(port)


def test_a_port_held_by_another_running_worker_is_not_a_leak(tmp_path, fork):
    portfile = tmp_path / "port"
    sup = Supervisor(fork=fork)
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


def test_a_forked_worker_starts_with_the_mission_loaded_and_its_server_as_parent():
    sup = Supervisor(fork=True)
    code = f"""
        import json, os, sys
        loaded = all(m in sys.modules for m in {list(PRELOAD)!r})
        got = dict(loaded=loaded, server=os.getppid(), pgid=os.getpgid(0), argv=sys.argv[1],
                   stdin=sys.stdin.read())
        print({RESULT_PREFIX!r} + json.dumps(got))
    """
    fin = sup.run([*_py(code), "x"], b"fed", 30)
    rec = fin.result()
    assert fin.returncode == 0 and rec["loaded"] and rec["argv"] == "x" and rec["stdin"] == "fed"
    assert rec["pgid"] == fin.pid  # a session of its own, as exec'd workers have
    assert "fake_autopilot.forkserver" in proc.cmdline(rec["server"])
    assert proc.cmdline(fin.pid) == ""  # gone; while it runs, ps shows its own command line:
    seen = sup.run(_py("import os; print(open(f'/proc/{os.getpid()}/cmdline').read())"), b"", 30)
    assert seen.stdout.decode().startswith(f"{PY} -c import os")
    again = sup.run([*_py(code), "y"], b"", 30).result()
    assert again["server"] == rec["server"]  # one server per process, started once


def test_a_forked_worker_has_the_callers_directory_and_environment_of_the_moment(
    tmp_path, monkeypatch
):
    sup = Supervisor(fork=True)
    sup.run(_py("pass"), b"", 30)  # the server runs, started elsewhere
    monkeypatch.chdir(tmp_path)
    monkeypatch.setenv("SITL_TEST_MARK", "here")
    code = "import os; print(os.getcwd(), os.environ.get('SITL_TEST_MARK'))"
    assert sup.run(_py(code), b"", 30).stdout.decode().split() == [str(tmp_path), "here"]


def test_exit_codes_and_tracebacks_of_a_forked_worker():
    sup = Supervisor(fork=True)
    assert sup.run(_py("import sys; sys.exit(3)"), b"", 30).returncode == 3
    fin = sup.run(_py("raise ValueError('boom')"), b"", 30)
    assert fin.returncode == 1 and "ValueError: boom" in fin.stderr_tail
    fin = sup.run(_py("import os, signal; os.kill(os.getpid(), signal.SIGKILL)"), b"", 30)
    assert fin.returncode == -9 and not fin.hung


def test_a_forked_worker_still_running_is_a_descendant_to_wait_for():
    sup = Supervisor(fork=True)
    sup.run(_py("pass"), b"", 30)  # the server is up: it alone is not waited for
    assert sup.wait_descendants_gone(timeout_s=0.3) == []
    null = os.open(os.devnull, os.O_RDWR)
    try:
        sleeper = forkserver.shared(PRELOAD).start(
            "import time; time.sleep(30)", [], (null, null, null), new_session=True
        )
    finally:
        os.close(null)
    try:
        assert sup.wait_descendants_gone(timeout_s=0.3) == [sleeper.pid]
    finally:
        sleeper.kill()


def test_a_dead_fork_server_is_a_crash_not_a_hang_and_is_started_again():
    sup = Supervisor(fork=True)
    server = forkserver.shared(PRELOAD)
    sup.run(_py("pass"), b"", 30)
    first = server.pid
    assert first is not None
    result: list = []
    t = threading.Thread(
        target=lambda: result.append(sup.run(_py("import time; time.sleep(30)"), b"", 20))
    )
    t.start()
    time.sleep(1.0)
    os.kill(first, signal.SIGKILL)
    t.join(10)
    fin = result[0]
    assert not fin.hung and fin.returncode == -9 and fin.wall_s < 10  # its death signal
    assert _gone(fin.pid)  # the worker died with its server
    assert sup.run(_py("import sys; sys.exit(4)"), b"", 30).returncode == 4
    assert server.pid not in (None, first)  # a new server
