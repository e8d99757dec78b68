"""The soak's records survive, once: results.jsonl lines that are torn or corrupt are skipped
(never a reason to drop the lines after them), torn truth-log rows are skipped, and a soak
--out is taken under an exclusive lock that a second process is refused."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

from sitl_harness.soak import SoakError, lock_out, read_records, read_truth


def _rec(run_id: str, status: str = "pass") -> bytes:
    return json.dumps({"run_id": run_id, "status": status}).encode() + b"\n"


def test_corrupt_lines_are_skipped_and_the_rest_is_read(tmp_path):
    p = tmp_path / "results.jsonl"
    p.write_bytes(
        _rec("r000000")
        + b'{"run_id": "r000001", "sta\n'  # torn, then appended after
        + b"\xff\xfe not utf-8\n"
        + b"[1, 2]\n"  # JSON, not a record
        + (b"[" * 3000 + b"\n")  # deep nesting
        + _rec("r000001")
        + b"\n"
        + _rec("r000000", "fail")  # the same run again: the first one counts
        + _rec("r000002")
        + b'{"run_id": "r000003"'  # torn tail, no newline
    )
    skipped: list[int] = []
    recs = list(read_records(p, skipped))
    assert [(r["run_id"], r["status"]) for r in recs] == [
        ("r000000", "pass"),
        ("r000001", "pass"),
        ("r000002", "pass"),
    ]
    assert skipped == [2, 3, 4, 5, 10]


def test_a_complete_last_record_without_its_newline_counts(tmp_path):
    p = tmp_path / "results.jsonl"
    p.write_bytes(_rec("r000000") + _rec("r000001")[:-1])
    assert [r["run_id"] for r in read_records(p)] == ["r000000", "r000001"]


TRUTH_HEAD = "t,lat,lon,alt,d,vd,armed,pos_valid,gps_fault,link_fault,mode\n"


def _row(t: float) -> str:
    return f"{t},-33.86,151.21,10.0,-10.0,0.0,1,1,,,Offboard\n"


def test_torn_truth_rows_are_skipped(tmp_path):
    p = tmp_path / "truth.csv"
    p.write_text(
        TRUTH_HEAD
        + _row(0.0)
        + "0.1,-33.86,151.21\n"  # missing fields
        + _row(0.2)
        + "0.3,-33.86,x,10.0,-10.0,0.0,1,1,,,Offboard\n"  # not a number
        + "0.4,-33.86,151.21,10.0,-10.0,0.0,1,1,,,Offboard,extra\n"  # a field too many
        + _row(0.5)
        + "0.6,-33.86,151.2"  # torn tail, no newline
    )
    truth = read_truth(p)
    assert truth["t"].tolist() == [0.0, 0.2, 0.5]
    assert truth["lat"].tolist() == [-33.86] * 3
    assert truth["mode"].tolist() == ["Offboard"] * 3


def test_a_truth_log_without_rows_or_header_is_empty(tmp_path):
    p = tmp_path / "truth.csv"
    for text in ("", TRUTH_HEAD, "junk\n1,2\n", TRUTH_HEAD + "0.0,1,2"):
        p.write_text(text)
        assert read_truth(p) == {}


HOLD = textwrap.dedent(
    """
    import sys
    from pathlib import Path
    from sitl_harness.soak import lock_out
    fd = lock_out(Path(sys.argv[1]))
    print("locked", flush=True)
    sys.stdin.read()
    """
)


def test_the_out_lock_refuses_a_second_holder_while_the_first_lives(tmp_path):
    holder = subprocess.Popen(
        [sys.executable, "-c", HOLD, str(tmp_path)],
        stdin=subprocess.PIPE,
        stdout=subprocess.PIPE,
        text=True,
    )
    try:
        assert holder.stdout.readline().strip() == "locked"
        assert (tmp_path / "soak.lock").read_text().strip() == str(holder.pid)
        with pytest.raises(SoakError, match=rf"in use by another soak \(pid {holder.pid}\)"):
            lock_out(tmp_path, wait_s=0.5)
    finally:
        holder.stdin.close()
        holder.wait(10)
    fd = lock_out(tmp_path, wait_s=0.5)  # its holder is gone: free
    assert Path(tmp_path / "soak.lock").read_text().strip() != str(holder.pid)
    os.close(fd)


def _read_truth_by_dict(path: Path) -> dict:
    """The reference: truth.csv read with csv.DictReader, a row skipped when it has missing
    or extra fields or a number that does not parse (what read_truth must match)."""
    import csv

    import numpy as np

    from sitl_harness.soak.outcome import TRUTH_NUMBERS, TRUTH_TEXTS

    lines = path.read_bytes().decode(errors="replace").split("\n")
    lines.pop()
    reader = csv.DictReader(lines)
    if not reader.fieldnames or not set(TRUTH_NUMBERS) <= set(reader.fieldnames):
        return {}
    cols: dict = {k: [] for k in (*TRUTH_NUMBERS, *TRUTH_TEXTS)}
    for r in reader:
        if None in r or None in r.values():
            continue
        try:
            nums = [float(r[k]) for k in TRUTH_NUMBERS]
        except ValueError:
            continue
        for k, v in zip(TRUTH_NUMBERS, nums, strict=True):
            cols[k].append(v)
        for k in TRUTH_TEXTS:
            cols[k].append(r.get(k, ""))
    return {k: np.array(v) for k, v in cols.items()} if cols["t"] else {}


def test_read_truth_matches_a_dictreader_on_junk(tmp_path):
    """1,000 seeded files of good rows, torn, short, long, quoted, blank and non-numeric ones,
    headers reordered, repeated or without the text columns: the same columns as DictReader."""
    import random

    from sitl_harness.soak.outcome import TRUTH_NUMBERS, TRUTH_TEXTS

    rng = random.Random(7)
    p = tmp_path / "truth.csv"
    rows = 0
    for _ in range(1000):
        names = [*TRUTH_NUMBERS, *rng.sample(TRUTH_TEXTS, rng.randint(0, 3)), "wind_n"]
        rng.shuffle(names)
        if rng.random() < 0.1:
            names.append(rng.choice(names))  # a repeated column
        if rng.random() < 0.05:
            names.remove(rng.choice(TRUTH_NUMBERS))  # a number column missing
        lines = [",".join(names)]
        for _ in range(rng.randint(0, 30)):
            cells = [rng.choice(["", '"Auto, hold"', "Offboard"]) if n in TRUTH_TEXTS
                     else rng.choice(["1.5", "-2", "nan", "1e3"]) for n in names]  # fmt: skip
            kind = rng.random()
            if kind < 0.15:  # one cell of junk
                cells[rng.randrange(len(cells))] = rng.choice(["x", "", '"3,4"', "1..2"])
            elif kind < 0.25:
                cells = cells[: rng.randint(0, len(cells))]
            elif kind < 0.35:
                cells.append("extra")
            lines.append(",".join(cells))
        text = "\n".join(lines) + rng.choice(["\n", "", "\n0.1,2"])
        p.write_text(text)
        got, want = read_truth(p), _read_truth_by_dict(p)
        rows += len(want.get("t", []))
        assert got.keys() == want.keys(), text
        for k in want:
            assert got[k].tolist() == want[k].tolist() or (
                k in TRUTH_NUMBERS and str(got[k].tolist()) == str(want[k].tolist())
            ), (k, text)
    assert rows > 5000  # most files have rows that are read
