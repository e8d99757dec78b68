"""The pytest plugin as a user meets it: the README's test file, copied into an empty
directory (no conftest, no pytest or asyncio configuration), run by pytest in a subprocess
with the plugin loaded from its entry point, passes as written."""

from __future__ import annotations

import math
import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

from fake_autopilot import simspeed

pytestmark = pytest.mark.sitl

README = Path(__file__).resolve().parents[2] / "README.md"


def _readme_test_file() -> str:
    text = README.read_text()
    section = text[text.index("### Writing a test with the plugin") :]
    block = re.search(r"```python\n(.*?)```", section, re.S)
    assert block, "no python block in the README's pytest section"
    return block.group(1)


def _pytest(project: Path, *args: str) -> subprocess.CompletedProcess:
    env = {k: v for k, v in os.environ.items() if not k.startswith("PYTEST")}
    return subprocess.run(
        [sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", *args],
        cwd=project, env=env, capture_output=True, text=True, timeout=240,
    )  # fmt: skip


def test_the_readme_test_file_passes_in_a_fresh_project(tmp_path, sitl_config):
    (tmp_path / "test_user_line.py").write_text(_readme_test_file())
    p = _pytest(tmp_path, "--sitl-speed", str(simspeed.format_speed(sitl_config.sim_speed)))
    assert p.returncode == 0, p.stdout[-3000:] + p.stderr[-2000:]
    assert "1 passed" in p.stdout
    assert "asyncio" not in (tmp_path / "test_user_line.py").read_text().replace(
        "pytest-asyncio", ""
    ), "the README's example configures asyncio itself"
    assert not any(tmp_path.glob("*.ini")) and not (tmp_path / "pyproject.toml").exists()


def test_a_far_start_is_refused_with_the_clis_message(tmp_path, sitl_config):
    """Without ``sitl_home`` the fake starts at PX4 SITL's home in Zürich: the paper's A1 is
    thousands of km away and ``card.track`` refuses, as ``sitl-harness fly`` would."""
    user = _readme_test_file().replace("@pytest.mark.sitl_home(*A1)", "")
    (tmp_path / "test_user_far.py").write_text(user)
    p = _pytest(tmp_path, "--sitl-speed", str(simspeed.format_speed(sitl_config.sim_speed)))
    assert p.returncode == 1, p.stdout[-3000:]
    m = re.search(r"A1 is ([\d.]+) km from the vehicle, more than "
                  r"mission\.max_start_distance_m = 100 m: put the vehicle's home at A1 or "
                  r"raise the limit", p.stdout)  # fmt: skip
    assert m, p.stdout[-3000:]
    # The runner measures the straight line (chord) through the Earth: WGS84 ECEF distance.
    zurich, a1 = (47.397742, 8.545594), (10.250546006300228, 105.96175657854099)
    assert float(m.group(1)) == pytest.approx(math.dist(_ecef(*zurich), _ecef(*a1)) / 1e3, abs=0.1)


def _ecef(lat: float, lon: float) -> tuple[float, float, float]:
    a, f = 6378137.0, 1 / 298.257223563
    e2 = f * (2 - f)
    phi, lam = math.radians(lat), math.radians(lon)
    n = a / math.sqrt(1 - e2 * math.sin(phi) ** 2)
    return (
        n * math.cos(phi) * math.cos(lam),
        n * math.cos(phi) * math.sin(lam),
        n * (1 - e2) * math.sin(phi),
    )


def test_destructive_tests_skip_against_an_external_vehicle_unless_asked(tmp_path):
    (tmp_path / "test_destructive.py").write_text(
        "import pytest\n\n\n@pytest.mark.sitl_destructive\ndef test_kill():\n    pass\n"
    )
    external = ("--sitl-connect", "udpin://127.0.0.1:14540")
    assert "1 passed" in _pytest(tmp_path).stdout  # the bundled fake: always run
    skipped = _pytest(tmp_path, *external, "-rs").stdout
    assert "1 skipped" in skipped and "not run against --sitl-connect" in skipped
    assert "1 passed" in _pytest(tmp_path, *external, "--sitl-destructive").stdout
