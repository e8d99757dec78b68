"""The fake autopilot survives any input: a seeded, bounded fuzz over the real process.

Every command id it handles and every message type it parses is sent with NaN, +-inf, 0,
float32 extremes, huge integers and the poles in every field; then a flood and non-MAVLink
bytes. Afterwards the process must be alive, still send heartbeats, and still fly (arm, take
off, reach the takeoff altitude). Deterministic (one seed) and a few seconds of wall time.
"""

from __future__ import annotations

import contextlib
import csv
import itertools
import math
import random
import struct
import time
from pathlib import Path

import pytest
from pymavlink_gcs import Gcs, mav

from fake_autopilot.launcher import LaunchedAutopilot, LaunchOptions, launch

SEED = 20261215
SPEED = 10.0
NAN, INF = float("nan"), float("inf")
F32_MAX = struct.unpack("<f", b"\xff\xff\x7f\x7f")[0]
F32_TINY = struct.unpack("<f", b"\x01\x00\x00\x00")[0]  # the smallest subnormal

# Every MAV_CMD the fake answers (PX4's ids), plus ids it does not know.
COMMANDS = (20, 21, 22, 34, 176, 178, 179, 185, 192, 246, 400, 420, 511, 512, 520, 0, 31337,
            65535)  # fmt: skip
HOSTILE = (
    NAN, INF, -INF, 0.0, -0.0, 1.0, -1.0, 0.5, 4.0, 6.0, 90.0, -90.0, 180.0, -180.0,
    F32_TINY, F32_MAX, -F32_MAX, 21196.0, 2.0**31, -(2.0**31),
)  # fmt: skip
INT32 = (0, 1, -1, 2**31 - 1, -(2**31), 900_000_000, -900_000_000, 1_800_000_000, -1_800_000_000)
POLES = [(lat, lon) for lat in (90.0, -90.0) for lon in (0.0, 180.0, -180.0)]
PARAM_NAMES = (b"MIS_TAKEOFF_ALT", b"SYS_FAILURE_EN", b"EKF2_NOAID_TOUT", b"SIM_LINK_LOSS")
# Values no parameter accepts, whatever type they claim (as REAL32 or bytewise INT32).
BAD_PARAM_VALUES = (NAN, INF, -INF, F32_MAX, -F32_MAX)

MAV_GPS_UNIT, FIX_3D, IN_AIR, ON_GROUND = 4, 3, 2, 1
GPOS, EXT_STATE, GPS_RAW, HOME = 33, 245, 24, 242


def _command_long(cmd: int, p: list[float]):
    return mav.MAVLink_command_long_message(1, 1, cmd, 0, *p)


def _command_int(cmd: int, p: list[float], x: int, y: int):
    return mav.MAVLink_command_int_message(1, 1, 0, cmd, 0, 0, *p[:4], x, y, p[6])


def sweep() -> list:
    """Each hostile value in each param of each command, the others 0 or NaN; the poles."""
    out = []
    for cmd, base, i, v in itertools.product(COMMANDS, (0.0, NAN), range(7), HOSTILE):
        p = [base] * 7
        p[i] = v
        out.append(_command_long(cmd, p))
    for cmd, (lat, lon), alt, use_current in itertools.product(
        (34, 179, 192), POLES, (0.0, 1.0, F32_MAX, NAN), (0.0, 1.0)
    ):
        out.append(_command_long(cmd, [use_current, 0.0, 0.0, 0.0, lat, lon, alt]))
        out.append(_command_int(cmd, [use_current, 0, 0, 0, 0, 0, alt], int(lat * 1e7), 0))
    for cmd, x, y in itertools.product(COMMANDS, INT32, INT32):
        out.append(_command_int(cmd, [0.0, 0.0, 0.0, 0.0, 0, 0, 10.0], x, y))
    return out


def _hostile(rng: random.Random) -> float:
    return rng.choice(HOSTILE) if rng.random() < 0.8 else rng.uniform(-1e4, 1e4)


