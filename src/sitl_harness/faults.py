"""The fault engine: a scenario's ``[[faults]]``, validated and fired (``docs/gps-faults.md``).

Kinds: the GPS faults ``off``, ``stuck``, ``jump``, ``drift``, ``degraded``, ``intermittent``,
``slow``, ``delayed``, and the link faults ``link_outage`` and ``link_degraded``. Each entry has
one trigger and a ``duration_s`` (0: until the end of the flight), plus per-kind knobs
(``KNOBS``). A jump or drift goes towards ``bearing_deg`` (from north) or, by default,
``relative_bearing_deg`` from the A1->A2 course (90, the default: to the right of the track,
so the error is all cross-track).

Two ways to fire them:

* ``at_s`` (sim time) on the bundled fake autopilot goes in its own timeline
  (``timeline_entries``): exact to one physics step, and it works before MAVSDK is connected;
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
import math
from dataclasses import dataclass, field
from typing import Any

from mavsdk.asyncio.plugins.failure import FailureType

from .runner import MissionHooks, Stage
from .scenario import FaultSpec, Scenario, ScenarioError

__all__ = [
    "GPS_KINDS",
    "KNOBS",
    "LINK_KINDS",
    "LOSS_KINDS",
    "PlannedFault",
    "ScenarioFaults",
    "plan_faults",
    "timeline_entries",
]

GPS_KINDS = ("off", "stuck", "jump", "drift", "degraded", "intermittent", "slow", "delayed")
LINK_KINDS = ("link_outage", "link_degraded")
LOSS_KINDS = ("off", "degraded", "intermittent")
"""Kinds that take the GPS away (no usable fix) rather than make it wrong."""

_BEARING = (-360.0, 360.0)
KNOBS: dict[str, dict[str, tuple[float, float]]] = {
    "off": {},
    "stuck": {},
    "jump": {"jump_m": (0.0, 1000.0), "bearing_deg": _BEARING, "relative_bearing_deg": _BEARING},
    "drift": {"drift_m_s": (0.0, 20.0), "bearing_deg": _BEARING, "relative_bearing_deg": _BEARING},
    "degraded": {"eph_growth_m_s": (0.0, 100.0)},
    "intermittent": {"period_s": (0.05, 600.0), "duty": (0.0, 1.0)},
    "slow": {"rate_hz": (0.05, 20.0)},
    "delayed": {"delay_s": (0.0, 10.0)},
    "link_outage": {},
    "link_degraded": {
        "loss_pct": (0.0, 100.0),
        "uplink_loss_pct": (0.0, 100.0),
        "latency_s": (0.0, 5.0),
        "jitter_s": (0.0, 5.0),
    },
}
DEFAULTS: dict[str, float] = {
    "jump_m": 5.0,
    "drift_m_s": 0.5,
    "relative_bearing_deg": 90.0,
    "eph_growth_m_s": 1.0,
    "period_s": 2.0,
    "duty": 0.5,
    "rate_hz": 1.0,
    "delay_s": 1.0,
}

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


@dataclass(frozen=True)
class PlannedFault:
    """One validated ``[[faults]]`` entry: its trigger, and what the vehicle is told."""

    index: int
    kind: str
    duration_s: float
    at_s: float | None
    at_stage: str | None
    at_along_fraction: float | None
    knobs: dict[str, float]  # the fake autopilot's names, bearings absolute
    params: dict[str, float]  # what the Param plugin sets before injecting (SIM_GPS_*, ...)

    @property
    def is_link(self) -> bool:
        return self.kind in LINK_KINDS

    @property
    def label(self) -> str:
        key, val = next(
            (k, v)
            for k, v in (
                ("at_s", self.at_s),
                ("at_stage", self.at_stage),
                ("at_along_fraction", self.at_along_fraction),
            )
            if v is not None
        )
        return f"{self.kind} {key}={val} for {self.duration_s:g} s"


def _plan_one(sc: Scenario, i: int, f: FaultSpec) -> PlannedFault:
    label = sc.source.name if sc.source else sc.name
    where = f"{label}: faults[{i}]"
    if f.kind not in KNOBS:
        known = ", ".join(KNOBS)
        raise ScenarioError(f"{where}.kind: unknown fault kind {f.kind!r} (known: {known})")
    allowed = KNOBS[f.kind]
    given: dict[str, float] = {}
    for key, value in f.params.items():
        if key not in allowed:
            ok = ", ".join(allowed) or "none"
            raise ScenarioError(f"{where}.{key}: unknown knob for {f.kind!r} (knobs: {ok})")
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise ScenarioError(f"{where}.{key}: expected a number, got {value!r}")
        lo, hi = allowed[key]
        if not (math.isfinite(value) and lo <= value <= hi):
            raise ScenarioError(f"{where}.{key}: must be in [{lo:g}, {hi:g}], got {value!r}")
        given[key] = float(value)
    if "bearing_deg" in given and "relative_bearing_deg" in given:
        raise ScenarioError(f"{where}: give bearing_deg or relative_bearing_deg, not both")
    v = {k: given.get(k, DEFAULTS.get(k, 0.0)) for k in allowed}
    bearing = 0.0
    if f.kind in ("jump", "drift"):
        if "bearing_deg" in given:
            bearing = given["bearing_deg"]
        else:
            bearing = math.degrees(sc.frame.bearing_rad) + v["relative_bearing_deg"]
        bearing = math.remainder(bearing, 360.0)
    knobs: dict[str, float]
    params: dict[str, float]
    if f.kind == "jump":
        knobs = {"jump_m": v["jump_m"], "jump_bearing_deg": bearing}
        params = {"SIM_GPS_JUMP": v["jump_m"], "SIM_GPS_DRIFT": 0.0, "SIM_GPS_BEAR": bearing}
    elif f.kind == "drift":
        if v["drift_m_s"] <= 0:
            raise ScenarioError(f"{where}.drift_m_s: must be > 0 for a drift")
        knobs = {"drift_m_s": v["drift_m_s"], "drift_bearing_deg": bearing}
        params = {"SIM_GPS_DRIFT": v["drift_m_s"], "SIM_GPS_BEAR": bearing}
    elif f.kind == "degraded":
        knobs = {"eph_growth_m_s": v["eph_growth_m_s"]}
        params = {"SIM_GPS_EPH_RT": v["eph_growth_m_s"]}
    elif f.kind == "intermittent":
        knobs = {"period_s": v["period_s"], "duty": v["duty"]}
        params = {"SIM_GPS_PERIOD": v["period_s"], "SIM_GPS_DUTY": v["duty"]}
    elif f.kind == "slow":
        knobs = {"rate_hz": v["rate_hz"]}
        params = {"SIM_GPS_SLOW_HZ": v["rate_hz"]}
    elif f.kind == "delayed":
        knobs = {"delay_s": v["delay_s"]}
        params = {"SIM_GPS_DELAY": v["delay_s"]}
    elif f.kind == "link_degraded":
        knobs = {k: given[k] for k in allowed if k in given}
        if not knobs:
            raise ScenarioError(
                f"{where}: link_degraded needs at least one of {', '.join(allowed)}"
            )
        names = {
            "loss_pct": "SIM_LINK_LOSS",
            "uplink_loss_pct": "SIM_LINK_ULOSS",
            "latency_s": "SIM_LINK_LAT",
            "jitter_s": "SIM_LINK_JIT",
        }
        params = {names[k]: val for k, val in knobs.items()}
    else:  # off, stuck, link_outage
        knobs, params = {}, {}
    if f.kind == "link_outage" and f.duration_s <= 0:
        raise ScenarioError(f"{where}.duration_s: a link outage needs a duration > 0")
    return PlannedFault(
        i, f.kind, f.duration_s, f.at_s, f.at_stage, f.at_along_fraction, knobs, params
    )


def plan_faults(sc: Scenario) -> list[PlannedFault]:
    """Validate every fault of ``sc``; raises :class:`ScenarioError` naming the entry."""
    return [_plan_one(sc, i, f) for i, f in enumerate(sc.faults)]


def timeline_entries(sc: Scenario) -> list[dict[str, Any]]:
    """The ``at_s`` faults as the bundled fake autopilot's timeline (``--faults`` JSON)."""
    return [
        {"kind": p.kind, "at_s": p.at_s, "duration_s": p.duration_s, **p.knobs}
        for p in plan_faults(sc)
        if p.at_s is not None
    ]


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
