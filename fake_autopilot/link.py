"""MAVLink over UDP: one socket for both directions, optional link faults, optional tlog.

``udpout:HOST:PORT`` sends to HOST:PORT from an ephemeral port and listens on that same port
(MAVSDK replies to the datagram's source, protocol note §1). ``udpin:HOST:PORT`` binds and
keeps as its peer the first address that sent a valid MAVLink message; datagrams from other
addresses are ignored (not parsed, not answered) until the peer has been silent for
``PEER_TIMEOUT_WALL_S``, so a stray socket cannot steal the downlink. One ``receive`` reads at
most ``MAX_DATAGRAMS`` datagrams and returns at most ``MAX_MESSAGES`` messages (the rest wait),
so a flood cannot starve the physics loop. With a signing key, frames go out MAVLink 2 signed
and unsigned or badly signed frames are refused. Faults (loss, latency, jitter, outages) are
timed in sim seconds and draw from the simulation's seeded generator.
"""

from __future__ import annotations

import contextlib
import heapq
import logging
import random
import socket
import struct
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, BinaryIO

from .mavlink import mav

LOOPBACK = ("127.0.0.1", "localhost", "::1")
MAX_DATAGRAM = 1400  # bytes: below a typical MTU, so a datagram never fragments
MAX_DATAGRAMS = 16  # read per receive(): parsing junk costs ~0.1 ms a datagram
MAX_MESSAGES = 64  # returned per receive(); more wait for the next call
# Wall seconds without a valid message before another address may take over the udpin link:
# the peer's process may be gone (MAVSDK sends a heartbeat every wall second).
PEER_TIMEOUT_WALL_S = 5.0
SIGNING_EPOCH_UNIX_S = 1420070400  # MAVLink 2 signing timestamps count from 2015-01-01
log = logging.getLogger(__name__)


class LinkError(ValueError):
    """A connection URL is malformed, not allowed, or cannot be opened."""


@dataclass(frozen=True)
class Endpoint:
    mode: str  # "udpout" or "udpin"
    host: str
    port: int

    @classmethod
    def parse(cls, url: str, allow_remote: bool = False) -> Endpoint:
        text = url.replace("://", ":")
        parts = text.split(":")
        if len(parts) != 3 or parts[0] not in ("udpout", "udpin"):
            raise LinkError(f"bad connection {url!r}: expected udpout:HOST:PORT or udpin:HOST:PORT")
        mode, host, port_text = parts
        try:
            port = int(port_text)
        except ValueError:
            raise LinkError(f"bad connection {url!r}: port {port_text!r} is not a number") from None
        if not 0 <= port <= 65535 or (mode == "udpout" and port == 0):
            raise LinkError(f"bad connection {url!r}: port {port} out of range")
        host = host or "127.0.0.1"
        if not allow_remote and host not in LOOPBACK and not host.startswith("127."):
            raise LinkError(
                f"connection {url!r} is not on loopback; pass --allow-remote to use {host}"
            )
        return cls(mode, host, port)


@dataclass(frozen=True)
class LinkWindow:
    """A timed link fault, sim seconds ``[start_s, end_s)``: a full outage, or extra loss,
    latency and jitter on top of the steady values."""

    start_s: float
    end_s: float
    outage: bool = False
    loss_pct: float = 0.0
    uplink_loss_pct: float = 0.0
    latency_s: float = 0.0
    jitter_s: float = 0.0

    def covers(self, t: float) -> bool:
        return self.start_s <= t < self.end_s