def random_message(rng: random.Random):
    """One message of a type the fake parses, every field drawn from the hostile pools."""
    h = lambda: _hostile(rng)  # noqa: E731
    kind = rng.randrange(10)
    tgt = rng.choice((0, 1, 1, 1, 255))
    comp = rng.choice((0, 1, 1, 190))
    if kind == 0:
        return mav.MAVLink_command_long_message(
            tgt, comp, rng.choice(COMMANDS), rng.randrange(256), *(h() for _ in range(7))
        )
    if kind == 1:
        return mav.MAVLink_command_int_message(
            tgt, comp, rng.randrange(256), rng.choice(COMMANDS), 0, 0, h(), h(), h(), h(),
            rng.choice(INT32), rng.choice(INT32), h(),
        )  # fmt: skip
    if kind == 2:
        return mav.MAVLink_set_position_target_local_ned_message(
            0, tgt, comp, rng.choice((0, 1, 7, 8, 9, 12, 255)), rng.randrange(65536),
            *(h() for _ in range(11)),
        )  # fmt: skip
    if kind == 3:
        return mav.MAVLink_set_position_target_global_int_message(
            0, tgt, comp, rng.choice((0, 3, 5, 6, 10, 11, 255)), rng.randrange(65536),
            rng.choice(INT32), rng.choice(INT32), *(h() for _ in range(9)),
        )  # fmt: skip
    if kind == 4:
        return mav.MAVLink_set_attitude_target_message(
            0, tgt, comp, rng.randrange(256), [h() for _ in range(4)], h(), h(), h(), h()
        )
    if kind == 5:
        name = rng.choice((*PARAM_NAMES, rng.randbytes(16), rng.randbytes(3) + b"\x00xyz"))
        value = rng.choice(BAD_PARAM_VALUES) if name in PARAM_NAMES else h()
        return mav.MAVLink_param_set_message(tgt, comp, name, value, rng.randrange(256))
    if kind == 6:
        name = rng.choice((*PARAM_NAMES, rng.randbytes(16)))
        return mav.MAVLink_param_request_read_message(
            tgt, comp, name, rng.choice((-32768, -1, 0, 46, 47, 32767))
        )
    if kind == 7:
        return mav.MAVLink_ping_message(
            rng.choice((0, 2**64 - 1)), rng.choice((0, 2**32 - 1)), tgt, comp
        )
    if kind == 8:
        return mav.MAVLink_set_mode_message(
            tgt, rng.randrange(256), rng.choice((*INT32, 0x01030000, 0x04040000)) & 0xFFFFFFFF
        )
    return mav.MAVLink_heartbeat_message(
        rng.randrange(256), rng.randrange(256), rng.randrange(256), rng.choice(INT32) & 0xFFFFFFFF,
        rng.randrange(256), rng.randrange(256),
    )  # fmt: skip


def setpoint(rng: random.Random):
    """A hostile offboard setpoint of a kind MAVSDK sends (targets the vehicle)."""
    h = lambda: _hostile(rng)  # noqa: E731
    kind = rng.randrange(3)
    if kind == 0:
        return mav.MAVLink_set_position_target_local_ned_message(
            0, 1, 1, rng.choice((1, 7, 8, 9, 12)), rng.randrange(4096), *(h() for _ in range(11))
        )
    if kind == 1:
        return mav.MAVLink_set_position_target_global_int_message(
            0, 1, 1, rng.choice((0, 3, 5, 6, 10, 11)), rng.randrange(4096),
            rng.choice(INT32), rng.choice(INT32), *(h() for _ in range(9)),
        )  # fmt: skip
    return mav.MAVLink_set_attitude_target_message(
        0, 1, 1, rng.randrange(256), [h() for _ in range(4)], h(), h(), h(), h()
    )


