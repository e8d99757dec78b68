"""The fake's MAVLink link numbers its frames like PX4: one sequence per link, wrapping at 256,
a frame lost to a link fault leaving its gap."""

from __future__ import annotations

import socket

from fake_autopilot.link import Endpoint, LinkFaults, MavlinkLink
from fake_autopilot.mavlink import mav


def _received(sock: socket.socket) -> list[tuple[int, int]]:
    """(sequence number, the frame's own count in its value) of every frame received."""
    parser = mav.MAVLink(None)
    got = []
    sock.settimeout(0.2)
    try:
        while True:
            for m in parser.parse_buffer(sock.recv(65535)) or []:
                got.append((m.get_seq(), m.value))
    except TimeoutError:
        return got


def _send_counted(n: int, faults: LinkFaults | None = None) -> list[tuple[int, int]]:
    """Send frames 0..n-1 (each carrying its count) on a link to a local socket; what came."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as gcs:
        gcs.bind(("127.0.0.1", 0))
        port = gcs.getsockname()[1]
        link = MavlinkLink(Endpoint.parse(f"udpout:127.0.0.1:{port}"), faults=faults)
        try:
            for i in range(n):
                link.send(mav.MAVLink_named_value_int_message(i, b"N", i), 0.0)
            link.flush()  # frames batched into a few datagrams: the receive buffer holds them
        finally:
            link.close()
        return _received(gcs)


def test_frames_count_up_and_wrap_at_256():
    assert [seq for seq, _ in _send_counted(300)] == [i % 256 for i in range(300)]


def test_a_frame_lost_to_the_link_leaves_its_gap():
    got = _send_counted(100, LinkFaults(loss_pct=50.0))
    assert 20 < len(got) < 80  # about half lost
    # Each frame keeps the number it was sent with: the dropped ones leave their gaps.
    assert all(seq == count % 256 for seq, count in got), got
