"""The soak's durable results: ``results.jsonl`` (one record per line, appended, fsynced), the
manifest ``soak.json`` (atomic replace), and the exclusive lock on the ``--out`` directory.

Nothing is lost and nothing counts twice: a torn or corrupt line is skipped and reported, never
a reason to drop the lines after it; a run id counts once (the first record).
"""

from __future__ import annotations

import contextlib
import fcntl
import json
import os
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

from fake_autopilot import proc

from ..records import write_json_atomic
from .matrix import SoakError

RESULTS_NAME = "results.jsonl"
MANIFEST_NAME = "soak.json"
RESOURCES_NAME = "resources.jsonl"  # the soak process's own resources, one sample a line

LOCK_NAME = "soak.lock"


def has_content(out: Path) -> bool:
    return out.is_dir() and any(p.name != LOCK_NAME for p in out.iterdir())


def _lock_holder(fd: int) -> int | None:
    with contextlib.suppress(OSError, ValueError):
        return int(os.pread(fd, 32, 0).decode().strip())
    return None


def lock_out(out: Path, wait_s: float = 5.0) -> int:
    """Take ``out/soak.lock`` (``flock``, exclusive) and write our pid in it; returns the fd.
    A lock held by a live soak is refused at once (a one-line error); one still held after its
    soak died (by a process that inherited it) is waited for (``wait_s``), never flown beside.
    The embedded cluster's workers are the soak's own threads, so they end with it."""
    try:
        fd = os.open(out / LOCK_NAME, os.O_RDWR | os.O_CREAT | os.O_CLOEXEC, 0o644)
    except OSError as e:
        raise SoakError(f"{out}: cannot create its lock file: {e.strerror}") from None
    end = time.monotonic() + wait_s
    while True:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            break
        except BlockingIOError:
            holder = _lock_holder(fd)
            live = holder is not None and proc.alive(holder)
            if live or time.monotonic() > end:
                os.close(fd)
                who = f"pid {holder}" if live else "a process of a killed soak"
                raise SoakError(
                    f"{out}: in use by another soak ({who}); wait for it to end or use "
                    "another --out"
                ) from None
            time.sleep(0.1)
    os.ftruncate(fd, 0)
    os.pwrite(fd, f"{os.getpid()}\n".encode(), 0)
    return fd


def read_records(path: Path, skipped: list[int] | None = None) -> Iterator[dict[str, Any]]:
    """The records of a results file, one at a time (never all in memory), each run id once
    (the first). A torn or corrupt line is skipped (its line number appended to ``skipped``);
    the lines after it are read as usual."""
    seen: set[str] = set()
    with open(path, "rb") as f:
        for n, line in enumerate(f, 1):
            if not line.strip():
                continue
            try:
                rec = json.loads(line.decode())  # str: json skips guessing the encoding
            except (ValueError, RecursionError):  # torn, corrupt, not UTF-8
                rec = None
            if not isinstance(rec, dict) or not isinstance(rec.get("run_id"), str):
                if skipped is not None:
                    skipped.append(n)
                continue
            if rec["run_id"] not in seen:
                seen.add(rec["run_id"])
                yield rec


def json_default(o: Any) -> Any:
    """JSON for numpy scalars and paths (and a string for anything else)."""
    if hasattr(o, "item"):
        return o.item()
    return str(o)


def _fsync_dir(path: Path) -> None:
    fd = os.open(path, os.O_RDONLY | os.O_DIRECTORY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


class ResultsStore:
    """``DIR/results.jsonl`` and ``DIR/soak.json`` of one soak."""

    def __init__(self, out: Path) -> None:
        self.out = out
        self.results_path = out / RESULTS_NAME
        self.manifest_path = out / MANIFEST_NAME

    def append(self, rec: dict[str, Any]) -> None:
        """One record, one line: written, flushed and fsynced before this returns."""
        line = json.dumps(rec, default=json_default) + "\n"
        new = not self.results_path.exists()
        with open(self.results_path, "a") as f:
            f.write(line)
            f.flush()
            os.fsync(f.fileno())
        if new:
            _fsync_dir(self.out)

    def records(self, skipped: list[int] | None = None) -> Iterator[dict[str, Any]]:
        """The readable records (``read_records``); none if there is no file yet."""
        if self.results_path.exists():
            yield from read_records(self.results_path, skipped)

    def close_torn_tail(self) -> None:
        """A last line without its newline (killed mid-write) gets one, so the next record
        starts on a line of its own; the torn line itself stays (it is skipped on reading)."""
        if not self.results_path.exists():
            return
        with open(self.results_path, "rb") as f:
            size = f.seek(0, os.SEEK_END)
            torn = size > 0 and f.seek(size - 1) >= 0 and f.read(1) != b"\n"
        if torn:
            with open(self.results_path, "ab") as f:
                f.write(b"\n")
                f.flush()
                os.fsync(f.fileno())

    def read_manifest(self) -> dict[str, Any]:
        try:
            data = json.loads(self.manifest_path.read_text())
        except (OSError, ValueError) as e:
            raise SoakError(f"{self.manifest_path}: unreadable: {e}") from None
        if not isinstance(data, dict):
            raise SoakError(f"{self.manifest_path}: unreadable: not a JSON object")
        return data

    def write_manifest(self, data: dict[str, Any]) -> None:
        write_json_atomic(self.manifest_path, data)