def junk(rng: random.Random, gcs: Gcs) -> bytes:
    """Bytes that are not (all) MAVLink: noise, truncated and corrupted frames, v1 frames."""
    frame = gcs.mav.heartbeat_encode(mav.MAV_TYPE_GCS, 8, 0, 0, 0, 3).pack(gcs.mav)
    kind = rng.randrange(6)
    if kind == 0:
        return rng.randbytes(rng.randrange(1, 1400))
    if kind == 1:
        return frame[: rng.randrange(1, len(frame))]
    if kind == 2:
        bad = bytearray(frame)
        bad[rng.randrange(len(bad))] ^= 1 << rng.randrange(8)
        return bytes(bad)
    if kind == 3:
        return b"\xfd\xff" + rng.randbytes(rng.randrange(300))  # a start byte, a lie of a length
    if kind == 4:
        return b"\xfe\x09" + rng.randbytes(15)  # MAVLink 1 framing, garbage payload
    return b"\xfd" * rng.randrange(1, 2000)


def send_paced(
    ap: LaunchedAutopilot, gcs: Gcs, msgs: list, per_datagram: int = 25, pause_s: float = 0.0
) -> None:
    """Pack ``msgs`` several to a datagram (``pause_s`` wall apart); after every few datagrams
    wait for a PING echo, so the fake has handled them all (none lost to a full buffer)."""
    for k, start in enumerate(range(0, len(msgs), per_datagram)):
        gcs.heartbeat()
        batch = msgs[start : start + per_datagram]
        gcs.sock.sendto(b"".join(m.pack(gcs.mav) for m in batch), gcs.addr)
        time.sleep(pause_s)
        if k % 8 == 7:
            sync(ap, gcs, k)
    sync(ap, gcs, 1 << 20)


def sync(ap: LaunchedAutopilot, gcs: Gcs, seq: int, wall_s: float = 5.0) -> None:
    """Until the fake echoes PING ``seq``: it has handled everything sent before. Re-sent every
    0.5 s, as a GCS retries (after a flood the socket buffer may drop a datagram)."""
    end = time.monotonic() + wall_s
    while time.monotonic() < end:
        gcs.send(mav.MAVLink_ping_message(seq, seq, 0, 0))
        with contextlib.suppress(AssertionError):
            gcs.recv(0.5, "PING", lambda m: m.seq == seq and m.target_system == 245)
            return
    assert ap.alive(), f"the fake autopilot died: {ap.stderr_text()}"
    raise AssertionError(f"no PING echo within {wall_s} s")


def wait_for(gcs: Gcs, kind: str, pred, wall_s: float) -> object:
    return gcs.recv(wall_s, kind, pred)[-1]


def set_failure_injection(gcs: Gcs, on: bool) -> None:
    wire = struct.unpack("<f", struct.pack("<i", int(on)))[0]
    gcs.send(mav.MAVLink_param_set_message(1, 1, b"SYS_FAILURE_EN", wire, 6))
    wait_for(gcs, "PARAM_VALUE", lambda m: m.param_id == "SYS_FAILURE_EN", 2.0)


def fly_again(gcs: Gcs) -> None:
    """Land whatever the fuzz left, restore the streams it may have turned off, and fly."""
    for msg_id in (GPOS, EXT_STATE, GPS_RAW, HOME):
        assert gcs.command(511, msg_id, 0).result == mav.MAV_RESULT_ACCEPTED  # default rate
    set_failure_injection(gcs, True)
    assert gcs.command(420, MAV_GPS_UNIT, 0).result == mav.MAV_RESULT_ACCEPTED  # GPS fault off
    set_failure_injection(gcs, False)
    gcs.command(400, 0.0, 21196.0)  # forced disarm, wherever it is
    wait_for(gcs, "EXTENDED_SYS_STATE", lambda m: m.landed_state == ON_GROUND, 20.0)
    wait_for(gcs, "GPS_RAW_INT", lambda m: m.fix_type >= FIX_3D, 10.0)
    wait_for(gcs, "GLOBAL_POSITION_INT", lambda m: True, 20.0)
    deadline = time.monotonic() + 20.0
    while True:
        gcs.command(176, 1.0, 4.0, 3.0)  # Hold: Offboard, where the fuzz may have left it, arms
        gcs.send(_command_long(400, [1.0, *[NAN] * 6]))  # only with fresh setpoints (as PX4)
        msgs = gcs.recv(2.0, "COMMAND_ACK", lambda m: m.command == 400)
        if msgs[-1].result == mav.MAV_RESULT_ACCEPTED:
            break
        texts = [m.text for m in msgs + gcs.recv(0.3) if m.get_type() == "STATUSTEXT"]
        assert time.monotonic() < deadline, f"the fake no longer arms: {texts}"
    assert gcs.command(22).result == mav.MAV_RESULT_ACCEPTED
    # MIS_TAKEOFF_ALT is 2.5 m: the fuzz only sent values no parameter accepts.
    pos = wait_for(gcs, "GLOBAL_POSITION_INT", lambda m: abs(m.relative_alt - 2500) < 300, 20.0)
    assert abs(pos.relative_alt - 2500) < 300
    hb = wait_for(gcs, "HEARTBEAT", lambda m: m.get_srcSystem() == 1, 3.0)
    assert hb.base_mode & 128, "armed"