@dataclass
class LinkFaults:
    """Link degradation, both directions: steady loss (percent), uplink-only loss, latency and
    jitter (uniform +-), outage windows ``(start_s, end_s)`` of sim time, and timed
    ``LinkWindow`` degradations. Every random draw comes from the link's seeded generator."""

    loss_pct: float = 0.0
    uplink_loss_pct: float = 0.0
    latency_s: float = 0.0
    jitter_s: float = 0.0
    outages: list[tuple[float, float]] = field(default_factory=list)
    windows: list[LinkWindow] = field(default_factory=list)

    def in_outage(self, t: float) -> bool:
        return any(a <= t < b for a, b in self.outages) or any(
            w.outage and w.covers(t) for w in self.windows
        )

    def at(self, t: float) -> tuple[bool, float, float, float, float]:
        """``(outage, loss_pct, uplink_loss_pct, latency_s, jitter_s)`` in force at ``t``."""
        loss, uloss, lat, jit = self.loss_pct, self.uplink_loss_pct, self.latency_s, self.jitter_s
        outage = any(a <= t < b for a, b in self.outages)
        for w in self.windows:
            if w.covers(t):
                outage = outage or w.outage
                loss = max(loss, w.loss_pct)
                uloss = max(uloss, w.uplink_loss_pct)
                lat = max(lat, w.latency_s)
                jit = max(jit, w.jitter_s)
        return outage, loss, uloss, lat, jit

    def describe(self, t: float) -> str:
        """What is in force at ``t``, for the truth log: "", "outage" or "degraded"."""
        outage, loss, uloss, lat, jit = self.at(t)
        if outage:
            return "outage"
        return "degraded" if (loss or uloss or lat or jit) else ""

    @property
    def active(self) -> bool:
        return bool(
            self.loss_pct
            or self.uplink_loss_pct
            or self.latency_s
            or self.jitter_s
            or self.outages
            or self.windows
        )


class TlogWriter:
    """Standard .tlog: each frame prefixed by a big-endian uint64 of unix time in µs.

    The stamp is sim-epoch time (start of run + sim seconds). The file is flushed by
    ``flush()``, which the main loop calls every iteration, so a killed run stays readable.
    """

    def __init__(self, path: Path, epoch0_s: float) -> None:
        self._f: BinaryIO = open(path, "wb")  # noqa: SIM115 - closed in close()
        self.epoch0_s = epoch0_s
        self.failed: OSError | None = None

    def write(self, t_sim: float, frame: bytes) -> None:
        if self.failed is None:
            try:
                self._f.write(struct.pack(">Q", int((self.epoch0_s + t_sim) * 1e6)) + frame)
            except OSError as e:
                self._fail(e)

    def flush(self) -> None:
        if self.failed is None:
            try:
                self._f.flush()
            except OSError as e:
                self._fail(e)

    def _fail(self, e: OSError) -> None:
        """A full disk (or any write error) ends the tlog, never the flight."""
        self.failed = e
        log.warning("tlog: %s: no more frames are recorded", e.strerror or e)

    def close(self) -> None:
        with contextlib.suppress(OSError):
            self._f.close()


def parse_signing_key(text: str) -> bytes:
    """A MAVLink 2 signing secret: 64 hex digits (32 bytes). Raises LinkError."""
    try:
        key = bytes.fromhex(text.strip())
    except ValueError:
        key = b""
    if len(key) != 32:
        raise LinkError("signing key must be 64 hex digits (32 bytes)")
    return key


