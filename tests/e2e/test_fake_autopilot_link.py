"""The fake autopilot's link under pressure: a second local socket, a flood, MAVLink 2 signing."""

from __future__ import annotations

import asyncio
import json
import os
import random
import subprocess
import sys
import threading
import time

import pytest
from busy_loops import busy_loops
from pymavlink_gcs import Gcs, mav

from fake_autopilot.launcher import LaunchOptions, launch
from sitl_harness.drone import Drone

SPEED = 10.0
KEY = bytes(range(32))


async def _position_updates(drone: Drone, wall_s: float) -> int:
    """How many position updates MAVSDK delivered in ``wall_s`` (sampled every 10 ms)."""
    seen, last, end = 0, drone.tel.position_t, time.monotonic() + wall_s
    while time.monotonic() < end:
        await asyncio.sleep(0.01)
        if drone.tel.position_t != last:
            seen, last = seen + 1, drone.tel.position_t
    return seen


async def test_udpin_keeps_its_first_gcs():
    """Another local socket sending junk and valid MAVLink (a GCS heartbeat, an arm command)
    neither steals MAVSDK's downlink nor commands the vehicle, and is not answered."""
    with launch(LaunchOptions(sim_speed=SPEED, seed=11)) as ap:
        drone = Drone(sim_speed=SPEED)
        await drone.connect(ap.mavsdk_url)
        intruder = Gcs(ap.port, sysid=200)
        stop = threading.Event()

        def intrude() -> None:
            while not stop.is_set():
                intruder.sock.sendto(b"\x00junk", intruder.addr)
                intruder.heartbeat()
                intruder.send(mav.MAVLink_command_long_message(1, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0))
                time.sleep(0.005)

        try:
            await drone.wait_until_ready(timeout_s=30.0)
            before = await _position_updates(drone, 1.0)
            thread = threading.Thread(target=intrude, daemon=True)
            thread.start()
            during = await _position_updates(drone, 2.0)
            stop.set()
            thread.join()
            assert before >= 5, f"only {before} position updates a second before the intruder"
            assert during >= before, f"downlink {before}/s before, {during} in 2 s with intruder"
            assert not drone.tel.armed, "a command from a second address was obeyed"
            intruder.sock.settimeout(0.2)
            with pytest.raises(TimeoutError):
                intruder.sock.recv(65535)  # nothing was ever sent to it
            assert "ignoring datagrams from ('127.0.0.1'" in ap.stderr_text()
        finally:
            stop.set()
            intruder.close()
            await drone.close()


def test_a_silent_peer_is_replaced():
    """When the GCS has been silent for 5 wall seconds (its process is gone), the next
    address that sends valid MAVLink becomes the peer: a restarted GCS gets the link back."""
    with launch(LaunchOptions(sim_speed=SPEED, seed=12)) as ap:
        first, second = Gcs(ap.port), Gcs(ap.port)
        try:
            first.recv(3.0, "HEARTBEAT")
            t_silent = time.monotonic()
            first.close()
            second.heartbeat()
            hb = second.recv(15.0, "HEARTBEAT")[-1]  # recv() keeps sending heartbeats
            assert hb.get_srcSystem() == 1
            assert time.monotonic() - t_silent > 4.5, "the peer was replaced while still live"
        finally:
            second.close()


def latest_sim_ms(gcs: Gcs) -> int:
    """The newest ATTITUDE time_boot_ms: drain what is queued, then wait for a fresh one."""
    gcs.sock.setblocking(False)
    try:
        while True:
            gcs.sock.recv(65535)
    except BlockingIOError:
        pass
    finally:
        gcs.sock.settimeout(0.05)
    gcs.pending.clear()
    return gcs.recv(2.0, "ATTITUDE")[-1].time_boot_ms


FLOOD_SPEED = 2.0
"""Free-running at 2x, not 10x: what this test shows is that the receive work per loop
iteration is bounded (an unbounded read loop stalls sim time entirely under a flood, at any
speed). At 10x the share of the wall clock the bounded work leaves depends on the machine's
speed and load (on this 2-core machine, slowed down by its host, the flood thread and the
fake's parsing took it from 9.9x to 2.1x), which is a benchmark's question, not a test's."""
HOGS = 3
"""Busy loops pinned to the fake's one CPU while it is flooded: the fake gets a quarter of a
core or less, as on a loaded machine, and physics must keep pace even so. Measured: a fake that
read the link before every catch-up step (485f8f9) fell to 0.75-0.89x here and fails; one that
reads it every 5 steps holds 1.95x, also with two more busy loops unpinned."""


