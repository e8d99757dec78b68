"""A fake autopilot forked in advance (``fake_autopilot.standby``) is the same fake: the
launcher takes it, it answers MAVLink on its port, stops on SIGTERM, reports a bad command
line like an exec'd one, and dies with the process that forked it. Each case runs in a fresh
Python process, the kind of clean process allowed to fork one (the pytest process has threads).
"""

from __future__ import annotations

import json
import subprocess
import sys
import textwrap
import time

from fake_autopilot import proc

PRELUDE = """
    import json, os, sys, time
    from fake_autopilot import standby
    from fake_autopilot.launcher import LaunchError, LaunchOptions, launch
    assert standby.prepare()
"""


def _run(code: str, timeout: float = 60) -> dict:
    out = subprocess.run(
        [sys.executable, "-c", textwrap.dedent(PRELUDE) + textwrap.dedent(code)],
        capture_output=True,
        text=True,
        timeout=timeout,
    )
    assert out.returncode == 0, out.stderr
    return json.loads(out.stdout.strip().splitlines()[-1])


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
        second = launch(LaunchOptions(sim_speed=5.0))  # taken once: this one is exec'd
        kinds = [forked, type(second.process).__name__]
        codes = [ap.stop(), second.stop()]
        print(json.dumps(dict(kinds=kinds, parent=parent, me=os.getpid(),
                              heartbeat=hb is not None, codes=codes, port=ap.port,
                              cmdline=cmdline)))
        """
    )
    assert got["kinds"] == ["ForkedProcess", "Popen"]
    assert got["parent"] == got["me"] and got["heartbeat"]
    assert got["codes"] == [0, 0] and not proc.udp_port_bound(got["port"])
    assert "-m fake_autopilot --connect udpin:127.0.0.1:0" in got["cmdline"]  # as ps shows it


def test_a_standby_fake_reports_a_bad_command_line_as_an_exec_one_does():
    got = _run(
        """
        try:
            launch(LaunchOptions(home=(95.0, 0.0, 0.0)))
        except LaunchError as e:
            print(json.dumps(dict(error=str(e))))
        """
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
    end = time.monotonic() + 10
    while proc.alive(got["fake"]) and time.monotonic() < end:
        time.sleep(0.05)
    assert not proc.alive(got["fake"])


def test_an_unused_standby_exits_with_its_parent():
    got = _run(
        """
        print(json.dumps(dict(standby=standby._standby.pid)))
        """
    )
    end = time.monotonic() + 10
    while proc.alive(got["standby"]) and time.monotonic() < end:
        time.sleep(0.05)
    assert not proc.alive(got["standby"])