class MavlinkLink:
    """Sends and receives MAVLink 2 frames as sysid/compid of the autopilot."""

    def __init__(
        self,
        endpoint: Endpoint,
        sysid: int = 1,
        compid: int = 1,
        rng: random.Random | None = None,
        faults: LinkFaults | None = None,
        tlog: TlogWriter | None = None,
        signing_key: bytes | None = None,
    ) -> None:
        self.endpoint = endpoint
        self.mav = mav.MAVLink(None, srcSystem=sysid, srcComponent=compid)
        self.mav.robust_parsing = True
        if signing_key is not None:
            # With a key and no allow_unsigned_callback pymavlink refuses unsigned and badly
            # signed frames (as bad data) and signs every frame it packs.
            self.mav.signing.secret_key = signing_key
            self.mav.signing.sign_outgoing = True
            self.mav.signing.timestamp = int((time.time() - SIGNING_EPOCH_UNIX_S) * 1e5)
        self.rng = rng or random.Random(0)
        # The uplink draws from its own generator: how much a client sends on the wall clock
        # (heartbeats, re-sends) then cannot change what the downlink loses.
        self.rng_up = random.Random(self.rng.getrandbits(64))
        self.faults = faults or LinkFaults()
        self.tlog = tlog
        family = socket.AF_INET6 if ":" in endpoint.host else socket.AF_INET
        self.sock = socket.socket(family, socket.SOCK_DGRAM)
        self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 20)
        try:
            if endpoint.mode == "udpin":
                self.sock.bind((endpoint.host, endpoint.port))
                self.peer: tuple[Any, ...] | None = None
            else:
                self.sock.bind((endpoint.host if family == socket.AF_INET6 else "127.0.0.1", 0))
                self.peer = (endpoint.host, endpoint.port)
        except OSError as e:
            self.sock.close()
            raise LinkError(
                f"cannot open {endpoint.mode}:{endpoint.host}:{endpoint.port}: {e.strerror}"
            ) from None
        self.sock.setblocking(False)
        self._delayed_out: list[tuple[float, int, bytes]] = []
        self._delayed_in: list[tuple[float, int, Any]] = []  # parsed messages
        self.held = 0
        """Messages and frames a link latency holds back (``release_due`` has work only then:
        the step loop asks it only when there is)."""
        self._backlog: deque[Any] = deque()  # parsed, beyond MAX_MESSAGES of a receive()
        self._behind_grant: list[Any] = []  # parsed after a grant in the same datagram
        self._peer_heard_wall = -float("inf")
        self._ignored_from: set[Any] = set()
        self.ignored = 0  # datagrams from addresses other than the udpin peer
        self._seq = 0
        self._batch: list[bytes] = []
        self._batch_len = 0
        self.sent = 0
        self.received = 0
        self.dropped = 0
        self.send_errors = 0

    def fileno(self) -> int:
        return self.sock.fileno()

    @property
    def local_port(self) -> int:
        return self.sock.getsockname()[1]

    # -- sending ------------------------------------------------------------------------------
    def send(self, msg: Any, t_sim: float, faulted: bool = True) -> None:
        """Queue ``msg``; ``faulted=False`` skips the link faults (the simulator's own
        interface, e.g. lockstep markers, is not radio traffic)."""
        frame = msg.pack(self.mav)
        # Each frame of the link numbered, as PX4 numbers each channel's: a receiver counts the
        # gaps as lost packets (QGroundControl's and MAVProxy's link statistics, MAVSDK's).
        self.mav.seq = (self.mav.seq + 1) % 256
        if self.tlog:
            self.tlog.write(t_sim, frame)
        if faulted:
            self._out(frame, t_sim)
        else:
            self._sendto(frame)

    def _out(self, frame: bytes, t_sim: float) -> None:
        f = self.faults
        if f.active:
            outage, loss, _, lat, jit = f.at(t_sim)
            if outage or (loss and self.rng.random() * 100.0 < loss):
                self.dropped += 1
                return
            delay = self._delay(lat, jit)
            if delay > 0:
                self._seq += 1
                heapq.heappush(self._delayed_out, (t_sim + delay, self._seq, frame))
                self.held += 1
                return
        self._sendto(frame)

    def _delay(self, latency_s: float, jitter_s: float, rng: random.Random | None = None) -> float:
        rng = rng or self.rng
        d = latency_s + (rng.uniform(-jitter_s, jitter_s) if jitter_s else 0.0)
        return max(0.0, d)

    def _sendto(self, frame: bytes) -> None:
        """Queue a frame for the next datagram (``flush`` sends them)."""
        if self.peer is None:
            return
        if self._batch_len + len(frame) > MAX_DATAGRAM:
            self.flush()
        self._batch.append(frame)
        self._batch_len += len(frame)

    def flush(self) -> None:
        """Send the queued frames as one datagram: a syscall costs far more than a frame, and
        MAVSDK (like pymavlink) parses every frame in a datagram."""
        if not self._batch or self.peer is None:  # frames are queued only once there is a peer
            return
        data = b"".join(self._batch)
        n = len(self._batch)
        self._batch.clear()
        self._batch_len = 0
        try:
            self.sock.sendto(data, self.peer)
            self.sent += n
        except (BlockingIOError, ConnectionRefusedError, OSError):
            # Nobody listening yet (ICMP refused) or buffer full: UDP semantics, drop it.
            self.send_errors += n

    # -- receiving ----------------------------------------------------------------------------
    def receive(self, t_sim: float, bypass: Callable[[Any], bool] | None = None) -> list[Any]:
        """Parsed messages due by ``t_sim`` (after link faults): at most ``MAX_MESSAGES``,
        from at most ``MAX_DATAGRAMS`` datagrams read now; what is left waits (``pending``).

        Messages for which ``bypass`` is true skip the link faults: they are the simulator's
        own interface (lockstep grants), not radio traffic. Reading stops after one: what was
        sent after a grant is received (tlog stamp, link faults) at the time the grant
        reaches, whether it arrived while the grant ran or before."""
        if bypass is not None and any(bypass(m) for m in self._backlog):
            # A grant is still queued (a burst beyond MAX_MESSAGES): nothing after it is read
            # before it has run.
            return self._share()
        out: list[Any] = []
        behind, self._behind_grant = self._behind_grant, []
        stopped = self._take(behind, t_sim, bypass, out)
        for _ in range(MAX_DATAGRAMS):
            if stopped or len(self._backlog) + len(out) >= MAX_MESSAGES:
                break
            try:
                data, addr = self.sock.recvfrom(65535)
            except OSError:  # nothing more (BlockingIOError), or an ICMP error: stop for now
                break
            if self._accepts(addr):
                stopped = self._take(self._parse(data, addr), t_sim, bypass, out)
        out.extend(self.release_due(t_sim))
        self._backlog.extend(out)
        return self._share()

    def _share(self) -> list[Any]:
        """The next at most ``MAX_MESSAGES`` messages of the backlog, in order."""
        return [self._backlog.popleft() for _ in range(min(MAX_MESSAGES, len(self._backlog)))]

    def _take(
        self, msgs: list[Any], t_sim: float, bypass: Callable[[Any], bool] | None, out: list[Any]
    ) -> bool:
        """Receive ``msgs`` at ``t_sim`` into ``out`` up to the first that ``bypass``es (kept
        for the next ``receive`` after it); whether there was one."""
        for i, msg in enumerate(msgs):
            if bypass is not None and bypass(msg):
                out.append(self._delivered(msg, t_sim))
                self._behind_grant = msgs[i + 1 :]
                return True
            self._through_faults(msg, t_sim, out)
        return False

    @property
    def pending(self) -> bool:
        """Messages received beyond the last ``receive()``'s share wait for the next one."""
        return bool(self._backlog or self._behind_grant)

    def _through_faults(self, msg: Any, t_sim: float, out: list[Any]) -> None:
        f = self.faults
        if f.active:
            outage, loss, uloss, lat, jit = f.at(t_sim)
            lost = (
                outage
                or (loss and self.rng_up.random() * 100.0 < loss)
                or (uloss and self.rng_up.random() * 100.0 < uloss)
            )
            if lost:
                self.dropped += 1
                return
            delay = self._delay(lat, jit, self.rng_up)
            if delay > 0:
                self._seq += 1
                heapq.heappush(self._delayed_in, (t_sim + delay, self._seq, msg))
                self.held += 1
                return
        out.append(self._delivered(msg, t_sim))

    def release_due(self, t_sim: float) -> list[Any]:
        """Messages a link latency held back that are due by ``t_sim``; frames held back on the
        way out are queued for sending."""
        out = []
        while self._delayed_in and self._delayed_in[0][0] <= t_sim:
            out.append(self._delivered(heapq.heappop(self._delayed_in)[2], t_sim))
            self.held -= 1
        while self._delayed_out and self._delayed_out[0][0] <= t_sim:
            self._sendto(heapq.heappop(self._delayed_out)[2])
            self.held -= 1
        return out

    def _accepts(self, addr: Any) -> bool:
        """udpin: a datagram from the peer, or from anyone while there is no live peer."""
        if self.endpoint.mode != "udpin" or self.peer is None or addr == self.peer:
            return True
        if time.monotonic() - self._peer_heard_wall > PEER_TIMEOUT_WALL_S:
            return True
        self.ignored += 1
        if addr not in self._ignored_from and len(self._ignored_from) < 16:
            self._ignored_from.add(addr)
            log.warning("ignoring datagrams from %s: this link's GCS is %s", addr, self.peer)
        return False

    def _parse(self, data: bytes, addr: Any) -> list[Any]:
        """The valid MAVLink messages in ``data`` (bad data, unknown ids and, with a signing
        key, unsigned frames are dropped). In udpin mode their sender is the peer."""
        try:
            msgs = [m for m in self.mav.parse_buffer(data) or [] if m.get_msgId() >= 0]
        except mav.MAVError:
            return []
        if msgs and self.endpoint.mode == "udpin":
            if addr != self.peer:
                log.info("GCS peer: %s", addr)
                self.peer = addr
            self._peer_heard_wall = time.monotonic()
        return msgs

    def _delivered(self, msg: Any, t_sim: float) -> Any:
        self.received += 1
        if self.tlog:
            self.tlog.write(t_sim, msg.get_msgbuf())
        return msg

    def close(self) -> None:
        self.flush()
        self.sock.close()
        if self.tlog:
            self.tlog.close()