def test_a_flood_does_not_starve_the_physics():
    """The peer itself floods junk and valid frames while the fake shares its CPU with busy
    loops: sim time keeps running (the receive work per step is bounded) and the link keeps
    answering."""
    with launch(LaunchOptions(sim_speed=FLOOD_SPEED, seed=13)) as ap:
        gcs = Gcs(ap.port)
        rng = random.Random(13)
        valid = b"".join(
            mav.MAVLink_heartbeat_message(mav.MAV_TYPE_GCS, 8, 0, 0, 0, 3).pack(gcs.mav)
            for _ in range(60)
        )
        junk = [rng.randbytes(1400) for _ in range(32)]
        stop = threading.Event()

        def flood() -> None:
            i = 0
            while not stop.is_set():
                gcs.sock.sendto(valid if i % 2 else junk[i % 32], gcs.addr)
                i += 1

        def sim_rate(wall_s: float) -> float:
            t0_wall, t0_sim = time.monotonic(), latest_sim_ms(gcs)
            time.sleep(wall_s)
            t1_sim = latest_sim_ms(gcs)
            return (t1_sim - t0_sim) / 1000.0 / (time.monotonic() - t0_wall)

        try:
            gcs.recv(3.0, "HEARTBEAT")
            calm = sim_rate(1.0)
            cpu = min(os.sched_getaffinity(0))
            os.sched_setaffinity(ap.pid, {cpu})
            with busy_loops(HOGS, cpu):
                thread = threading.Thread(target=flood, daemon=True)
                thread.start()
                flooded = sim_rate(2.0)
                stop.set()
                thread.join()
            print(f"sim rate {calm:.2f}x calm, {flooded:.2f}x flooded")
            assert flooded > 0.5 * calm, f"sim at {calm:.1f}x calm, {flooded:.1f}x flooded"
            t_end = time.monotonic()  # the flood's backlog drains at <= 64 messages a pass
            ack = gcs.command(512, mav.MAVLINK_MSG_ID_AUTOPILOT_VERSION, wall_s=15, resend_s=0.5)
            assert ack.result == mav.MAV_RESULT_ACCEPTED
            print(f"answered {time.monotonic() - t_end:.1f} s after the flood")
        finally:
            stop.set()
            gcs.close()


def _signed(gcs: Gcs, key: bytes) -> Gcs:
    gcs.mav.signing.secret_key = key
    gcs.mav.signing.sign_outgoing = True
    gcs.mav.signing.link_id = 1
    gcs.mav.signing.timestamp = int((time.time() - 1420070400) * 1e5)
    return gcs


def test_signing_refuses_unsigned_and_wrongly_signed_frames(tmp_path):
    key_file = tmp_path / "key"
    key_file.write_text(KEY.hex() + "\n")
    p = subprocess.Popen(
        [sys.executable, "-m", "fake_autopilot", "--connect", "udpin:127.0.0.1:0",
         "--ready-json", "--speed", str(SPEED), "--exit-after-gcs-loss", "10",
         "--allow-remote", "--signing-key-file", str(key_file)],
        stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True,
    )  # fmt: skip
    try:
        port = json.loads(p.stdout.readline())["port"]
        unsigned, wrong = Gcs(port), _signed(Gcs(port), bytes(32))
        for gcs in (unsigned, wrong):  # not even a peer: nothing comes back
            assert gcs.recv(1.0) == [], "an unauthenticated GCS was answered"
            gcs.close()
        good = _signed(Gcs(port), KEY)
        ack = good.command(512, mav.MAVLINK_MSG_ID_AUTOPILOT_VERSION)
        assert ack.result == mav.MAV_RESULT_ACCEPTED
        frame = good.recv(1.0, "HEARTBEAT")[-1].get_msgbuf()
        assert frame[0] == 0xFD and frame[2] & mav.MAVLINK_IFLAG_SIGNED, "downlink is signed"
        assert good.mav.signing.goodsig_count > 0 and good.mav.signing.badsig_count == 0
        good.close()
    finally:
        p.terminate()
        p.wait(10)
