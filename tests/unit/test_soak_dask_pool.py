"""The Dask path's pure pieces: the --scheduler address, and a run directory shipped back
with its result (packed on the worker, unpacked into the client's --out, confined to it)."""

from __future__ import annotations

import io
import tarfile

import pytest

from sitl_harness.soak import SoakError
from sitl_harness.soak.dask_pool import pack, parse_address, unpack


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
