"""The Dask path's pure pieces: the --scheduler address, a run directory shipped back with its
result (packed on the worker, unpacked into the client's --out, confined to it), and what the
task does with a run's files by --keep-passing."""

from __future__ import annotations

import io
import socket
import tarfile
import tempfile
from pathlib import Path

import pytest

from sitl_harness.soak import SoakError
from sitl_harness.soak.dask_pool import ARTIFACTS, KEPT_ROOT, pack, parse_address, unpack
from sitl_harness.soak.usage import KEEP_PASSING


@pytest.mark.parametrize(
    "good", ["tcp://127.0.0.1:8786", "tcp://node-3.cluster:1", "tcp://[::1]:8786"]
)
def test_a_scheduler_address_is_tcp_host_port(good):
    assert parse_address(good) == good


@pytest.mark.parametrize(
    "bad", ["127.0.0.1:8786", "tcp://host", "tcp://host:0", "tcp://host:65536", "-h", ""]
)
def test_anything_else_is_refused_naming_it(bad):
    with pytest.raises(SoakError, match="expected tcp://HOST:PORT"):
        parse_address(bad)


def test_a_run_directory_round_trips(tmp_path):
    run = tmp_path / "run"
    run.mkdir()
    (run / "summary.json").write_text('{"ok": false}\n')
    (run / "truth.csv").write_bytes(b"t,lat\n0.0,-33.9\n")
    (run / "plots").mkdir()
    (run / "plots" / "track.png").write_bytes(b"\x89PNG" + bytes(range(256)))
    dest = tmp_path / "out" / "r000003"
    unpack(pack(run), dest)
    for p in ("summary.json", "truth.csv", "plots/track.png"):
        assert (dest / p).read_bytes() == (run / p).read_bytes()


def test_a_member_outside_the_destination_is_refused(tmp_path):
    buf = io.BytesIO()
    with tarfile.open(fileobj=buf, mode="w:gz") as tar:
        info = tarfile.TarInfo("../escaped.txt")
        info.size = 2
        tar.addfile(info, io.BytesIO(b"hi"))
    with pytest.raises(tarfile.TarError):
        unpack(buf.getvalue(), tmp_path / "dest")
    assert not (tmp_path / "escaped.txt").exists()


# -- what fly_remote does with a run's files (--keep-passing), the flight stood in for ---------


def _fly_remote(monkeypatch, tmp_path, status: str, keep: str) -> dict:
    """``fly_remote`` with its one flight replaced by one that writes a run directory."""
    from sitl_harness.soak import dask_pool

    def flight(sup, payload, timeout_s):
        run = Path(payload["run_dir"])
        (run / "summary.json").write_text('{"outcome": "completed"}\n')
        assert Path(payload["scenario_path"]).read_bytes() == b"[scenario]\n"
        return {"status": status, "reasons": [], "fake_port": None}

    monkeypatch.setattr(dask_pool, "fly_attempt", flight)
    monkeypatch.setattr(tempfile, "tempdir", str(tmp_path / "tmp"))
    (tmp_path / "tmp").mkdir(exist_ok=True)
    work = tmp_path / "work"
    work.mkdir(exist_ok=True)
    payload = {"run_id": "r000009"}
    rec = dask_pool.fly_remote(payload, b"[scenario]\n", 30.0, 0, str(work), keep, "c-1234")
    assert list(work.iterdir()) == []  # nothing of the flight is left where it flew
    return rec


@pytest.mark.parametrize("keep", KEEP_PASSING)
def test_a_failed_run_ships_back_whatever_keep_passing_says(monkeypatch, tmp_path, keep):
    rec = _fly_remote(monkeypatch, tmp_path, "fail", keep)
    unpack(rec[ARTIFACTS], tmp_path / "back")
    assert (tmp_path / "back" / "summary.json").is_file() and "records" not in rec


def test_a_passing_run_is_deleted_by_default(monkeypatch, tmp_path):
    rec = _fly_remote(monkeypatch, tmp_path, "pass", "none")
    assert ARTIFACTS not in rec and "records" not in rec
    assert not (tmp_path / "tmp" / KEPT_ROOT).exists()


def test_a_passing_run_is_shipped_back_to_the_client(monkeypatch, tmp_path):
    rec = _fly_remote(monkeypatch, tmp_path, "pass", "client")
    unpack(rec[ARTIFACTS], tmp_path / "back")
    assert (tmp_path / "back" / "summary.json").is_file()


def test_a_passing_run_is_kept_on_its_worker(monkeypatch, tmp_path):
    rec = _fly_remote(monkeypatch, tmp_path, "pass", "worker")
    kept = tmp_path / "tmp" / KEPT_ROOT / "c-1234" / "r000009"
    assert rec["records"] == str(kept) and rec["records_host"] == socket.gethostname()
    assert (kept / "summary.json").is_file() and ARTIFACTS not in rec
    # Flown again (a worker lost mid-mission): the newer flight's files replace the older.
    (kept / "stale").write_text("x")
    _fly_remote(monkeypatch, tmp_path, "pass", "worker")
    assert sorted(p.name for p in kept.iterdir()) == ["summary.json"]


def test_dask_env_gives_an_external_process_the_soaks_settings():
    """The variables of ``dask_env`` (for an external scheduler and workers) read back, through
    Dask's own parser, as ``QUIET_DASK``; and each setting is one Dask knows."""
    import dask
    import distributed  # noqa: F401 (its defaults, the "distributed." keys, are Dask's once imported)

    from sitl_harness.soak.dask_pool import QUIET_DASK, dask_env

    cfg = dask.config.collect_env(dask_env())
    for key, value in QUIET_DASK.items():
        assert dask.config.get(key, config=cfg) == value
        assert dask.config.get(key) is not None  # a real key of Dask's defaults
