"""Flight records written as the flight goes: a run killed at any moment leaves them readable.

A run directory holds (``RUN_FILES`` lists them, ``docs/cli.md`` documents every column):

* live, written while flying and flushed as written:
  ``telemetry.csv`` (one row per runner sample: what the harness saw through MAVSDK, its
  setpoint and the guidance law's internals; flushed as written), ``events.jsonl`` (stages, GPS
  transitions, status texts; flushed per line), ``truth.csv`` (the bundled fake autopilot's
  ground truth and estimator state at 50 Hz, written and flushed by the fake) and
  ``flight.tlog`` (every MAVLink frame both ways: written by the fake, or by
  :class:`TlogRelay` for an external vehicle), ``fake_autopilot.log`` (the bundled fake's
  stderr: its warnings, a crash's traceback);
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
import fcntl
import io
import json
import os
import secrets
import selectors
import socket
import struct
import threading
import time
from collections.abc import Collection, Iterator
from pathlib import Path
from typing import IO, TYPE_CHECKING, Any, BinaryIO, TextIO, cast

if TYPE_CHECKING:
    import numpy as np  # imported by read_csv_columns: the run directory's lock needs none

TELEMETRY_COLUMNS = (
    "t", "stage", "lat", "lon", "alt", "rel_alt", "n", "e", "vn", "ve", "vd",
    "roll_deg", "pitch_deg", "yaw_deg", "gps_fix", "gps_sats",
    "along_m", "cross_m", "speed_m_s", "course_deg",
    "l", "a", "e_sat", "N", "N_d", "s", "u", "delta_deg", "course_rate",
    "sp_vn", "sp_ve", "sp_vd", "sp_roll", "sp_pitch", "sp_yaw", "sp_thrust", "gps_lost",
)  # fmt: skip

RUN_FILES: dict[str, str] = {
    "telemetry.csv": "live: the runner's samples (estimate as seen through MAVSDK, setpoint, "
    "guidance internals, stage), one row per control period, flushed as written (in lockstep once "
    "the next grant is out)",
    "events.jsonl": "live: stage starts, GPS transitions, status texts, command retries, the end; "
    "flushed per line",
    "truth.csv": "live: the fake autopilot's ground truth and estimator state (50 Hz, flushed)",
    "flight.tlog": "live: every MAVLink frame both ways (8-byte big-endian µs stamp + frame)",
    "mavsdk.log": "live: MAVSDK's own log lines (CLI runs)",
    "fake_autopilot.log": "live: the bundled fake autopilot's stderr (its warnings; if it "
    "crashed, the traceback)",
    "summary.json": "start + end: scenario, parameters, seed, versions, metrics, stage timings, "
    "outcome and reason ('running' until the mission ends)",
    "table.csv": "end: telemetry.csv merged with truth.csv on sim time (truth + estimate)",
    "track.geojson": "end: planned line, flown track (truth, estimate), stage starts",
    "track.png": "end: flown track against A1->A2 on a metric grid (paper Fig. 5 and 6)",
    "cross_track.png": "end: cross-track error against time, stage boundaries marked",
    "attitude.png": "end: roll and pitch against time (paper Fig. 7), stage boundaries marked",
}


_NO_VALUES = ("",) * len(TELEMETRY_COLUMNS)  # a column missing from a row: empty


def fsync_dir(path: Path) -> None:
    """Make a rename or a new file in directory ``path`` durable (a crash after ``os.replace``
    could otherwise bring back the old name). File systems that cannot fsync a directory are
    let be."""
    fd = os.open(path, os.O_RDONLY | os.O_DIRECTORY)
    try:
        with contextlib.suppress(OSError):  # EINVAL on some file systems
            os.fsync(fd)
    finally:
        os.close(fd)


@contextlib.contextmanager
def atomic_file(path: Path, mode: str = "w", **open_kw: Any) -> Iterator[IO[Any]]:
    """Write ``path`` through a temporary file of its own: a reader, a kill or a crash sees the
    old file or the new one, never half of one.

    The temporary name is unique (``.NAME.PID.RANDOM.tmp`` beside ``path``), so two writers never
    share it; on success the file is flushed and fsynced, renamed over ``path`` and the
    directory fsynced; on any error the temporary file is removed and the old ``path`` kept.
    """
    tmp = path.with_name(f".{path.name}.{os.getpid()}.{secrets.token_hex(4)}.tmp")
    fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o666)  # umask applies
    try:
        with os.fdopen(fd, mode, **open_kw) as f:
            yield f
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(OSError):
            tmp.unlink()
        raise
    fsync_dir(path.parent)


def write_json_atomic(path: Path, data: Any) -> None:
    """Write JSON to ``path`` with :func:`atomic_file`."""
    text = json.dumps(data, indent=2, default=str) + "\n"
    with atomic_file(path) as f:
        f.write(text)


def is_temp_file(path: Path) -> bool:
    """A temporary file of :func:`atomic_file` (left behind only by a kill mid-write)."""
    return path.name.startswith(".") and path.name.endswith(".tmp")


# --- the run directory lock ----------------------------------------------------------------------

LOCK_FILE = ".sitl-harness.lock"
"""Held (``flock``, exclusive) by the process writing a run directory; holds its pid."""


class RunDirBusy(OSError):
    """Another live process holds the run directory's lock."""


