"""pytest plugin (entry point ``pytest11: sitl_harness``): fly tests against a fake autopilot.

Options: ``--sitl-speed``, ``--sitl-seed``, ``--sitl-connect``, ``--sitl-runs``,
``--sitl-destructive``. Markers: ``sitl_home(lat, lon, alt=0)`` (where ``sitl_vehicle``'s fake
starts), ``sitl_scenarios(*patterns)``, ``sitl_destructive`` (kills, disarms in the air or
injects failures: skipped against ``--sitl-connect`` unless ``--sitl-destructive``).
Fixtures:

* ``sitl_config`` — the options above, as a dataclass.
* ``sitl_vehicle_factory`` — ``sitl_vehicle_factory(home=(lat, lon, alt), seed=..,
  params={..})`` launches one more fake autopilot and returns its MAVSDK URL (all stopped
  after the test); with ``--sitl-connect`` it returns that URL.
* ``sitl_vehicle`` — a fake autopilot process on a free port (home at ``sitl_home``'s, else
  PX4 SITL's), or the external ``--sitl-connect`` URL; the MAVSDK URL.
* ``drone`` — a connected :class:`~sitl_harness.drone.Drone`.
* ``card`` — a :class:`~sitl_harness.flightcard.FlightCard` on that drone.
* ``sitl_scenario`` — parametrised over the scenario files (narrow it with
  ``@pytest.mark.sitl_scenarios("flight_test_*")``).
* ``fly_scenario`` — ``await fly_scenario(scenario, **overrides)`` flies a whole mission and
  returns its :class:`~sitl_harness.mission.FlightOutcome` (records in a tmp dir, or under
  ``--sitl-runs``).

An ``async def`` test that uses these fixtures runs on pytest-asyncio without any asyncio
configuration of the user's (the plugin marks it ``asyncio``), on the harness's event loop
(uvloop, see :mod:`sitl_harness.event_loop`; pytest-asyncio >= 1.4 asks for it). Every other
async test gets asyncio's own loop, as without the plugin.
"""

from __future__ import annotations

import asyncio
import fnmatch
import inspect
import re
from collections.abc import Callable, Generator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pytest
import pytest_asyncio

from fake_autopilot import simspeed
from fake_autopilot.launcher import LaunchOptions, launch

from . import argtypes, event_loop
from .drone import Drone
from .flightcard import FlightCard
from .mission import FlightOptions, fly
from .scenario import Scenario, find_scenarios, load_scenario


@dataclass(frozen=True)
class SitlConfig:
    sim_speed: float
    seed: int | None
    connect: str | None
    runs: Path | None
    destructive: bool = False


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
    g.addoption(
        "--sitl-destructive",
        action="store_true",
        help="also run the tests marked sitl_destructive (kill, disarm in the air, injected "
        "failures) against the --sitl-connect vehicle; without it they are skipped there",
    )


def pytest_configure(config: pytest.Config) -> None:
    config.addinivalue_line("markers", "sitl: flies a vehicle through MAVSDK (end to end)")
    config.addinivalue_line(
        "markers", "sitl_scenarios(*patterns): scenario names/globs for the sitl_scenario fixture"
    )
    config.addinivalue_line("markers", "soak: long soak campaigns (run with -m soak)")
    config.addinivalue_line(
        "markers", "sitl_home(lat, lon, alt=0): where the sitl_vehicle fixture's fake starts"
    )
    config.addinivalue_line(
        "markers",
        "sitl_destructive: kills, disarms in the air or injects failures; skipped against "
        "--sitl-connect unless --sitl-destructive",
    )


# The fixtures an async test of a vehicle uses; such a test is marked asyncio for the user.
ASYNC_FIXTURES = frozenset({"drone", "card", "fly_scenario"})


