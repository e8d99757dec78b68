"""Drone's request policy: a request MAVSDK gave up on (TIMEOUT) is sent again while the vehicle
is still heard; any other failure, or a silent vehicle, is an error at once. The fault engine's
injection follows the same rule.

Pure code: the request is a plain coroutine function raising the errors MAVSDK raises; the end
to end case (a lossy link) is in tests/e2e/test_gps_faults.py.
"""

from __future__ import annotations

import time

import pytest
from mavsdk.plugins.action import ActionError, ActionResult
from mavsdk.plugins.failure import FailureError, FailureResult, FailureType

from sitl_harness.drone import Drone, VehicleError


class Request:
    """Fails with the given results in turn, then succeeds."""

    def __init__(self, *failures: ActionResult) -> None:
        self.failures = list(failures)
        self.calls = 0

    async def __call__(self) -> str:
        self.calls += 1
        if self.failures:
            raise ActionError(self.failures.pop(0), "land()")
        return "done"


def _heard_drone() -> tuple[Drone, list[tuple[float, str]]]:
    d = Drone(sim_speed=10.0)
    d.clock.observe(100.0, time.monotonic())  # a timestamp just arrived: the vehicle is heard
    retries: list[tuple[float, str]] = []
    d.on_command_retry = lambda t, what: retries.append((t, what))
    return d, retries


async def test_timeouts_are_retried_and_reported():
    d, retries = _heard_drone()
    req = Request(ActionResult.TIMEOUT, ActionResult.TIMEOUT)
    assert await d.request("land", req) == "done"
    assert req.calls == 3
    assert [what for _, what in retries] == ["land", "land"]
    assert all(t >= 100.0 for t, _ in retries)


async def test_gives_up_after_command_retries():
    d, retries = _heard_drone()
    req = Request(*[ActionResult.TIMEOUT] * 10)
    with pytest.raises(VehicleError, match=r"^land: TIMEOUT$"):
        await d.request("land", req)
    assert req.calls == d.command_retries + 1 == 4
    assert len(retries) == 3


async def test_a_refusal_is_not_retried():
    d, retries = _heard_drone()
    req = Request(ActionResult.COMMAND_DENIED)
    with pytest.raises(VehicleError, match=r"^arm: COMMAND_DENIED$"):
        await d.request("arm", req)
    assert req.calls == 1 and not retries


async def test_a_silent_vehicle_is_not_retried():
    d, retries = _heard_drone()
    d.clock.observe(101.0, time.monotonic() - 10.0)  # last heard 10 s (wall) ago
    req = Request(ActionResult.TIMEOUT)
    with pytest.raises(VehicleError, match="TIMEOUT"):
        await d.request("land", req)
    assert req.calls == 1 and not retries


class FlakyFailurePlugin:
    """Failure.inject that times out ``timeouts`` times, then succeeds."""

    def __init__(self, timeouts: int) -> None:
        self.timeouts = timeouts
        self.calls = 0

    async def inject(self, unit, ftype, instance) -> None:
        self.calls += 1
        if self.calls <= self.timeouts:
            raise FailureError(FailureResult.TIMEOUT, "inject()", unit, ftype, instance)


@pytest.mark.parametrize(("timeouts", "ok"), [(3, True), (4, False)])
async def test_a_timed_out_injection_is_sent_again(timeouts: int, ok: bool):
    d, _ = _heard_drone()
    d.failure = FlakyFailurePlugin(timeouts)
    if ok:
        await d.inject_gps_failure(FailureType.OFF, enable=True)
    else:
        with pytest.raises(VehicleError, match="TIMEOUT"):
            await d.inject_gps_failure(FailureType.OFF, enable=True)
    assert d.failure.calls == min(timeouts + 1, d.command_retries + 1)


class RefusingFailurePlugin:
    """Failure.inject refused with ``result`` ``times`` times (MAVSDK's own DISABLED while it
    has not yet seen SYS_FAILURE_EN = 1, or the vehicle's DENIED), then accepted."""

    def __init__(self, result: FailureResult, times: int) -> None:
        self.result, self.times, self.calls = result, times, 0

    async def inject(self, unit, ftype, instance) -> None:
        self.calls += 1
        if self.calls <= self.times:
            raise FailureError(self.result, "inject()", unit, ftype, instance)


def _recording_params(d: Drone) -> list[tuple[str, float]]:
    sets: list[tuple[str, float]] = []

    async def set_param(name: str, value: float, integer: bool = False) -> None:
        sets.append((name, value))

    d.set_param = set_param  # type: ignore[method-assign]
    return sets


async def test_the_engine_waits_out_a_slow_parameter_cache_on_wall_time_not_a_try_count():
    """30 DISABLED (0.6 s of wall time, more than 20 quick tries): still injected, with the
    re-broadcast asked again every 10 tries; a DENIED sets SYS_FAILURE_EN first."""
    d, _ = _heard_drone()
    sets = _recording_params(d)
    d.failure = RefusingFailurePlugin(FailureResult.DISABLED, 30)
    await d.inject_gps_failure(FailureType.OFF, enable=True)
    assert d.failure.calls == 31
    assert sets == [("SYS_FAILURE_EN", 0), ("SYS_FAILURE_EN", 1)] * 3  # tries 5, 15, 25
    d, _ = _heard_drone()
    sets = _recording_params(d)
    d.failure = RefusingFailurePlugin(FailureResult.DENIED, 1)
    await d.inject_gps_failure(FailureType.OFF, enable=True)
    assert sets == [("SYS_FAILURE_EN", 1)] and d.failure.calls == 2


async def test_a_refused_injection_ends_at_its_wall_bound_or_at_once_when_plain():
    d, _ = _heard_drone()
    _recording_params(d)
    d.clock.stall_wall_s = 0.3
    d.failure = RefusingFailurePlugin(FailureResult.DISABLED, 10**6)
    t0 = time.monotonic()
    with pytest.raises(VehicleError, match=r"DISABLED$"):
        await d.inject_gps_failure(FailureType.OFF, enable=True)
    assert 0.3 <= time.monotonic() - t0 < 2.0  # it waited its bound, then stopped
    d, _ = _heard_drone()
    d.failure = RefusingFailurePlugin(FailureResult.DENIED, 1)
    with pytest.raises(VehicleError, match=r"DENIED$"):
        await d.inject_gps_failure(FailureType.OFF)  # plain: the caller enables injection
    assert d.failure.calls == 1
