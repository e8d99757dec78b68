"""Flight records written as the flight goes: a run killed at any moment leaves them readable.

A run directory holds (``RUN_FILES`` lists them, ``docs/cli.md`` documents every column):

* live, written while flying and flushed as written:
  ``telemetry.csv`` (one row per runner sample: what the harness saw through MAVSDK, its
  setpoint and the guidance law's internals; flushed per row), ``events.jsonl`` (stages, GPS
  transitions, status texts; flushed per line), ``truth.csv`` (the bundled fake autopilot's
  ground truth and estimator state at 50 Hz, written and flushed by the fake) and
  ``flight.tlog`` (every MAVLink frame both ways: written by the fake, or by
  :class:`TlogRelay` for an external vehicle);
* at the start and replaced at the end: ``summary.json`` (``outcome: "running"`` until the
  mission ends, so a killed run still names its scenario and parameters);
* at the end (``sitl_harness.export`` / ``sitl_harness.plots``; rebuildable from the live files
  with ``sitl-harness export``): ``table.csv``, ``track.geojson``, ``track.png``,
  ``cross_track.png``, ``attitude.png``.
"""

from __future__ import annotations

import contextlib
import csv
import errno
import json
import math
import os
import selectors
import socket
import struct
import tempfile
import threading
import time
from pathlib import Path
from typing import Any, BinaryIO, TextIO

TELEMETRY_COLUMNS = (
    "t", "stage", "lat", "lon", "alt", "rel_alt", "n", "e", "vn", "ve", "vd",
    "roll_deg", "pitch_deg", "yaw_deg", "gps_fix", "gps_sats",
    "along_m", "cross_m", "speed_m_s", "course_deg",
    "l", "a", "e_sat", "N", "N_d", "s", "u", "delta_deg", "course_rate",
    "sp_vn", "sp_ve", "sp_vd", "sp_roll", "sp_pitch", "sp_yaw", "sp_thrust", "gps_lost",
)  # fmt: skip

RUN_FILES: dict[str, str] = {
    "telemetry.csv": "live: the runner's samples (estimate as seen through MAVSDK, setpoint, "
    "guidance internals, stage), one row per control period, flushed per row",
    "events.jsonl": "live: stage starts, GPS transitions, status texts, command retries, the end; "
    "flushed per line",
    "truth.csv": "live: the fake autopilot's ground truth and estimator state (50 Hz, flushed)",
    "flight.tlog": "live: every MAVLink frame both ways (8-byte big-endian µs stamp + frame)",
    "mavsdk.log": "live: MAVSDK's own log lines (CLI runs)",
    "summary.json": "start + end: scenario, parameters, seed, versions, metrics, stage timings, "
    "outcome and reason ('running' until the mission ends)",
    "table.csv": "end: telemetry.csv merged with truth.csv on sim time (truth + estimate)",
    "track.geojson": "end: planned line, flown track (truth, estimate), stage starts",
    "track.png": "end: flown track against A1->A2 on a metric grid (paper Fig. 5 and 6)",
    "cross_track.png": "end: cross-track error against time, stage boundaries marked",
    "attitude.png": "end: roll and pitch against time (paper Fig. 7), stage boundaries marked",
}


def _clean(v: Any) -> Any:
    if isinstance(v, float):
        return "" if math.isnan(v) else f"{v:.9g}"
    return v


