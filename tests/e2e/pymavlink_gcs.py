"""A minimal pymavlink ground station for the fake autopilot's wire-level tests."""

from __future__ import annotations

import contextlib
import os
import socket
import time
from collections.abc import Iterator

os.environ["MAVLINK20"] = "1"
from pymavlink.dialects.v20 import common as mav

NAN = float("nan")


@contextlib.contextmanager
def connected(options, cls: type | None = None, first_heartbeat_s: float = 3.0) -> Iterator:
    """A fake autopilot launched with ``options`` and a ``cls`` GCS (default ``Gcs``) that has
    said hello and heard its first HEARTBEAT."""
    from fake_autopilot.launcher import launch

    with launch(options) as ap:
        g = (cls or Gcs)(ap.port)
        g.heartbeat()
        g.recv(first_heartbeat_s, "HEARTBEAT")
        try:
            yield g
        finally:
            g.close()


class Gcs:
    """A minimal ground station: sysid 245 / compid 190, like MAVSDK."""

    def __init__(self, port: int, sysid: int = 245, compid: int = 190) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.settimeout(0.05)
        self.addr = ("127.0.0.1", port)
        self.mav = mav.MAVLink(None, srcSystem=sysid, srcComponent=compid)
        self.mav.robust_parsing = True
        self.pending: list = []

    def send(self, msg) -> None:
        self.sock.sendto(msg.pack(self.mav), self.addr)

    def heartbeat(self) -> None:
        self.send(mav.MAVLink_heartbeat_message(mav.MAV_TYPE_GCS, 8, 0, 0, 0, 3))

    def recv(self, wall_s: float = 2.0, kind: str | None = None, pred=lambda m: True) -> list:
        """Every message until ``kind`` matching ``pred`` arrives (it is last), or timeout.
        Frames after it in the same datagram are kept for the next call."""
        out, end = [], time.monotonic() + wall_s
        while time.monotonic() < end:
            if not self.pending:
                try:
                    data = self.sock.recv(65535)
                except TimeoutError:
                    self.heartbeat()
                    continue
                self.pending.extend(self.mav.parse_buffer(data) or [])
            while self.pending:
                m = self.pending.pop(0)
                out.append(m)
                if kind and m.get_type() == kind and pred(m):
                    return out
        if kind:
            raise AssertionError(f"no {kind} within {wall_s} s")
        return out

    def command(self, cmd: int, *params: float, wall_s: float = 2.0, resend_s: float = 0.0):
        """COMMAND_LONG (missing params NaN) and its ACK within ``wall_s``; with ``resend_s``,
        re-sent that often as a GCS retries (a datagram may be dropped by a full buffer)."""
        p = [*params, *([NAN] * (7 - len(params)))]
        msg = mav.MAVLink_command_long_message(1, 1, cmd, 0, *p)
        end = time.monotonic() + wall_s
        while resend_s > 0 and time.monotonic() + resend_s < end:
            self.send(msg)
            try:
                return self.recv(resend_s, "COMMAND_ACK", lambda m: m.command == cmd)[-1]
            except AssertionError:
                continue
        self.send(msg)
        return self.recv(end - time.monotonic(), "COMMAND_ACK", lambda m: m.command == cmd)[-1]

    def close(self) -> None:
        self.sock.close()
