"""The fake's side of the grant protocol on the wire (docs/lockstep.md), with a plain pymavlink
socket and no MAVSDK: a grant runs to its target and ends with its marker; asked for a tick
period, the fake ticks at each multiple of it that a grant passes before its end, after
everything the steps up to then sent.

Real parts: the fake-autopilot process in lockstep, UDP.
"""

from __future__ import annotations

import socket
from collections.abc import Iterator

import pytest

from fake_autopilot.launcher import LaunchOptions, launch
from fake_autopilot.lockstep import NAME, TICK_NAME
from fake_autopilot.mavlink import mav

pytestmark = pytest.mark.sitl


class Wire:
    """A GCS socket talking to a lockstep fake: ``grant`` returns what came, in order."""

    def __init__(self, port: int) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.settimeout(5.0)
        self.peer = ("127.0.0.1", port)
        self.mav = mav.MAVLink(None, srcSystem=245, srcComponent=190)
        self.k = 0
        self.send(mav.MAVLink_heartbeat_message(6, 8, 0, 0, 0, 4))

    def send(self, msg) -> None:
        self.sock.sendto(msg.pack(self.mav), self.peer)

    def tick_period(self, period_ms: int) -> None:
        self.send(mav.MAVLink_named_value_int_message(0, TICK_NAME, period_ms))

    def grant(self, target_ms: int) -> list:
        """Grant to ``target_ms``; every message up to and including its marker."""
        self.k += 1
        self.send(mav.MAVLink_named_value_int_message(target_ms, NAME, self.k))
        got = []
        while True:
            for m in self.mav.parse_buffer(self.sock.recv(65535)) or []:
                got.append(m)
                if _named(m) == NAME.decode() and m.value == self.k:
                    return got


def _named(m) -> str | None:
    if m.get_msgId() != mav.MAVLINK_MSG_ID_NAMED_VALUE_INT:
        return None
    name = m.name if isinstance(m.name, str) else m.name.decode()
    return name.rstrip("\x00")


@pytest.fixture
def wire() -> Iterator[Wire]:
    with launch(LaunchOptions(lockstep=True, seed=1, exit_after_gcs_loss_s=0.0)) as fake:
        w = Wire(fake.port)
        try:
            yield w
        finally:
            w.sock.close()


def test_a_grant_ticks_at_each_period_before_its_marker(wire):
    wire.grant(0)  # the fake is there (a grant of no time: its marker alone)
    wire.tick_period(50)
    got = wire.grant(250)
    ticks = [m for m in got if _named(m) == TICK_NAME.decode()]
    # 250 Hz steps (4 ms): the first step at or past each multiple of 50 ms; the end's is the
    # marker's own.
    assert [m.time_boot_ms for m in ticks] == [52, 100, 152, 200]
    assert all(m.value == wire.k for m in ticks)
    assert got[-1].time_boot_ms == 252
    # Everything the steps up to a tick sent comes before it, nothing of a later step does.
    t_tick = 0
    for m in got:
        if _named(m) == TICK_NAME.decode():
            t_tick = m.time_boot_ms
        elif m.get_type() == "ATTITUDE":
            assert m.time_boot_ms > t_tick, (m.time_boot_ms, t_tick)
    stamps = [m.time_boot_ms for m in got if m.get_type() == "ATTITUDE"]
    assert stamps and max(stamps) <= 252
    for tick in ticks:  # each period's attitude precedes its tick
        before = [m.time_boot_ms for m in got[: got.index(tick)] if m.get_type() == "ATTITUDE"]
        assert before and max(before) <= tick.time_boot_ms


def test_no_ticks_unless_asked_and_none_once_stopped(wire):
    wire.grant(0)
    assert not [m for m in wire.grant(250) if _named(m) == TICK_NAME.decode()]
    wire.tick_period(100)
    assert [m.time_boot_ms for m in wire.grant(600) if _named(m) == TICK_NAME.decode()] == [
        300,
        400,
        500,
    ]
    wire.tick_period(0)
    assert not [m for m in wire.grant(1000) if _named(m) == TICK_NAME.decode()]