def write_json_atomic(path: Path, data: Any) -> None:
    """Write JSON to ``path`` through a temporary file and ``os.replace``: a reader (or a kill)
    sees the old file or the new one, never half of one. The temporary name is unique (two
    writers never share it); file and directory are fsynced, so the replace survives a crash."""
    fd, tmp = tempfile.mkstemp(prefix=f"{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        os.fchmod(fd, 0o644)  # as a plain open() would make it (mkstemp: 0600)
        with os.fdopen(fd, "w") as f:
            f.write(json.dumps(data, indent=2, default=str) + "\n")
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        raise
    dfd = os.open(path.parent, os.O_RDONLY | os.O_DIRECTORY)
    try:
        os.fsync(dfd)
    finally:
        os.close(dfd)


def clear_run_files(run_dir: Path) -> None:
    """Remove the files a previous run left in ``run_dir`` (only the names in ``RUN_FILES``),
    so a re-used directory never mixes two runs."""
    for name in RUN_FILES:
        with contextlib.suppress(FileNotFoundError):
            (run_dir / name).unlink()


class RunRecorder:
    """Writes one run's records; with ``run_dir=None`` it records nothing."""

    def __init__(self, run_dir: Path | None) -> None:
        self.dir = run_dir
        self._csv: TextIO | None = None
        self._events: TextIO | None = None
        self.rows = 0
        if run_dir is not None:
            run_dir.mkdir(parents=True, exist_ok=True)
            self._csv = open(run_dir / "telemetry.csv", "w", newline="")  # noqa: SIM115
            self._writer = csv.DictWriter(self._csv, TELEMETRY_COLUMNS, extrasaction="ignore")
            self._writer.writeheader()
            self._csv.flush()
            self._events = open(run_dir / "events.jsonl", "w")  # noqa: SIM115

    @property
    def truth_path(self) -> Path | None:
        return self.dir / "truth.csv" if self.dir else None

    @property
    def tlog_path(self) -> Path | None:
        return self.dir / "flight.tlog" if self.dir else None

    def sample(self, row: dict[str, Any]) -> None:
        self.rows += 1
        if self._csv:
            self._writer.writerow({k: _clean(v) for k, v in row.items()})
            self._csv.flush()

    def event(self, t: float, kind: str, **data: Any) -> None:
        if self._events:
            self._events.write(json.dumps({"t": round(t, 4), "kind": kind, **data}) + "\n")
            self._events.flush()

    def write_summary(self, summary: dict[str, Any]) -> None:
        if self.dir is None:
            return
        write_json_atomic(self.dir / "summary.json", summary)

    def close(self) -> None:
        for f in (self._csv, self._events):
            if f:
                f.close()
        self._csv = self._events = None


# --- MAVLink framing and tlog ------------------------------------------------------------------


def split_mavlink_frames(data: bytes) -> list[bytes]:
    """Split one datagram into MAVLink v1/v2 frames (a datagram may carry several). Bytes that
    do not start a frame are skipped up to the next start marker; a truncated tail is kept as
    one piece so nothing is lost from the record."""
    out: list[bytes] = []
    i, n = 0, len(data)
    while i < n:
        magic = data[i]
        if magic == 0xFD and i + 3 <= n:
            size = 12 + data[i + 1] + (13 if data[i + 2] & 0x01 else 0)
        elif magic == 0xFE and i + 2 <= n:
            size = 8 + data[i + 1]
        else:
            j = i + 1
            while j < n and data[j] not in (0xFD, 0xFE):
                j += 1
            i = j
            continue
        out.append(data[i : i + size])
        i += size
    return out


class TlogFile:
    """A standard .tlog (what pymavlink, MAVExplorer and QGroundControl read): each frame is
    prefixed by a big-endian uint64 of unix time in microseconds."""

    def __init__(self, path: Path) -> None:
        self._f: BinaryIO = open(path, "wb")  # noqa: SIM115 - closed in close()
        self._pack = struct.Struct(">Q").pack

    def write_datagram(self, data: bytes, t_unix: float | None = None) -> None:
        stamp = self._pack(int((time.time() if t_unix is None else t_unix) * 1e6))
        for frame in split_mavlink_frames(data):
            self._f.write(stamp + frame)

    def flush(self) -> None:
        self._f.flush()

    def close(self) -> None:
        with contextlib.suppress(OSError):
            self._f.close()


class RelayError(OSError):
    """The relay cannot open the URL (port in use, unresolvable host)."""


UDP_LISTEN_SCHEMES = ("udpin", "udp")
UDP_SEND_SCHEMES = ("udpout",)


class TlogRelay:
    """A UDP relay between MAVSDK and an external vehicle (PX4 SITL, a real one) that records
    every datagram both ways into a tlog, so ``flight.tlog`` exists for any UDP vehicle.

    ``url`` is the user's MAVSDK URL: ``udpin://HOST:PORT`` / ``udp://HOST:PORT`` (listen there,
    the vehicle sends to it: PX4 SITL's convention) or ``udpout://HOST:PORT`` (send to a
    listening vehicle). MAVSDK then connects to :attr:`mavsdk_url` (a loopback port of the
    relay). One thread; the tlog is flushed after every batch of datagrams.
    """

    def __init__(self, scheme: str, host: str, port: int, tlog_path: Path | None) -> None:
        self.scheme = scheme
        self._ext = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self._int = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.vehicle: tuple[str, int] | None = None
        self.gcs: tuple[str, int] | None = None
        self.datagrams_in = self.datagrams_out = 0
        try:
            if scheme in UDP_LISTEN_SCHEMES:
                self._bind(self._ext, host or "0.0.0.0", port)
            else:
                try:
                    addr = socket.getaddrinfo(host, port, socket.AF_INET, socket.SOCK_DGRAM)
                except socket.gaierror as e:
                    raise RelayError(f"cannot resolve host {host!r}: {e.strerror}") from None
                self.vehicle = addr[0][4][:2]
                self._bind(self._ext, "0.0.0.0", 0)
            self._bind(self._int, "127.0.0.1", 0)
        except BaseException:
            self._ext.close()
            self._int.close()
            raise
        self._tlog = TlogFile(tlog_path) if tlog_path else None
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="tlog-relay", daemon=True)
        self._thread.start()

    @staticmethod
    def _bind(sock: socket.socket, host: str, port: int) -> None:
        try:
            sock.bind((host, port))
        except OSError as e:
            if e.errno == errno.EADDRINUSE:
                raise RelayError(f"port {port} is already in use") from None
            if e.errno == errno.EADDRNOTAVAIL:
                raise RelayError(f"address {host} is not an address of this machine") from None
            raise RelayError(f"cannot bind {host}:{port}: {e.strerror or e}") from None

    @property
    def listen_port(self) -> int:
        """The relay's vehicle-side port (the URL's port when listening)."""
        return self._ext.getsockname()[1]

    @property
    def mavsdk_url(self) -> str:
        return f"udpout://127.0.0.1:{self._int.getsockname()[1]}"

    def _run(self) -> None:
        sel = selectors.DefaultSelector()
        for sock, side in ((self._ext, "ext"), (self._int, "int")):
            sock.setblocking(False)
            sel.register(sock, selectors.EVENT_READ, side)
        tlog = self._tlog
        try:
            while not self._stop.is_set():
                events = sel.select(0.1)
                for key, _ in events:
                    sock = key.fileobj
                    for _ in range(256):  # drain, but let the other side have its turn
                        try:
                            data, addr = sock.recvfrom(65535)  # type: ignore[union-attr]
                        except OSError:  # BlockingIOError: drained; others: peer gone
                            break
                        if tlog:
                            tlog.write_datagram(data)
                        self._forward(key.data, data, addr)
                if events and tlog:
                    tlog.flush()
        finally:
            sel.close()

    def _forward(self, side: str, data: bytes, addr: tuple[str, int]) -> None:
        try:
            if side == "ext":
                if self.scheme in UDP_LISTEN_SCHEMES:
                    self.vehicle = addr
                self.datagrams_in += 1
                if self.gcs:
                    self._int.sendto(data, self.gcs)
            else:
                self.gcs = addr
                self.datagrams_out += 1
                if self.vehicle:
                    self._ext.sendto(data, self.vehicle)
        except OSError:
            pass  # a vanished peer: UDP semantics, drop

    def close(self) -> None:
        self._stop.set()
        self._thread.join(2.0)
        for s in (self._ext, self._int):
            with contextlib.suppress(OSError):
                s.close()
        if self._tlog:
            self._tlog.flush()
            self._tlog.close()
