"""The fake's MAVLink link numbers its frames like PX4: one sequence per link, wrapping at 256,
a frame lost to a link fault leaving its gap."""

from __future__ import annotations

import socket

from fake_autopilot.link import Endpoint, LinkFaults, MavlinkLink
from fake_autopilot.mavlink import mav


def _received_seqs(sock: socket.socket) -> list[int]:
    parser = mav.MAVLink(None)
    seqs = []
    sock.settimeout(0.2)
    try:
        while True:
            for m in parser.parse_buffer(sock.recv(65535)) or []:
                seqs.append(m.get_seq())
    except TimeoutError:
        return seqs


def _link_to(sock: socket.socket, faults: LinkFaults | None = None) -> MavlinkLink:
    port = sock.getsockname()[1]
    return MavlinkLink(Endpoint.parse(f"udpout:127.0.0.1:{port}"), faults=faults)


def test_frames_count_up_and_wrap_at_256():
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as gcs:
        gcs.bind(("127.0.0.1", 0))
        link = _link_to(gcs)
        try:
            for i in range(300):
                link.send(mav.MAVLink_named_value_int_message(i, b"N", i), 0.0)
            link.flush()  # frames batched into a few datagrams: the receive buffer holds them
        finally:
            link.close()
        assert _received_seqs(gcs) == [i % 256 for i in range(300)]


def test_a_frame_lost_to_the_link_leaves_its_gap():
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as gcs:
        gcs.bind(("127.0.0.1", 0))
        link = _link_to(gcs, LinkFaults(loss_pct=50.0))
        try:
            for i in range(100):
                link.send(mav.MAVLink_named_value_int_message(i, b"N", i), 0.0)
            link.flush()  # frames batched into a few datagrams: the receive buffer holds them
        finally:
            link.close()
        got = _received_seqs(gcs)
        assert 20 < len(got) < 80 and got == sorted(got) and len(set(got)) == len(got)
        assert got[-1] >= 90  # the numbers run on through the frames that were dropped
