"""pytest plugin (entry point ``pytest11: sitl_harness``): fly tests against a fake autopilot.

Options: ``--sitl-speed``, ``--sitl-seed``, ``--sitl-connect``, ``--sitl-runs``.
Fixtures:

* ``sitl_config`` — the options above, as a dataclass.
* ``sitl_vehicle`` — a fake autopilot process on a free port (home at PX4 SITL's), or the
  external ``--sitl-connect`` URL; yields the MAVSDK URL.
* ``drone`` — a connected :class:`~sitl_harness.drone.Drone`.
* ``card`` — a :class:`~sitl_harness.flightcard.FlightCard` on that drone.
* ``sitl_scenario`` — parametrised over the scenario files (narrow it with
  ``@pytest.mark.sitl_scenarios("flight_test_*")``).
* ``fly_scenario`` — ``await fly_scenario(scenario, **overrides)`` flies a whole mission and
  returns its :class:`~sitl_harness.mission.FlightOutcome` (records in a tmp dir, or under
  ``--sitl-runs``).
"""

from __future__ import annotations

import fnmatch
import re
from dataclasses import dataclass
from pathlib import Path

import pytest
import pytest_asyncio

from fake_autopilot import simspeed
from fake_autopilot.launcher import LaunchOptions, launch

from . import argtypes
from .drone import Drone
from .flightcard import FlightCard
from .mission import FlightOptions, fly
from .scenario import Scenario, find_scenarios, load_scenario


@dataclass(frozen=True)
class SitlConfig:
    speed: float
    seed: int | None
    connect: str | None
    runs: Path | None


def pytest_addoption(parser: pytest.Parser) -> None:
    g = parser.getgroup("sitl", "sitl-harness: fly against a (fake) autopilot")
    g.addoption(
        "--sitl-speed",
        type=argtypes.sim_speed,
        default=simspeed.HARNESS_DEFAULT,
        metavar="X|max",
        help="at most this many times real time for the bundled fake autopilot, which runs in "
        "lockstep with the test (default max: as fast as it computes); a flight's result "
        "does not depend on it",
    )
    g.addoption(
        "--sitl-seed",
        type=int,
        default=None,
        help="seed for every fake autopilot (default: each scenario's own)",
    )
    g.addoption(
        "--sitl-connect",
        default=None,
        metavar="URL",
        help="fly an external MAVLink system (e.g. PX4 SITL: udpin://0.0.0.0:14540) "
        "instead of launching the fake autopilot",
    )
    g.addoption("--sitl-runs", type=Path, default=None, metavar="DIR",
                help="keep each flight's run directory under DIR")  # fmt: skip


def pytest_configure(config: pytest.Config) -> None:
    config.addinivalue_line("markers", "sitl: flies a vehicle through MAVSDK (end to end)")
    config.addinivalue_line(
        "markers", "sitl_scenarios(*patterns): scenario names/globs for the sitl_scenario fixture"
    )
    config.addinivalue_line("markers", "soak: long soak campaigns (run with -m soak)")


def pytest_generate_tests(metafunc: pytest.Metafunc) -> None:
    if "sitl_scenario" not in metafunc.fixturenames:
        return
    patterns = ["*"]
    marker = metafunc.definition.get_closest_marker("sitl_scenarios")
    if marker and marker.args:
        patterns = list(marker.args)
    names = sorted(n for n in find_scenarios() if any(fnmatch.fnmatch(n, p) for p in patterns))
    metafunc.parametrize("sitl_scenario", names, indirect=True, ids=names)


@pytest.fixture(scope="session")
def sitl_config(pytestconfig: pytest.Config) -> SitlConfig:
    return SitlConfig(
        speed=pytestconfig.getoption("--sitl-speed"),
        seed=pytestconfig.getoption("--sitl-seed"),
        connect=pytestconfig.getoption("--sitl-connect"),
        runs=pytestconfig.getoption("--sitl-runs"),
    )


@pytest.fixture
def sitl_scenario(request: pytest.FixtureRequest) -> Scenario:
    return load_scenario(find_scenarios()[request.param])


@pytest.fixture
def sitl_vehicle(sitl_config: SitlConfig):
    if sitl_config.connect:
        yield sitl_config.connect
        return
    opts = LaunchOptions(lockstep=True, seed=sitl_config.seed or 0)
    with launch(opts) as ap:
        yield ap.mavsdk_url


@pytest_asyncio.fixture
async def drone(sitl_vehicle: str, sitl_config: SitlConfig):
    d = Drone(1.0) if sitl_config.connect else Drone(sitl_config.speed, lockstep=True)
    await d.connect(sitl_vehicle)
    try:
        yield d
    finally:
        await d.close()


@pytest_asyncio.fixture
async def card(drone: Drone) -> FlightCard:
    return FlightCard(drone)


def _run_dir(config: SitlConfig, tmp_path: Path, node: str, name: str) -> Path:
    if config.runs is None:
        return tmp_path / name
    return config.runs / re.sub(r"[^\w.-]+", "_", f"{node}-{name}")


@pytest.fixture
def fly_scenario(sitl_config: SitlConfig, tmp_path: Path, request: pytest.FixtureRequest):
    async def _fly(scenario: Scenario, **overrides):
        sc = scenario.with_overrides(**overrides) if overrides else scenario
        opts = FlightOptions(
            sim_speed=sitl_config.speed,
            seed=sitl_config.seed,
            connect_url=sitl_config.connect,
            run_dir=_run_dir(sitl_config, tmp_path, request.node.name, sc.name),
        )
        return await fly(sc, opts)

    return _fly