class RunDirLock:
    """An exclusive lock on a run directory, held while one process writes it: a second
    process (another ``fly --out SAME``) is refused before it touches a file. The kernel drops
    the lock when the holder dies, however it dies, so a killed run never leaves it stuck."""

    def __init__(self, run_dir: Path) -> None:
        self.dir = run_dir
        path = run_dir / LOCK_FILE
        self._fd = os.open(path, os.O_RDWR | os.O_CREAT | os.O_CLOEXEC, 0o666)
        try:
            fcntl.flock(self._fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            holder = os.pread(self._fd, 32, 0).decode("ascii", "replace").strip() or "?"
            os.close(self._fd)
            raise RunDirBusy(
                errno.EBUSY, f"in use by another sitl-harness process (pid {holder})"
            ) from None
        except BaseException:
            os.close(self._fd)
            raise
        os.ftruncate(self._fd, 0)
        os.pwrite(self._fd, f"{os.getpid()}\n".encode(), 0)

    def release(self, remove: bool = False) -> None:
        """Drop the lock (``remove``: and its file, when the directory is being removed)."""
        if self._fd < 0:
            return
        if remove:
            with contextlib.suppress(OSError):
                (self.dir / LOCK_FILE).unlink()
        os.close(self._fd)
        self._fd = -1


# --- reading the live CSV files ------------------------------------------------------------------


TEXT_COLUMNS = frozenset({"stage", "mode", "gps_fault", "link_fault"})
"""The columns of ``telemetry.csv`` and ``truth.csv`` that hold text; every other one holds
numbers (``truth.csv``'s are ``fake_autopilot.autopilot.TRUTH_COLUMNS``)."""


def read_csv_columns(
    path: Path,
    text_columns: frozenset[str] = TEXT_COLUMNS,
    columns: Collection[str] | None = None,
) -> dict[str, np.ndarray]:
    """A CSV file written by the harness or the fake as columns: numbers as float arrays (empty
    = NaN), ``text_columns`` as object arrays; only ``columns`` (those the file has) if given.
    Never raises on content: rows of the wrong length (a line cut short by a kill), rows with a
    non-number in a number column read, lines holding NUL or bytes that are not UTF-8 are
    skipped. ``{}`` for a file with no header."""
    with open(path, encoding="utf-8", errors="replace", newline="") as f:
        text = f.read()
    whole = _columns_at_once(text, text_columns, columns)
    return whole if whole is not None else _columns_line_by_line(text, text_columns, columns)


def _columns_line_by_line(
    text: str, text_columns: frozenset[str], columns: Collection[str] | None
) -> dict[str, np.ndarray]:
    import numpy as np

    lines = [x for x in io.StringIO(text, newline="") if "\0" not in x and "\ufffd" not in x]
    parsed = _csv_rows(lines)
    if not parsed or not parsed[0]:
        return {}
    header = parsed[0]
    width = len(header)
    read, numeric = _read_columns(header, text_columns, columns)
    numbers: list[list[float]] = []
    rows: list[list[str]] = []
    for r in parsed[1:]:
        if len(r) != width:
            continue
        try:
            numbers.append(list(map(float, [r[i] or "nan" for i in numeric])))  # empty = NaN
        except ValueError:  # junk in a number column: the row is skipped
            continue
        rows.append(r)
    by_row = np.array(numbers, dtype=float).reshape(len(numbers), len(numeric))
    return _columns(header, read, numeric, by_row, rows)


def _read_columns(
    header: list[str], text_columns: frozenset[str], columns: Collection[str] | None
) -> tuple[list[int], list[int]]:
    """The indices of the columns read (``columns``, or all), and of those holding numbers."""
    read = [i for i, k in enumerate(header) if columns is None or k in columns]
    return read, [i for i in read if header[i] not in text_columns]


def _columns(
    header: list[str], read: list[int], numeric: list[int], numbers: np.ndarray, rows: list
) -> dict[str, np.ndarray]:
    """Each column read, by name: ``numbers``' column (one per ``numeric`` index, a row per
    row kept) or the text cells of ``rows`` (the kept rows' cells)."""
    import numpy as np

    number_at = {i: n for n, i in enumerate(numeric)}
    out: dict[str, np.ndarray] = {}
    for i in read:  # a repeated name: its last column
        if i in number_at:
            out[header[i]] = numbers[:, number_at[i]].copy()
        else:
            out[header[i]] = np.array([r[i] for r in rows], dtype=object)
    return out


def _columns_at_once(
    text: str, text_columns: frozenset[str], columns: Collection[str] | None
) -> dict[str, np.ndarray] | None:
    """The columns of a clean file in one pass of numpy's parser, several times faster than
    row by row; None for any other file, which is then read line by line. Clean: every line
    ends in ``\\n`` or ``\\r\\n`` (the last may be cut), none is empty, none holds a quote, a
    NUL or an undecodable byte, every row is as wide as the header and every number cell read
    parses. Both ways give the same columns: a file that is not clean goes the slow way whole
    (numpy refuses what ``float`` refuses; ``tests/unit/test_records.py`` checks it)."""
    import numpy as np

    if not text or "\0" in text or "\ufffd" in text or '"' in text:
        return None
    if text.count("\r") != text.count("\r\n"):  # a lone carriage return also ends a csv line
        return None
    lines = [line.removesuffix("\r") for line in text.split("\n")]
    if lines[-1] == "":
        lines.pop()  # the file ends in a newline
    if len(lines) < 2 or not all(lines):
        return None
    header = lines[0].split(",")
    width = len(header)
    read, numeric = _read_columns(header, text_columns, columns)
    cells: list[list[str]] = []  # split only for a text column read
    if len(numeric) < len(read):
        cells = [line.split(",") for line in lines[1:]]
        if any(len(c) != width for c in cells):
            return None
    elif any(line.count(",") != width - 1 for line in lines):
        return None
    try:
        numbers = np.loadtxt(
            io.StringIO(_nan_filled("\n".join(lines[1:]))),
            delimiter=",",
            comments=None,
            usecols=numeric,
            dtype=float,
            ndmin=2,
        )
    except ValueError:  # junk in a number column
        return None
    if len(numbers) != len(lines) - 1:
        return None
    return _columns(header, read, numeric, numbers, cells)


def _nan_filled(lines: str) -> str:
    """``lines`` (no empty one) with ``nan`` in every empty cell: numpy reads it as NaN."""
    s = f"\n{lines}\n".replace(",,", ",nan,").replace(",,", ",nan,")  # twice: ",,," too
    return s.replace("\n,", "\nnan,").replace(",\n", ",nan\n")[1:-1]


def _csv_rows(lines: list[str]) -> list[list[str]]:
    """Each line parsed on its own, a line the csv module refuses left out. One reader over
    all lines is the same whenever no row spans two lines and none is refused (each row then
    came from one line), and several times faster; otherwise the lines are read one by one."""
    reader = csv.reader(lines)
    rows: list[list[str]] = []
    try:
        for row in reader:
            if reader.line_num != len(rows) + 1:  # a quoted field ran into the next line
                break
            rows.append(row)
        else:
            return rows
    except csv.Error:
        pass
    rows = []
    for line in lines:
        try:
            rows.extend(csv.reader([line]))
        except csv.Error:  # e.g. a field over the csv module's size limit
            continue
    return rows


def clear_run_files(run_dir: Path) -> None:
    """Remove the files a previous run left in ``run_dir`` (only the names in ``RUN_FILES``),
    so a re-used directory never mixes two runs."""
    for name in RUN_FILES:
        with contextlib.suppress(FileNotFoundError):
            (run_dir / name).unlink()


class RunRecorder:
    """Writes one run's records; with ``run_dir=None`` it records nothing.

    A write that fails (a full disk, a vanished directory) never raises into the flight: the
    file is closed, written no more, and named with its error in :attr:`errors`, which the
    runner turns into a failed mission and the summary lists as ``unwritten``.
    ``fake_logs_dir`` puts the bundled fake's ``truth.csv`` and ``flight.tlog`` elsewhere
    (default: the run directory)."""

    def __init__(self, run_dir: Path | None, fake_logs_dir: Path | None = None) -> None:
        self.dir = run_dir
        self.fake_logs_dir = fake_logs_dir if fake_logs_dir is not None else run_dir
        self._csv: TextIO | None = None
        self._events: TextIO | None = None
        self.rows = 0
        self.errors: dict[str, str] = {}
        if run_dir is not None:
            run_dir.mkdir(parents=True, exist_ok=True)
            self._csv = open(run_dir / "telemetry.csv", "w", newline="")  # noqa: SIM115
            self._writer = csv.writer(self._csv)  # rows in TELEMETRY_COLUMNS' order
            self._writer.writerow(TELEMETRY_COLUMNS)
            self._csv.flush()
            self._events = open(run_dir / "events.jsonl", "w")  # noqa: SIM115

    @property
    def truth_path(self) -> Path | None:
        return self.fake_logs_dir / "truth.csv" if self.fake_logs_dir else None

    @property
    def tlog_path(self) -> Path | None:
        return self.fake_logs_dir / "flight.tlog" if self.fake_logs_dir else None

    @property
    def fake_log_path(self) -> Path | None:
        return self.fake_logs_dir / "fake_autopilot.log" if self.fake_logs_dir else None

    def failed(self, name: str, error: BaseException) -> None:
        """Note that ``name`` could not be written (the first error per file is kept)."""
        self.errors.setdefault(name, f"{type(error).__name__}: {error}")

    def unwritten(self) -> str:
        """What could not be written, as one line (empty if everything was)."""
        if not self.errors:
            return ""
        return "could not write " + "; ".join(f"{n} ({e})" for n, e in self.errors.items())

    def sample(self, row: dict[str, Any]) -> None:
        """One telemetry.csv row: the ``TELEMETRY_COLUMNS`` of ``row`` (others ignored, a
        missing one empty), flushed, so a killed run keeps every row up to its death."""
        self.rows += 1
        if self._csv:
            try:
                # A float as 9 significant digits, NaN (v != v) as empty, anything else as is:
                # written out, not a function per cell (37 calls a row, 20 rows a second).
                self._writer.writerow(
                    [
                        ("" if v != v else f"{v:.9g}") if isinstance(v, float) else v
                        for v in map(row.get, TELEMETRY_COLUMNS, _NO_VALUES)
                    ]
                )
                self._csv.flush()
            except OSError as e:
                self.failed("telemetry.csv", e)
                _discard(self._csv)
                self._csv = None

    def event(self, t: float, kind: str, **data: Any) -> None:
        if self._events:
            try:
                self._events.write(json.dumps({"t": round(t, 4), "kind": kind, **data}) + "\n")
                self._events.flush()
            except OSError as e:
                self.failed("events.jsonl", e)
                _discard(self._events)
                self._events = None

    def write_summary(self, summary: dict[str, Any]) -> bool:
        """Write ``summary.json``; False (and noted in :attr:`errors`) if it could not be."""
        if self.dir is None:
            return True
        try:
            write_json_atomic(self.dir / "summary.json", summary)
        except OSError as e:
            self.failed("summary.json", e)
            return False
        return True

    def close(self) -> None:
        for name, f in (("telemetry.csv", self._csv), ("events.jsonl", self._events)):
            if f:
                try:
                    f.close()
                except OSError as e:  # the last flush hit the full disk
                    self.failed(name, e)
        self._csv = self._events = None


def _discard(f: TextIO) -> None:
    """Close a file whose write failed, dropping what its buffer still holds."""
    with contextlib.suppress(OSError):
        f.close()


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
    the vehicle sends to it: PX4 SITL's convention; no HOST means loopback, ``0.0.0.0`` every
    interface) or ``udpout://HOST:PORT`` (send to a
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
                self._bind(self._ext, host or "127.0.0.1", port)  # all interfaces if asked
            else:
                try:
                    addr = socket.getaddrinfo(host, port, socket.AF_INET, socket.SOCK_DGRAM)
                except socket.gaierror as e:
                    raise RelayError(f"cannot resolve host {host!r}: {e.strerror}") from None
                ip, vport = addr[0][4][:2]  # AF_INET: (host, port)
                self.vehicle = (str(ip), int(vport))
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
    def listen_address(self) -> tuple[str, int]:
        """The relay's vehicle-side address (the URL's when listening)."""
        host, port = self._ext.getsockname()[:2]
        return host, port

    @property
    def listen_port(self) -> int:
        """The relay's vehicle-side port (the URL's port when listening)."""
        return self.listen_address[1]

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
                    sock = cast(socket.socket, key.fileobj)  # registered above
                    for _ in range(256):  # drain, but let the other side have its turn
                        try:
                            data, addr = sock.recvfrom(65535)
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
