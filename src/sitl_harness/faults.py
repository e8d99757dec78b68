"""The fault engine: a scenario's ``[[faults]]``, validated and fired (``docs/gps-faults.md``).

Kinds: the GPS faults ``off``, ``stuck``, ``jump``, ``drift``, ``degraded``, ``intermittent``,
``slow``, ``delayed``, and the link faults ``link_outage`` and ``link_degraded``. Each entry has
one trigger and a ``duration_s`` (0: until the end of the flight), plus per-kind knobs
(``fault_plan.KNOBS``). A jump or drift goes towards ``bearing_deg`` (from north) or, by default,
``relative_bearing_deg`` from the A1->A2 course (90, the default: to the right of the track,
so the error is all cross-track).

Two ways to fire them:

* ``at_s`` (sim time) on the bundled fake autopilot goes in its own timeline
  (``fault_plan.timeline_entries``): exact to one physics step, and it works before MAVSDK is
  connected;
* ``at_stage`` / ``at_along_fraction`` (and ``at_s`` on an external vehicle) are fired by
  :class:`ScenarioFaults`, the runner's hooks, through MAVSDK only: ``SYS_FAILURE_EN = 1`` and
  the fault's knobs (``SIM_GPS_*``, ``SIM_LINK_*``) with the Param plugin, then
  ``Failure.inject(SENSOR_GPS, type, 0)``, and ``inject(..., OK, 0)`` after ``duration_s`` of
  sim time. A link outage is a window the vehicle opens itself (``SIM_LINK_OUT_AT`` /
  ``SIM_LINK_OUT_S``): during it nothing could reach the vehicle to close it.

Every injection and clearing is recorded as a ``fault`` event (``events.jsonl``) with the sim
time it took effect, so metrics use the real onset, not the planned one.
"""

from __future__ import annotations

import asyncio
import contextlib
from dataclasses import dataclass, field
from typing import Any

from mavsdk.asyncio.plugins.failure import FailureType

from .fault_plan import PlannedFault, plan_faults
from .runner import MissionHooks, Stage
from .scenario import Scenario

# The planning half (kinds, knobs, plan_faults, the timeline) is fault_plan, light enough for
# the CLI's checks.

# MAV_CMD_INJECT_FAILURE types (fake_autopilot.autopilot.FAILURE_TYPES).
_FAILURE_TYPE = {
    "off": FailureType.OFF,
    "stuck": FailureType.STUCK,
    "jump": FailureType.WRONG,  # with SIM_GPS_DRIFT = 0
    "drift": FailureType.WRONG,  # with SIM_GPS_DRIFT > 0
    "degraded": FailureType.GARBAGE,
    "slow": FailureType.SLOW,
    "delayed": FailureType.DELAYED,
    "intermittent": FailureType.INTERMITTENT,
}
OUTAGE_LEAD_S = 0.3  # a link outage opens this long after it is asked for (the ACK gets out)


@dataclass
class _Active:
    fault: PlannedFault
    t_on: float
    clear_task: asyncio.Task | None = None
    cleared: bool = False


