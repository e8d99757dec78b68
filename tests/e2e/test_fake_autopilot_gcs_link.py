"""A second MAVLink link (``fake-autopilot --gcs URL``): a pymavlink ground station on it sees the
vehicle MAVSDK flies on the API link, its commands are answered on its own link only, and in
lockstep it neither advances nor holds time (a flight's truth is the same byte for byte)."""

from __future__ import annotations

import asyncio
import json
import math
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest
from pymavlink_gcs import NAN, mav

from fake_autopilot.launcher import LaunchOptions, launch
from sitl_harness.drone import Drone

pytestmark = pytest.mark.sitl

GCS_SYSID = 246  # MAVSDK is 245
TAKEOFF_MODE = 0x02040000
M_PER_DEG_LAT = 111_320.0


class ThreadGcs:
    """A ground station listening on a port of its own (the fake sends to it: ``udpout``),
    receiving on a thread, answering to wherever the vehicle's datagrams come from."""

    def __init__(self) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.settimeout(0.05)
        self.port = self.sock.getsockname()[1]
        self.mav = mav.MAVLink(None, srcSystem=GCS_SYSID, srcComponent=190)
        self.mav.robust_parsing = True
        self.msgs: list = []
        self.per_datagram: list[int] = []  # messages in each datagram received
        self.peer = None
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)

    @property
    def url(self) -> str:
        return f"udpout:127.0.0.1:{self.port}"

    def start(self) -> ThreadGcs:
        self._thread.start()
        return self

    def _run(self) -> None:
        next_hb = 0.0
        while not self._stop.is_set():
            try:
                data, addr = self.sock.recvfrom(65535)
                self.peer = addr
                got = self.mav.parse_buffer(data) or []
                self.per_datagram.append(len(got))
                self.msgs.extend(got)
            except TimeoutError:
                pass
            if self.peer and time.monotonic() >= next_hb:
                next_hb = time.monotonic() + 1.0
                self.send(mav.MAVLink_heartbeat_message(mav.MAV_TYPE_GCS, 8, 0, 0, 0, 3))

    def send(self, msg) -> None:
        self.sock.sendto(msg.pack(self.mav), self.peer)

    def command(self, cmd: int, *params: float) -> None:
        p = [*params, *([NAN] * (7 - len(params)))]
        self.send(mav.MAVLink_command_long_message(1, 1, cmd, 0, *p))

    def of(self, kind: str) -> list:
        return [m for m in list(self.msgs) if m.get_type() == kind]

    async def wait_for(self, what: str, pred, wall_s: float = 5.0) -> None:
        end = time.monotonic() + wall_s
        while not pred():
            if time.monotonic() > end:
                raise AssertionError(f"GCS: no {what} within {wall_s} s (wall)")
            await asyncio.sleep(0.01)

    def close(self) -> None:
        self._stop.set()
        self._thread.join(2.0)
        self.sock.close()


async def _collect(drone: Drone, name: str, into: list) -> None:
    async for m in drone.direct.subscribe_message(name):
        into.append(m)


async def test_gcs_link_sees_the_flight_and_is_answered_alone(tmp_path):
    gcs = ThreadGcs().start()
    ap = launch(LaunchOptions(lockstep=True, gcs=gcs.url))
    drone = Drone(math.inf, lockstep=True)
    api_acks: list = []
    api_imu: list = []
    try:
        await drone.connect(ap.mavsdk_url)
        tasks = [
            asyncio.create_task(_collect(drone, "COMMAND_ACK", api_acks)),
            asyncio.create_task(_collect(drone, "HIGHRES_IMU", api_imu)),
        ]
        await gcs.wait_for("heartbeat", lambda: gcs.of("HEARTBEAT"))
        await drone.wait_until_ready()
        await drone.arm()
        await drone.takeoff(3.0)
        # The GCS saw the flight: armed in Takeoff, and the climb. (Its thread may still be
        # reading what the vehicle sent before MAVSDK saw the takeoff end: wait, in wall time.)
        await gcs.wait_for(
            "armed Takeoff heartbeat",
            lambda: any(
                b.custom_mode == TAKEOFF_MODE and b.base_mode & 128 for b in gcs.of("HEARTBEAT")
            ),
        )
        await gcs.wait_for(
            "climb above 2.7 m",
            lambda: max((p.relative_alt for p in gcs.of("GLOBAL_POSITION_INT")), default=0) > 2_700,
        )
        await gcs.wait_for(
            "'Takeoff complete'",
            lambda: any("Takeoff complete" in s.text for s in gcs.of("STATUSTEXT")),
        )
        beats = gcs.of("HEARTBEAT")
        assert all(b.get_srcSystem() == 1 and b.get_srcComponent() == 1 for b in beats)
        # A command from the GCS: HIGHRES_IMU at 50 Hz. ACKed to the GCS, on its link only, and
        # the stream it asks for is the GCS link's (PX4 keeps a schedule per link).
        gcs.command(511, mav.MAVLINK_MSG_ID_HIGHRES_IMU, 20_000)
        await gcs.wait_for("ACK", lambda: [a for a in gcs.of("COMMAND_ACK") if a.command == 511])
        await drone.clock.sleep(1.0)  # 50 a second for the GCS; the API's rate is unchanged
        # The vehicle took the command at its own time, which after a wait can be one grant
        # (up to 0.25 s) ahead of the clock's: the rate is read from the messages' stamps.
        await gcs.wait_for("0.7 s of HIGHRES_IMU", lambda: _imu_span_s(gcs) >= 0.7)
        for t in tasks:
            t.cancel()
    finally:
        await drone.close()
        ap.stop()
        gcs.close()
    (ack,) = [a for a in gcs.of("COMMAND_ACK") if a.command == 511]
    assert ack.result == mav.MAV_RESULT_ACCEPTED
    assert (ack.target_system, ack.target_component) == (GCS_SYSID, 190)
    assert {a.command for a in gcs.of("COMMAND_ACK")} == {511}, "API answers stay on the API"
    # MAVSDK sends a 511 of its own (EXTENDED_SYS_STATE at 1 Hz, on Action enable), so the API
    # link may carry a 511 ACK: none of its ACKs may be addressed to the GCS.
    api_ack_fields = [json.loads(a.fields_json) for a in api_acks]
    assert api_ack_fields and all(f["target_system"] != GCS_SYSID for f in api_ack_fields)
    imu = gcs.of("HIGHRES_IMU")
    assert 49.0 <= (len(imu) - 1) / _imu_span_s(gcs) <= 51.0, "not 50 Hz"
    assert not api_imu


