"""The compiled step modules (``fake_autopilot/native.py``) fly the very flight the Python
source flies: flight_test_3 through MAVSDK in lockstep, once on the mypyc build and once with
``SITL_NATIVE=0``, writes byte-identical truth, telemetry and table files.

Each flight runs in its own process, so its fake autopilot (forked from that process's fork
server, which imports the package under the same environment) is compiled or not with it.
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

from fake_autopilot import native

pytestmark = [
    pytest.mark.sitl,
    pytest.mark.skipif(
        not native.fresh(), reason="no fresh native build: python -m fake_autopilot.native_build"
    ),
]

FILES = ("truth.csv", "telemetry.csv", "table.csv")
FLY = """
import asyncio, sys
from pathlib import Path
from fake_autopilot import native
from sitl_harness.export import export_run
from sitl_harness.mission import FlightOptions, fly
from sitl_harness.scenario import find_scenarios, load_scenario

run = Path(sys.argv[1])
out = asyncio.run(fly(load_scenario(find_scenarios()["flight_test_3"]), FlightOptions(run_dir=run)))
assert out.ok, f"{out.result.stage}: {out.result.reason}"
export_run(run, plots=False)
print("compiled" if native.in_use() else "python")
"""


def _fly(run_dir: Path, compiled: bool) -> dict[str, bytes]:
    env = dict(os.environ, **{native.ENV: "1" if compiled else "0"})
    p = subprocess.run([sys.executable, "-c", FLY, str(run_dir)], cwd=run_dir.parent, env=env,
                       capture_output=True, text=True, timeout=180)  # fmt: skip
    assert p.returncode == 0, p.stderr[-3000:]
    assert p.stdout.split()[-1] == ("compiled" if compiled else "python")
    return {name: (run_dir / name).read_bytes() for name in FILES}


def test_compiled_and_python_fly_the_same_files(tmp_path):
    compiled = _fly(tmp_path / "compiled", compiled=True)
    python = _fly(tmp_path / "python", compiled=False)
    for name in FILES:
        assert compiled[name] == python[name], f"{name}: the compiled fake flew differently"