@dataclass
class ScenarioFaults(MissionHooks):
    """Fires a scenario's stage- and along-track-relative faults through MAVSDK.

    ``timed=True`` also fires the ``at_s`` ones by the vehicle's clock (for an external
    vehicle; the bundled fake runs those from its own timeline). Failures to inject are
    recorded (``errors``, a ``fault_error`` event) and never stop the mission.
    """

    scenario: Scenario
    drone: Any  # sitl_harness.drone.Drone
    recorder: Any  # sitl_harness.records.RunRecorder
    timed: bool = False
    errors: list[str] = field(default_factory=list)
    injected: list[tuple[float, str]] = field(default_factory=list)

    def __post_init__(self) -> None:
        self.plan = [p for p in plan_faults(self.scenario) if self.timed or p.at_s is None]
        self._fired: set[int] = set()
        self._tasks: set[asyncio.Task] = set()
        self._active: dict[int, _Active] = {}
        self._lock = asyncio.Lock()
        self._prepared: asyncio.Task | None = None
        self._params_set: dict[str, float] = {}
        self._connected = False

    # -- hooks -------------------------------------------------------------------------------
    def stage_started(self, stage: Stage, t: float) -> None:
        if not self.plan:
            return
        if stage == Stage.CONNECT:
            return  # nothing to talk to yet: "connect" faults fire once connected (ready)
        if not self._connected:
            self._connected = True
            self._prepared = self._spawn(self._prepare())
            for p in self.plan:
                if p.at_stage == "connect":
                    self._fire_soon(p)
                if p.at_s is not None:
                    self._spawn(self._fire_at(p))
        for p in self.plan:
            if p.at_stage == stage.value:
                self._fire_soon(p)

    def tracking(self, along_fraction: float, t: float) -> None:
        for p in self.plan:
            if p.at_along_fraction is not None and along_fraction >= p.at_along_fraction:
                self._fire_soon(p)

    async def close(self) -> None:
        """Cancel what is pending and clear what is still active (best effort)."""
        for task in list(self._tasks):
            task.cancel()
        for task in list(self._tasks):
            with contextlib.suppress(BaseException):
                await task
        for act in list(self._active.values()):
            if not act.cleared and act.fault.duration_s > 0:
                with contextlib.suppress(Exception):
                    await asyncio.wait_for(self._clear(act), timeout=5.0)

    # -- mechanics ---------------------------------------------------------------------------
    def _spawn(self, coro) -> asyncio.Task:
        """A fault task; in lockstep it holds sim time from now until it waits on the clock or
        ends, so a fault fires at the sim time its trigger names whatever the machine does."""
        task = asyncio.get_running_loop().create_task(coro)
        self.drone.clock.join(task)
        self._tasks.add(task)
        task.add_done_callback(self._tasks.discard)
        return task

    def _fire_soon(self, p: PlannedFault) -> None:
        if p.index in self._fired:
            return
        self._fired.add(p.index)
        self._spawn(self._fire(p))

    def _event(self, **data: Any) -> None:
        self.recorder.event(self.drone.clock.now(), "fault", **data)

    def _error(self, p: PlannedFault, what: str) -> None:
        msg = f"faults[{p.index}] {p.kind}: {what}"
        self.errors.append(msg)
        self.recorder.event(self.drone.clock.now(), "fault_error", error=msg)

    async def _prepare(self) -> None:
        """Enable failure injection and set the first GPS fault's knobs ahead of time, so the
        injection itself is one command when the trigger comes."""
        try:
            await self.drone.set_param("SYS_FAILURE_EN", 1, integer=True)
            first = next((p for p in self.plan if not p.is_link), None)
            if first is not None:
                await self._set_params(first.params)
        except Exception as e:  # logged; the injection retries what it needs
            self.recorder.event(self.drone.clock.now(), "fault_error", error=f"prepare: {e}")

    async def _set_params(self, params: dict[str, float]) -> None:
        for name, value in params.items():
            if self._params_set.get(name) == value:
                continue
            await self.drone.set_param(name, value)
            self._params_set[name] = value

    async def _fire_at(self, p: PlannedFault) -> None:
        await self.drone.clock.sleep_until(float(p.at_s or 0.0))
        self._fire_soon(p)

    async def _fire(self, p: PlannedFault) -> None:
        t_req = self.drone.clock.now()
        try:
            if self._prepared is not None:
                await asyncio.shield(self._prepared)
            async with self._lock:
                if p.kind == "link_outage":
                    t_on = await self._open_outage(p)
                elif p.is_link:
                    await self._set_params(p.params)
                    t_on = self.drone.clock.now()
                else:
                    await self._set_params(p.params)
                    await self.drone.inject_gps_failure(_FAILURE_TYPE[p.kind], enable=True)
                    t_on = self.drone.clock.now()
        except asyncio.CancelledError:
            raise
        except Exception as e:
            reason = getattr(e, "reason", "") or getattr(getattr(e, "result", None), "name", e)
            self._error(p, f"inject failed: {reason}")
            return
        act = _Active(p, t_on)
        self._active[p.index] = act
        self.injected.append((t_on, p.kind))
        self._event(action="inject", fault=p.kind, index=p.index, t_request=round(t_req, 4),
                    duration_s=p.duration_s, **p.knobs)  # fmt: skip
        if p.duration_s > 0 and p.kind != "link_outage":
            act.clear_task = self._spawn(self._clear_after(act))
        elif p.kind == "link_outage":
            act.cleared = True  # the vehicle closes its own window

    async def _open_outage(self, p: PlannedFault) -> float:
        t_on = self.drone.clock.now() + OUTAGE_LEAD_S
        await self.drone.set_param("SIM_LINK_OUT_S", p.duration_s)
        await self.drone.set_param("SIM_LINK_OUT_AT", t_on)
        return t_on

    async def _clear_after(self, act: _Active) -> None:
        await self.drone.clock.sleep_until(act.t_on + act.fault.duration_s)
        async with self._lock:
            await self._clear(act)

    async def _clear(self, act: _Active) -> None:
        if act.cleared:
            return
        p = act.fault
        try:
            if p.is_link:
                await self._set_params(dict.fromkeys(p.params, 0.0))
            else:
                await self.drone.inject_gps_failure(FailureType.OK, enable=True)
        except Exception as e:
            self._error(p, f"clear failed: {getattr(getattr(e, 'result', None), 'name', e)}")
            return
        act.cleared = True
        self._event(action="clear", fault=p.kind, index=p.index)