def check_truth(path: Path) -> None:
    """The physics never went non-finite, and hostile setpoints were flown in Offboard."""
    with path.open(newline="") as f:
        rows = list(csv.DictReader(f))
    modes = {r["mode"] for r in rows}
    assert "Offboard" in modes, f"hostile setpoints never reached the physics: {modes}"
    for r in rows:
        for col in ("lat", "lon", "alt", "n", "e", "d", "vn", "ve", "vd", "roll", "yaw"):
            assert math.isfinite(float(r[col])), f"t={r['t']}: {col} = {r[col]}"


@pytest.mark.timeout(180)
def test_fake_autopilot_survives_hostile_input(tmp_path):
    rng = random.Random(SEED)
    truth = tmp_path / "truth.csv"
    with launch(LaunchOptions(sim_speed=SPEED, seed=SEED, truth_log=truth)) as ap:
        gcs = Gcs(ap.port)
        try:
            wait_for(gcs, "HEARTBEAT", lambda m: True, 5.0)
            wait_for(gcs, "GPS_RAW_INT", lambda m: m.fix_type >= FIX_3D, 10.0)
            set_failure_injection(gcs, True)  # so MAV_CMD_INJECT_FAILURE is fuzzed too
            # 1. Every command, every param, every hostile value; the poles.
            send_paced(ap, gcs, sweep())
            assert ap.alive(), ap.stderr_text()
            # 2. Every parsed message type, hostile fields, random senders.
            msgs = []
            for _ in range(4000):
                gcs.mav.srcSystem = rng.choice((0, 1, 245, 255))
                msgs.append(random_message(rng))
            gcs.mav.srcSystem = 245
            send_paced(ap, gcs, msgs)
            assert ap.alive(), ap.stderr_text()
            # 3. Offboard in the air with hostile setpoints (what reaches the physics).
            fly_again(gcs)
            msgs = []
            for i in range(1500):
                msgs.append(setpoint(rng))
                if i % 20 == 19:
                    msgs.append(_command_long(176, [1.0, 6.0, 0, 0, 0, 0, 0]))
            send_paced(ap, gcs, msgs, per_datagram=3, pause_s=0.004)  # some 30 s of sim time
            assert ap.alive(), ap.stderr_text()
            # 4. A flood and non-MAVLink bytes, as fast as the socket takes them.
            end = time.monotonic() + 2.0
            while time.monotonic() < end:
                for _ in range(50):
                    with contextlib.suppress(OSError):  # a full buffer: the flood works
                        gcs.sock.sendto(junk(rng, gcs), gcs.addr)
            gcs.sock.sendto(b"", gcs.addr)
            gcs.sock.sendto(rng.randbytes(65000), gcs.addr)
            flood_end = time.monotonic()
            sync(ap, gcs, 1 << 21, wall_s=20.0)
            print(f"flood handled {time.monotonic() - flood_end:.2f} s after it ended")
            wait_for(gcs, "HEARTBEAT", lambda m: m.get_srcSystem() == 1, 5.0)
            # 5. Alive, still talking, still flying.
            fly_again(gcs)
            assert ap.alive(), ap.stderr_text()
        finally:
            gcs.close()
        assert "Traceback" not in ap.stderr_text(), ap.stderr_text()
    check_truth(truth)
