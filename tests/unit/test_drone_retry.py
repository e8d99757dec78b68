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