def _imu_span_s(gcs: ThreadGcs) -> float:
    """Sim seconds between the first and the last HIGHRES_IMU the GCS got."""
    imu = gcs.of("HIGHRES_IMU")
    return (imu[-1].time_usec - imu[0].time_usec) * 1e-6 if len(imu) >= 2 else 0.0


async def _fly(tmp_path: Path, gcs: ThreadGcs | None) -> bytes:
    """A short lockstep flight (take off, goto 8 m north, land); its truth.csv."""
    truth = tmp_path / "truth.csv"
    ap = launch(LaunchOptions(lockstep=True, seed=7, truth_log=truth, gcs=gcs and gcs.url))
    drone = Drone(math.inf, lockstep=True)
    try:
        await drone.connect(ap.mavsdk_url)
        if gcs is not None:  # a busy GCS: requests, a stream, and a LOCKSTEP grant of its own
            await gcs.wait_for("heartbeat", lambda: gcs.of("HEARTBEAT"))
            gcs.send(mav.MAVLink_param_request_list_message(1, 1))
            gcs.command(511, mav.MAVLINK_MSG_ID_ATTITUDE, 10_000)
            gcs.command(512, mav.MAVLINK_MSG_ID_AUTOPILOT_VERSION)
            gcs.send(mav.MAVLink_named_value_int_message(10**9, b"LOCKSTEP", 99))
        await drone.wait_until_ready()
        await drone.arm()
        await drone.takeoff(3.0)
        t = drone.tel
        lat = t.home_lat + 8.0 / M_PER_DEG_LAT
        await drone.goto(lat, t.home_lon, t.home_alt + 3.0, 0.0)
        await drone.wait_until(
            lambda: abs((t.lat - lat) * M_PER_DEG_LAT) < 0.3, 20.0, "at the goto target"
        )
        await drone.land()
        await drone.wait_until_disarmed()
    finally:
        await drone.close()
        ap.stop()
    return truth.read_bytes()


async def test_lockstep_truth_is_the_same_with_and_without_the_gcs(tmp_path):
    for name in ("alone", "gcs"):
        (tmp_path / name).mkdir()
    alone = await _fly(tmp_path / "alone", None)
    gcs = ThreadGcs().start()
    try:
        watched = await _fly(tmp_path / "gcs", gcs)
    finally:
        gcs.close()
    assert len(alone.splitlines()) > 500
    assert watched == alone, "the GCS link changed the flight"
    assert gcs.of("PARAM_VALUE") and gcs.of("AUTOPILOT_VERSION"), "the GCS was answered"
    assert not [m for m in gcs.of("NAMED_VALUE_INT") if m.value == 99], "its grant was ignored"
    stamps = [m.time_boot_ms for m in gcs.of("ATTITUDE")]
    assert stamps and max(stamps) < 120_000, "time never jumped to the GCS's grant"


CLI = [sys.executable, "-m", "sitl_harness.cli"]
A1 = "10.250546006300228,105.96175657854099"  # Table I's A1
A2 = "10.2503975401149,105.961759260749"  # Table I test 3's A2