@pytest.hookimpl(hookwrapper=True, trylast=True)
def pytest_pycollect_makeitem(collector: Any, name: str, obj: object) -> Generator[None, Any, None]:
    """Mark ``async def`` tests that use the plugin's vehicle fixtures ``asyncio`` (inside
    pytest-asyncio's own wrapper, which then runs them in its strict mode as well)."""
    outcome = yield
    result = outcome.get_result()
    items = result if isinstance(result, list) else [result]
    for item in items:
        if (
            isinstance(item, pytest.Function)
            and inspect.iscoroutinefunction(getattr(item, "obj", None))
            and ASYNC_FIXTURES & set(item.fixturenames)
            and item.get_closest_marker("asyncio") is None
        ):
            item.add_marker(pytest.mark.asyncio)


@pytest.hookimpl(optionalhook=True)
def pytest_asyncio_loop_factories(
    config: pytest.Config, item: pytest.Item
) -> dict[str, Callable[[], asyncio.AbstractEventLoop]]:
    """pytest-asyncio's loop for ``item``: the harness's for a test of a vehicle, asyncio's own
    (under whatever policy is set) for any other."""
    if ASYNC_FIXTURES & set(getattr(item, "fixturenames", ())):
        return event_loop.named_factory()
    return {"asyncio": asyncio.new_event_loop}


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    if not config.getoption("--sitl-connect") or config.getoption("--sitl-destructive"):
        return
    skip = pytest.mark.skip(
        reason="destructive (kill / disarm in the air / injected failure): not run against "
        "--sitl-connect without --sitl-destructive"
    )
    for item in items:
        if item.get_closest_marker("sitl_destructive"):
            item.add_marker(skip)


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
        sim_speed=pytestconfig.getoption("--sitl-speed"),
        seed=pytestconfig.getoption("--sitl-seed"),
        connect=pytestconfig.getoption("--sitl-connect"),
        runs=pytestconfig.getoption("--sitl-runs"),
        destructive=pytestconfig.getoption("--sitl-destructive"),
    )


@pytest.fixture
def sitl_scenario(request: pytest.FixtureRequest) -> Scenario:
    return load_scenario(find_scenarios()[request.param])


_LAUNCHED: dict[str, Any] = {}
"""The fakes ``sitl_vehicle_factory`` launched, by URL: ``drone`` learns from them when its
vehicle's process is gone (``Drone.vehicle_exit``)."""


@pytest.fixture
def sitl_vehicle_factory(sitl_config: SitlConfig) -> Generator[Callable[..., str]]:
    launched: list[Any] = []

    def make(
        home: tuple[float, ...] | None = None,
        seed: int | None = None,
        params: dict[str, float] | None = None,
    ) -> str:
        """Launch a fake autopilot (home ``(lat, lon[, alt])``); its MAVSDK URL."""
        if sitl_config.connect:
            return sitl_config.connect
        if home is not None:
            home = (float(home[0]), float(home[1]), float(home[2]) if len(home) > 2 else 0.0)
        opts = LaunchOptions(
            lockstep=True,
            seed=(sitl_config.seed or 0) if seed is None else seed,
            home=home,
            params=dict(params or {}),
        )
        ap = launch(opts)
        launched.append(ap)
        _LAUNCHED[ap.mavsdk_url] = ap
        return ap.mavsdk_url

    try:
        yield make
    finally:
        for ap in launched:
            _LAUNCHED.pop(ap.mavsdk_url, None)
            ap.stop()


@pytest.fixture
def sitl_vehicle(request: pytest.FixtureRequest, sitl_vehicle_factory: Callable[..., str]) -> str:
    marker = request.node.get_closest_marker("sitl_home")
    return sitl_vehicle_factory(home=tuple(marker.args) if marker else None)


@pytest_asyncio.fixture
async def drone(sitl_vehicle: str, sitl_config: SitlConfig):
    d = Drone(1.0) if sitl_config.connect else Drone(sitl_config.sim_speed, lockstep=True)
    if sitl_vehicle in _LAUNCHED:
        d.vehicle_exit = _LAUNCHED[sitl_vehicle].exit_reason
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
            sim_speed=sitl_config.sim_speed,
            seed=sitl_config.seed,
            connect_url=sitl_config.connect,
            run_dir=_run_dir(sitl_config, tmp_path, request.node.name, sc.name),
        )
        return await fly(sc, opts)

    return _fly
