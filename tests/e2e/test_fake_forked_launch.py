"""A fake autopilot forked, not exec'd, is the same fake: forked in advance by a clean process
(``fake_autopilot.standby``) or by the launching process's fork server
(``fake_autopilot.forkserver``), it answers MAVLink on its port, stops on SIGTERM, reports a
bad command line like an exec'd one, shows its command line in ps, and dies with the process
that launched it. Each case runs in a fresh Python process (the standby needs a clean one).
"""

from __future__ import annotations

import json
import subprocess
import sys
import textwrap
import time

import pytest

from fake_autopilot import proc

FORKED = """
    import json, os, sys, time
    from fake_autopilot.launcher import LaunchError, LaunchOptions, launch
"""
STANDBY = (
    FORKED
    + """
    from fake_autopilot import standby
    assert standby.prepare()
"""
)


def _run(code: str, prelude: str = STANDBY, timeout: float = 60) -> dict:
    """``code`` in a fresh Python process after ``prelude``; the JSON of its last line."""
    out = subprocess.run(
        [sys.executable, "-c", textwrap.dedent(prelude) + textwrap.dedent(code)],
        capture_output=True,
        text=True,
        timeout=timeout,
    )
    assert out.returncode == 0, out.stderr
    return json.loads(out.stdout.strip().splitlines()[-1])


def _gone(pid: int, within_s: float = 10.0) -> bool:
    """``pid`` has exited within ``within_s`` wall seconds (it dies of a death signal)."""
    end = time.monotonic() + within_s
    while proc.alive(pid) and time.monotonic() < end:
        time.sleep(0.05)
    return not proc.alive(pid)


def test_the_launcher_takes_the_standby_and_it_flies_as_a_fake():
    got = _run(
        """
        from pymavlink import mavutil
        ap = launch(LaunchOptions(lockstep=False, sim_speed=5.0))
        forked = type(ap.process).__name__
        parent = int(open(f"/proc/{ap.pid}/stat").read().rsplit(")", 1)[1].split()[1])
        cmdline = open(f"/proc/{ap.pid}/cmdline").read()
        m = mavutil.mavlink_connection(f"udpout:127.0.0.1:{ap.port}", source_system=255)
        m.mav.heartbeat_send(6, 8, 0, 0, 0)
        hb = m.recv_match(type="HEARTBEAT", blocking=True, timeout=10)
        second = launch(LaunchOptions(sim_speed=5.0))  # taken once: the fork server's
        kinds = [forked, type(second.process).__name__]
        codes = [ap.stop(), second.stop()]
        print(json.dumps(dict(kinds=kinds, parent=parent, me=os.getpid(),
                              heartbeat=hb is not None, codes=codes, port=ap.port,
                              cmdline=cmdline)))
        """
    )
    assert got["kinds"] == ["ForkedProcess", "Forked"]
    assert got["parent"] == got["me"] and got["heartbeat"]
    assert got["codes"] == [0, 0] and not proc.udp_port_bound(got["port"])
    assert "-m fake_autopilot --connect udpin:127.0.0.1:0" in got["cmdline"]  # as ps shows it


@pytest.mark.parametrize("prelude", [STANDBY, FORKED], ids=["standby", "fork-server"])
def test_a_forked_fake_reports_a_bad_command_line_as_an_exec_one_does(prelude):
    got = _run(
        """
        try:
            launch(LaunchOptions(home=(95.0, 0.0, 0.0)))
        except LaunchError as e:
            print(json.dumps(dict(error=str(e))))
        """,
        prelude=prelude,
    )
    assert "95" in got["error"] and "lat" in got["error"].lower()


def test_a_standby_fake_dies_with_the_process_that_forked_it():
    got = _run(
        """
        ap = launch(LaunchOptions(sim_speed=1.0, exit_after_gcs_loss_s=600.0))
        print(json.dumps(dict(fake=ap.pid)))
        os._exit(0)  # no stop(): killed by the kernel's death signal, as an exec'd fake is
        """
    )
    assert _gone(got["fake"])


def test_an_unused_standby_exits_with_its_parent():
    got = _run(
        """
        print(json.dumps(dict(standby=standby.take().pid)))  # taken, never started
        """
    )
    assert _gone(got["standby"])


def test_launches_from_one_process_are_forked_by_its_fork_server():
    got = _run(
        """
        from pymavlink import mavutil
        aps = [launch(LaunchOptions(sim_speed=5.0)) for _ in range(3)]
        kinds = sorted({type(a.process).__name__ for a in aps})
        parents = [int(open(f"/proc/{a.pid}/stat").read().rsplit(")", 1)[1].split()[1])
                   for a in aps]
        pgids = [os.getpgid(a.pid) for a in aps]
        cmdline = open(f"/proc/{aps[1].pid}/cmdline").read()
        m = mavutil.mavlink_connection(f"udpout:127.0.0.1:{aps[2].port}", source_system=255)
        m.mav.heartbeat_send(6, 8, 0, 0, 0)
        hb = m.recv_match(type="HEARTBEAT", blocking=True, timeout=10)
        codes = [a.stop() for a in aps]
        print(json.dumps(dict(kinds=kinds, parents=parents, pgids=pgids, me=os.getpgid(0),
                              heartbeat=hb is not None, codes=codes, cmdline=cmdline)))
        """,
        prelude=FORKED,
    )
    assert got["kinds"] == ["Forked"] and len(set(got["parents"])) == 1  # one server
    assert got["pgids"] == [got["me"]] * 3  # in the launcher's group, as an exec'd fake is
    assert got["heartbeat"] and got["codes"] == [0, 0, 0]
    assert "-m fake_autopilot --connect udpin:127.0.0.1:0" in got["cmdline"]  # as ps shows it


def test_a_fork_servers_fake_dies_with_the_process_that_launched_it():
    code = textwrap.dedent(FORKED) + textwrap.dedent(
        """
        ap = launch(LaunchOptions(sim_speed=1.0, exit_after_gcs_loss_s=600.0))
        print(ap.pid, flush=True)
        time.sleep(60)
        """
    )
    p = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, text=True)
    try:
        assert p.stdout is not None
        fake = int(p.stdout.readline())
        assert proc.alive(fake)
    finally:
        p.kill()  # SIGKILL: no stop(); the server dies of its death signal, then the fake
        p.wait()
    assert _gone(fake)


def test_a_fork_servers_fake_runs_in_the_callers_directory_of_the_moment(tmp_path):
    """The server was started elsewhere: a relative log path still lands where the caller is
    when it launches, as with Popen."""
    got = _run(
        f"""
        first = launch(LaunchOptions(sim_speed=5.0))  # starts the server in this directory
        first.stop()
        os.chdir({str(tmp_path)!r})
        ap = launch(LaunchOptions(sim_speed=5.0, truth_log="truth.csv"))
        time.sleep(0.5)
        ap.stop()
        print(json.dumps(dict(kind=type(ap.process).__name__)))
        """,
        prelude=FORKED,
    )
    assert got["kind"] == "Forked"
    assert (tmp_path / "truth.csv").stat().st_size > 0