async def test_cli_fly_with_a_gcs_watching(tmp_path):
    """``sitl-harness fly --gcs URL``: the harness flies, a GCS on the URL watches it live."""
    gcs = ThreadGcs().start()
    try:
        proc = await asyncio.create_subprocess_exec(
            *CLI, "fly", "--from", A1, "--to", A2, "--gcs", gcs.url, "--out",
            str(tmp_path / "run"), "--quiet", "--no-plots",
            stdout=asyncio.subprocess.PIPE, stderr=asyncio.subprocess.PIPE,
        )  # fmt: skip
        _out, err = await asyncio.wait_for(proc.communicate(), 120.0)
    finally:
        gcs.close()
    assert proc.returncode == 0, err.decode()[-2000:]
    beats = gcs.of("HEARTBEAT")
    assert any(b.base_mode & 128 for b in beats) and any(b.custom_mode == 0x00060000 for b in beats)
    lats = [p.lat * 1e-7 for p in gcs.of("GLOBAL_POSITION_INT")]
    assert lats and min(lats) < 10.2504 < max(lats), "the GCS saw the track from A1 to A2"


@pytest.mark.parametrize(
    ("extra", "message"),
    [
        (["--gcs", "tcp:1.2.3.4"], "--gcs: bad connection 'tcp:1.2.3.4'"),
        (["--gcs", "udpout:8.8.8.8:14550"], "--gcs: connection 'udpout:8.8.8.8:14550' is not on"),
        (
            ["--gcs", "udpout:127.0.0.1:14550", "--connect", "udpin://0.0.0.0:14540"],
            "--gcs only applies to the bundled fake autopilot",
        ),
    ],
)
def test_cli_gcs_bad_input(tmp_path, extra, message):
    proc = subprocess.run([*CLI, "fly", "--from", A1, "--to", A2, *extra], cwd=tmp_path,
                          capture_output=True, text=True, timeout=60)  # fmt: skip
    assert proc.returncode == 2
    assert proc.stderr.count("\n") == 1 and message in proc.stderr, proc.stderr
    assert not list(tmp_path.iterdir()), "nothing started"


def test_fake_autopilot_gcs_bad_input():
    proc = subprocess.run([sys.executable, "-m", "fake_autopilot", "--gcs", "udpin:127.0.0.1:x"],
                          capture_output=True, text=True, timeout=30)  # fmt: skip
    assert proc.returncode == 2
    assert proc.stderr == (
        "fake-autopilot: error: --gcs: bad connection 'udpin:127.0.0.1:x': port 'x' is not a "
        "number\n"
    )


async def test_a_transfer_from_the_gcs_is_re_requested_on_the_gcs_link_only():
    """A mission upload the GCS starts and then leaves: the vehicle's re-requests (every 0.25 s
    of sim time, granted by the API link) go to the GCS, none to the API link."""
    gcs = ThreadGcs().start()
    ap = launch(LaunchOptions(lockstep=True, gcs=gcs.url))
    drone = Drone(math.inf, lockstep=True, pipeline=False)  # sync(): a no-time barrier
    api_requests: list = []
    try:
        await drone.connect(ap.mavsdk_url)
        task = asyncio.create_task(_collect(drone, "MISSION_REQUEST_INT", api_requests))
        await gcs.wait_for("heartbeat", lambda: gcs.of("HEARTBEAT"))
        gcs.send(mav.MAVLink_mission_count_message(1, 1, 2, 0))
        await gcs.wait_for("first request", lambda: gcs.of("MISSION_REQUEST_INT"))
        await drone.clock.sleep(1.1)  # sim time for four re-requests
        await gcs.wait_for("re-requests", lambda: len(gcs.of("MISSION_REQUEST_INT")) >= 5)
        await drone.clock.sync()
        task.cancel()
        assert [r.seq for r in gcs.of("MISSION_REQUEST_INT")][:5] == [0] * 5
        assert api_requests == [], "the API link got the GCS's transfer"
    finally:
        await drone.close()
        ap.stop()
        gcs.close()


def test_free_running_the_gcs_link_is_sent_every_step_not_when_a_datagram_fills():
    """``fake-autopilot --gcs`` at real time, no harness: the GCS gets its frames as the API
    link does, flushed with each step (a few messages a datagram), not held back until
    1,400 bytes have piled up (some 25 messages, a quarter of a second at 1x)."""
    gcs = ThreadGcs().start()
    ap = launch(LaunchOptions(sim_speed=1.0, gcs=gcs.url))
    try:
        deadline = time.monotonic() + 5.0
        while len(gcs.of("GLOBAL_POSITION_INT")) < 10:
            assert time.monotonic() < deadline, "no telemetry on the GCS link"
            time.sleep(0.05)
        # What one step sends (up to ~11 when several streams fall due together); a datagram
        # filled to 1,400 bytes holds 24-29 of these messages.
        assert max(gcs.per_datagram) <= 15, gcs.per_datagram
    finally:
        ap.stop()
        gcs.close()
