"""fake_autopilot/frames.py: a Frame packs to pymavlink's bytes, signed or not, at any seq."""

from __future__ import annotations

import random

import pytest

from fake_autopilot.frames import Frame, x25_crc
from fake_autopilot.mavlink import mav


def _link(sign: bool) -> mav.MAVLink:
    link = mav.MAVLink(None, srcSystem=1, srcComponent=1)
    if sign:
        link.signing.secret_key = bytes(range(32))
        link.signing.sign_outgoing = True
        link.signing.timestamp = 123_456_789
    return link


GPI = mav.MAVLink_global_position_int_message
CASES = [
    (mav.MAVLink_attitude_message, (1000, 0.1, -0.2, 3.1, 0.01, 0.0, -0.03)),
    (mav.MAVLink_attitude_message, (0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)),  # all zeros: 1 byte kept
    (GPI, (52, -338_123_456, 1_512_345_678, 5000, 0, 0, 0, 0, 0)),
    (GPI, (2**32 - 1, 2**31 - 1, -(2**31), 1, 2, -3, 4, -5, 35999)),
]


@pytest.mark.parametrize("sign", [False, True])
@pytest.mark.parametrize(("cls", "fields"), CASES)
def test_a_frame_is_pymavlinks_frame(cls, fields, sign):
    ours, theirs = _link(sign), _link(sign)
    for seq in (0, 1, 200, 255):
        ours.seq = theirs.seq = seq
        assert Frame.of(cls, *fields).pack(ours) == cls(*fields).pack(theirs)
    assert ours.signing.timestamp == theirs.signing.timestamp  # the same signatures used


def test_named_value_int_fields_go_in_wire_order():
    """NAMED_VALUE_INT's constructor takes (time, name, value); the wire is (time, value, name)."""
    ours, theirs = _link(False), _link(False)
    frame = Frame.of(mav.MAVLink_named_value_int_message, 250, 7, b"LOCKSTEP").pack(ours)
    assert frame == mav.MAVLink_named_value_int_message(250, b"LOCKSTEP", 7).pack(theirs)
    parsed = mav.MAVLink(None).parse_char(frame)
    assert (parsed.time_boot_ms, parsed.name, parsed.value) == (250, "LOCKSTEP", 7)


def test_x25_crc_is_mavlinks():
    rng = random.Random(5)
    for n in (0, 1, 17, 280):
        data = bytes(rng.randrange(256) for _ in range(n))
        assert x25_crc(data) == mav.x25crc(data).crc
