"""``--connect URL``: MAVSDK connection URLs checked before anything starts, and the probe that
a listening port is free."""

from __future__ import annotations

import errno
import re
import socket
from dataclasses import dataclass
from pathlib import Path

from .usage import UsageError

__all__ = ["LOOPBACK", "ConnectUrl", "check_port_free", "parse_connect_url"]


_URL_RE = re.compile(r"^(?P<scheme>[a-z_]+)://(?P<rest>.*)$")


_NET_SCHEMES = ("udpin", "udpout", "udp", "tcpin", "tcpout", "tcp")


_LISTEN_SCHEMES = ("udpin", "udp", "tcpin")


_SERIAL_SCHEMES = ("serial", "serial_flowcontrol")


LOOPBACK = "127.0.0.1"


@dataclass(frozen=True)
class ConnectUrl:
    url: str
    scheme: str
    host: str = ""
    port: int = 0
    device: str = ""

    @property
    def listens(self) -> bool:
        return self.scheme in _LISTEN_SCHEMES

    @property
    def udp(self) -> bool:
        return self.scheme.startswith("udp")


def parse_connect_url(url: str) -> ConnectUrl:
    """Check a MAVSDK connection URL's syntax (``udpin://HOST:PORT``, ``udpout://HOST:PORT``,
    ``tcpin://``, ``tcpout://``, ``serial:///dev/X[:BAUD]``); raises :class:`UsageError`."""
    m = _URL_RE.match(url.strip())
    hint = (
        "expected udpin://HOST:PORT, udpout://HOST:PORT, tcpout://HOST:PORT or serial:///dev/X:BAUD"
    )
    if not m:
        raise UsageError(f"--connect {url}: malformed URL; {hint}")
    scheme, rest = m["scheme"], m["rest"]
    if scheme in _SERIAL_SCHEMES:
        device = rest.rsplit(":", 1)[0] if ":" in rest else rest
        if not device or not Path(device).exists():
            raise UsageError(f"--connect {url}: serial device {device or '?'} does not exist")
        return ConnectUrl(url, scheme, device=device)
    if scheme not in _NET_SCHEMES:
        raise UsageError(f"--connect {url}: unknown scheme {scheme!r}; {hint}")
    host, sep, port_text = rest.rpartition(":")
    if not sep or not port_text.isdigit():
        raise UsageError(f"--connect {url}: expected HOST:PORT after {scheme}://")
    port = int(port_text)
    if not 1 <= port <= 65535:
        raise UsageError(f"--connect {url}: port {port} is outside 1..65535")
    if not host and scheme not in ("udp", "udpin"):
        raise UsageError(f"--connect {url}: missing host")
    # No host (udpin://:14540): this machine only; listening on every interface is asked for
    # with udpin://0.0.0.0:PORT.
    return ConnectUrl(url, scheme, host=host or LOOPBACK, port=port)


def check_port_free(cu: ConnectUrl) -> None:
    """For a listening URL, fail now (exit 2) if something else holds the port."""
    if not cu.listens:
        return
    kind = socket.SOCK_DGRAM if cu.udp else socket.SOCK_STREAM
    with socket.socket(socket.AF_INET, kind) as s:
        try:
            s.bind((cu.host, cu.port))
        except OSError as e:
            if e.errno == errno.EADDRINUSE:
                raise UsageError(
                    f"--connect {cu.url}: port {cu.port} is already in use "
                    "(another ground station, harness or PX4 instance?)"
                ) from None
            raise UsageError(f"--connect {cu.url}: cannot listen on {cu.host}:{cu.port}: "
                             f"{e.strerror or e}") from None  # fmt: skip
