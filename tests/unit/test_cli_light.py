"""The CLI refuses bad input without loading what flies: parsing and checking (``fly``,
``scenario run``, ``report``, ``soak``) import neither numpy nor MAVSDK, pymavlink, Dask,
matplotlib, the mission or the soak's campaign (a refused command line costs ~0.13 s of CPU
instead of ~0.5 s; tests/e2e/test_cli.py runs ~50 of them, each as a process of its own). Not
here: ``--gcs URL``, checked by fake_autopilot.link's parser, which loads pymavlink."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

A1 = "10.250546006300228,105.96175657854099"
A2 = "10.2503975401149,105.961759260749"
HEAVY = ("numpy", "pymap3d", "mavsdk", "grpc", "pymavlink", "dask", "distributed", "matplotlib",
         "sitl_harness.mission", "sitl_harness.faults", "sitl_harness.cli.execute",
         "sitl_harness.soak.campaign", "sitl_harness.soak.dask_pool")  # fmt: skip
_CODE = """
import contextlib, io, json, sys
from sitl_harness.cli import main
codes, errors = [], []
for argv in json.loads(sys.argv[1]):
    err = io.StringIO()
    with contextlib.redirect_stderr(err):
        codes.append(main(argv))
    errors.append(err.getvalue())
print(json.dumps({"codes": codes, "errors": errors,
                  "loaded": [m for m in json.loads(sys.argv[2]) if m in sys.modules]}))
"""


def test_bad_input_is_refused_without_loading_what_flies(tmp_path: Path):
    good = (Path(__file__).resolve().parents[2] / "scenarios" / "flight_test_1.toml").read_text()
    fault = '\n[[faults]]\nkind = "jump"\nat_s = 5.0\nduration_s = 1.0\njump_m = -3.0\n'
    (tmp_path / "bad_fault.toml").write_text(good + fault)  # refused by fault_plan
    cases = [
        (["fly", "--from", "90.5,105.96", "--to", A2], "latitude 90.5 is outside"),  # a type
        (["fly", "--from", A1, "--to", A1], "are the same point"),  # cmd_fly's checks
        (["fly", "--from", A1, "--to", "10.35,105.96"], "on its battery"),
        (["fly", "--from", "89.999,0", "--to", "89.999,90"], "from the north pole"),
        (["fly", "--from", A1, "--to", A2, "--connect", "http://x:1"], "unknown scheme"),
        (["scenario", "run", "no_such_scenario"], "unknown scenario"),
        (["scenario", "run", "bad_fault.toml"], "faults[0].jump_m: must be in"),
        (["scenario", "run", "flight_test_1", "--speed-mps", "12"], "omega_max"),
        (["report", str(tmp_path)], "not a run directory"),
        (["soak", str(tmp_path / "none.toml")], "cannot read the matrix file"),
        (["soak", str(tmp_path / "none.toml"), "--runs", "0"], "--runs must be in"),
        (["frobnicate"], "invalid choice"),
    ]
    proc = subprocess.run(
        [sys.executable, "-c", _CODE, json.dumps([a for a, _ in cases]), json.dumps(HEAVY)],
        cwd=tmp_path, capture_output=True, text=True, timeout=60,
    )  # fmt: skip
    assert proc.returncode == 0, proc.stderr
    got = json.loads(proc.stdout.splitlines()[-1])
    for (argv, message), code, err in zip(cases, got["codes"], got["errors"], strict=True):
        assert code == 2 and message in err and len(err.splitlines()) == 1, (argv, code, err)
    assert got["loaded"] == []
