"""MAVLink 2 frames of the fake's most frequent messages, packed by compiled code.

A ``Frame`` is a message as its id, CRC extra and payload; ``pack(mav)`` makes the frame as
pymavlink's ``MAVLink_message.pack`` does for the link ``mav`` (its sequence number, system
and component ids, signing), byte for byte: the payload's trailing zeros dropped (MAVLink 2,
at least one byte kept), the header, the X.25 CRC with the CRC extra, the signature if the link
signs. The link sends it as any message (``link.MavlinkLink.send``). Compiled
(``fake_autopilot/native.py``), it costs a fraction of a pymavlink message, whose constructor,
header object and CRC run as Python: the 20 Hz ATTITUDE and GLOBAL_POSITION_INT and the
lockstep's ticks and markers go this way (``Frame.of``).

Ids, CRC extras and payload layouts are pymavlink's (its message classes), not written again.
"""

from __future__ import annotations

import hashlib
import struct
from typing import Any

MAVLINK_IFLAG_SIGNED = 0x01
_HEADER = struct.Struct("<BBBBBBBHB")
_CRC = struct.Struct("<H")
_SIGN_STAMP = struct.Struct("<BQ")


def x25_crc(data: bytes, crc: int = 0xFFFF) -> int:
    """MAVLink's CRC-16/MCRF4XX of ``data``, continuing from ``crc``."""
    for b in data:
        tmp = b ^ (crc & 0xFF)
        tmp = (tmp ^ (tmp << 4)) & 0xFF
        crc = ((crc >> 8) ^ (tmp << 8) ^ (tmp << 3) ^ (tmp >> 4)) & 0xFFFF
    return crc


class Frame:
    """One message to send: pymavlink's ``id``, ``crc_extra`` and packed payload."""

    def __init__(self, msg_id: int, crc_extra: int, payload: bytes) -> None:
        self.msg_id = msg_id
        self.crc_extra = crc_extra
        self.payload = payload

    @staticmethod
    def of(cls: Any, *fields: Any) -> Frame:
        """The message of pymavlink class ``cls`` with ``fields`` in wire order (its
        ``unpacker``'s, which for most messages is its constructor's)."""
        return Frame(cls.id, cls.crc_extra, cls.unpacker.pack(*fields))

    def pack(self, mav: Any) -> bytes:
        """The frame as pymavlink's ``MAVLink_message.pack(mav)`` makes it."""
        payload = self.payload
        n = len(payload)
        while n > 1 and payload[n - 1] == 0:
            n -= 1
        if n < len(payload):
            payload = payload[:n]
        signing = mav.signing
        signed = bool(signing.sign_outgoing)
        msg_id = self.msg_id
        header = _HEADER.pack(
            0xFD, n, MAVLINK_IFLAG_SIGNED if signed else 0, 0, mav.seq,
            mav.srcSystem, mav.srcComponent, msg_id & 0xFFFF, msg_id >> 16,
        )  # fmt: skip
        crc = x25_crc(header[1:])
        crc = x25_crc(payload, crc)
        crc = x25_crc(bytes((self.crc_extra,)), crc)
        frame = header + payload + _CRC.pack(crc)
        if signed:
            frame += _SIGN_STAMP.pack(signing.link_id, signing.timestamp)[:7]
            h = hashlib.new("sha256")
            h.update(signing.secret_key)
            h.update(frame)
            frame += h.digest()[:6]
            signing.timestamp += 1
        return frame
