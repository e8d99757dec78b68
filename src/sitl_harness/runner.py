"""The asyncio mission runner: the paper's Fig. 2/3 stages, flown through MAVSDK only.

connect -> ready -> takeoff altitude -> arm -> takeoff -> climb (goto A1 at the scenario
altitude, facing A2) -> offboard (a setpoint first) -> track A1->A2 with the guidance law at a
fixed rate of sim time -> hold at A2 -> land -> disarmed.

Two offboard interfaces (``setpoints.py``): ``attitude`` (the paper's: roll = Delta, yaw along
the course, pitch for speed and thrust for altitude, those loops closed here) and ``velocity``
(course integrated from the law's course rate, altitude by down velocity); the GPS-loss
detector and dead reckoner is ``gpswatch.py``. ``fly_line`` (climb, offboard, track, hold) and
``check_start_distance`` are public: the flight card flies the same stages. Every stage has a
sim-time timeout and fails with a ``MissionError`` naming it; on any error, a record that
cannot be written, a dead sampler or a cancellation the vehicle is commanded safe (offboard
stopped, then land) before anything is written, and the records are closed.
"""

from __future__ import annotations

import asyncio
import contextlib
import math
from collections.abc import Callable
from dataclasses import dataclass, field
from enum import StrEnum
from typing import Any

from mavsdk.asyncio.plugins.mission import MissionItem, MissionPlan
from mavsdk.asyncio.plugins.telemetry import FlightMode

from .drone import Drone, VehicleError
from .geo import wrap_pi
from .gpswatch import GpsWatch
from .guidance import GuidanceInput, guidance_step
from .records import RunRecorder
from .scenario import ControlMode, GpsLossPolicy, Scenario
from .setpoints import SetpointInterface, TrackState, interface_for
from .simclock import SimTimeout

G = 9.80665


def period_start(t: float, dt: float) -> float:
    """The control period ``t`` falls in, on the grid of multiples of ``dt`` from sim time 0:
    the tracking loop, the offboard stream and the sampler's rows (the vehicle's ticks) then
    share the lockstep clock's grid."""
    return math.floor(t / dt + 1e-6) * dt


class Stage(StrEnum):
    CONNECT = "connect"
    READY = "ready"
    TAKEOFF_ALT = "set_takeoff_altitude"
    ARM = "arm"
    TAKEOFF = "takeoff"
    CLIMB = "climb"
    OFFBOARD = "offboard"
    TRACK = "track"
    HOLD = "hold"
    LAND = "land"
    DISARM = "disarm"


class ExitStatus(StrEnum):
    """Why a mission ended."""

    COMPLETED = "completed"
    STAGE_FAILED = "stage_failed"  # a stage timed out or the vehicle refused
    FAILSAFE = "failsafe"  # the vehicle left offboard on its own
    GPS_LAND = "gps_land"  # landed early by the GPS-loss policy
    GPS_ABORT = "gps_abort"  # aborted by the GPS-loss policy
    CANCELLED = "cancelled"
    HARNESS_ERROR = "harness_error"  # a bug or an unexpected exception in the harness
    RECORDS_FAILED = "records_failed"  # a record could not be written (e.g. a full disk)


class RecordsFailed(RuntimeError):
    """A flight record could not be written: the flight stops (a flight without its records
    proves nothing)."""


class MissionError(RuntimeError):
    def __init__(self, stage: Stage, reason: str, status: ExitStatus = ExitStatus.STAGE_FAILED):
        super().__init__(f"{stage.value}: {reason}")
        self.stage, self.reason, self.status = stage, reason, status


@dataclass
class MissionResult:
    status: ExitStatus
    stage: Stage | None
    reason: str
    stage_times: dict[str, list[float]] = field(default_factory=dict)
    achieved_speed: float = math.nan
    gps_transitions: list[tuple[float, str]] = field(default_factory=list)

    @property
    def ok(self) -> bool:
        return self.status == ExitStatus.COMPLETED


@dataclass
class Progress:
    stage: str
    t: float
    along_pct: float = math.nan
    cross_m: float = math.nan
    achieved_speed: float = math.nan  # recent sim s per wall s


@dataclass
class SpeedReference:
    """The speed to fly along the line: ramp up at ``accel``, cruise, brake into A2 at
    ``brake`` (so the vehicle can stop there); zero while hovering. ``step`` returns the speed
    and its rate (the feed-forward acceleration)."""

    accel: float = 1.0  # m/s^2
    brake: float = 0.8  # m/s^2
    v: float = 0.0

    def step(self, cruise: float, remaining: float, hover: bool, dt: float) -> tuple[float, float]:
        target = 0.0 if hover else min(cruise, math.sqrt(2 * self.brake * max(remaining, 0.0)))
        prev = self.v
        self.v = max(self.v - self.brake * 2 * dt, min(self.v + self.accel * dt, target))
        return self.v, (self.v - prev) / dt


TRANSIT_FREE_M = 5.0  # a start this close is part of the climb itself


def transit_timeout_s(climb_s: float, distance_m: float, cruise_m_s: float) -> float:
    """The climb stage's budget: ``climb_s`` (the climb and the last metres) plus the transit
    beyond the first ``TRANSIT_FREE_M`` at 2/3 of ``cruise_m_s`` (a goto accelerates, brakes
    and turns; no cruise speed below 1 m/s is believed)."""
    if not (math.isfinite(cruise_m_s) and cruise_m_s >= 1.0):
        cruise_m_s = 5.0
    return climb_s + 1.5 * max(0.0, distance_m - TRANSIT_FREE_M) / cruise_m_s


def _law_row(course: float, out: Any) -> dict[str, float]:
    """The law's internals as telemetry.csv columns."""
    return {
        "course_deg": math.degrees(course), "l": out.l, "a": out.a, "e_sat": out.e,
        "N": out.N, "N_d": out.N_d, "s": out.s, "u": out.u,
        "delta_deg": math.degrees(out.tilt_rad), "course_rate": out.course_rate_rad_s,
    }  # fmt: skip


class MissionHooks:
    """Extension points the runner calls (the default does nothing): GPS-fault triggers
    relative to a stage or an along-track fraction plug in here (``sitl_harness.faults``)."""

    def stage_started(self, stage: Stage, t: float) -> None:
        """Called as each stage begins (sim time ``t``)."""

    def tracking(self, along_fraction: float, t: float) -> None:
        """Called every control period while tracking, with along-track / |A1A2|."""

    async def close(self) -> None:
        """Called once when the mission ends (cancel timers, clear faults)."""


class MissionRunner:
    """Flies one scenario on an already-constructed ``Drone``."""

    def __init__(
        self,
        scenario: Scenario,
        drone: Drone,
        url: str,
        recorder: RunRecorder | None = None,
        progress: Callable[[Progress], None] | None = None,
        hooks: MissionHooks | None = None,
    ) -> None:
        self.sc = scenario
        self.hooks = hooks or MissionHooks()
        self.drone = drone
        self.url = url
        self.rec = recorder or RunRecorder(None)
        self.progress = progress
        self.frame = scenario.frame
        self.params = scenario.guidance_params()
        self.result = MissionResult(ExitStatus.CANCELLED, None, "not started")
        self.stage: Stage | None = None
        self._setpoint: dict[str, float] = {}
        self._gps_lost = False
        self._guidance: dict[str, float] = {}
        self._sampler: asyncio.Task | None = None
        self._rows: list[dict[str, Any]] = []  # taken by the sampler, not yet written
        self.hover_thrust: float | None = None  # the vehicle's (MPC_THR_HOVER), read before use
        self.interface: SetpointInterface | None = None  # made by fly_line (needs hover_thrust)
        self._after_safe: list[tuple[str, dict[str, Any]]] = []  # events the safety path logs

    # -- stage bookkeeping ---------------------------------------------------------------------
    def _begin(self, stage: Stage) -> None:
        t = self.drone.clock.now()
        if self.stage is not None:
            self.result.stage_times[self.stage.value][1] = t
        self.stage = stage
        self.result.stage_times[stage.value] = [t, math.nan]
        self.rec.event(t, "stage", stage=stage.value)
        self.hooks.stage_started(stage, t)
        self._report(Progress(stage.value, t))

    def _report(self, p: Progress) -> None:
        p.achieved_speed = self.drone.clock.speed
        if self.progress:
            self.progress(p)

    async def _stage(self, stage: Stage, coro: Any) -> Any:
        self._begin(stage)
        try:
            return await coro
        except VehicleError as e:
            raise MissionError(stage, str(e)) from None

    # -- the mission ---------------------------------------------------------------------------
    async def run(self) -> MissionResult:
        """Fly the whole mission. Whatever fails (a stage, the vehicle, the records, a bug, a
        cancellation), the vehicle is commanded safe first; the records are written after."""
        d, sc, to = self.drone, self.sc, self.sc.timeouts
        try:
            await self._stage(Stage.CONNECT, d.connect(self.url, to.connect_s))
            await d.set_rates_for(sc.mission.control_rate_hz)
            self._sampler = asyncio.create_task(self._sample_loop())
            await self._supervised(self._fly())
            self.result.status, self.result.reason = ExitStatus.COMPLETED, "mission completed"
            self.result.stage = None
        except asyncio.CancelledError:
            self._failed(ExitStatus.CANCELLED, "cancelled")
            await self.drone.clock.shielded(self._make_safe())
            raise
        except Exception as e:  # never let anything leave the vehicle flying
            self._failed_on(e)
            await self._make_safe()
        finally:
            await self._close()
        return self.result

    async def _fly(self) -> None:
        """The stages after connect, through to disarmed on the ground."""
        d, sc, to = self.drone, self.sc, self.sc.timeouts
        await self._stage(Stage.READY, self._ready())
        takeoff_alt = min(2.5, sc.mission.altitude_m)
        await self._stage(Stage.TAKEOFF_ALT, d.set_takeoff_altitude(takeoff_alt))
        self.hover_thrust = await d.hover_thrust()
        await self._stage(Stage.ARM, d.arm(to.arm_s))
        await self._stage(Stage.TAKEOFF, d.takeoff(None, to.takeoff_s, target=takeoff_alt))
        await self.fly_line()
        await self._stage(Stage.LAND, d.land(to.land_s))
        await self._stage(Stage.DISARM, d.wait_until_disarmed(15.0))

    async def _supervised(self, coro: Any) -> None:
        """Await ``coro`` while the sampler lives: a sampler that dies (a record it could not
        write, or a bug) stops the flight and fails the mission, naming why."""
        body = asyncio.ensure_future(coro)
        sampler = self._sampler
        waiting = {body} if sampler is None else {body, sampler}
        try:
            # In lockstep the body and the sampler get the time; the mission task holds it
            # again as soon as one of them ends (no grant races the tear-down).
            await self.drone.clock.delegate(
                asyncio.wait(waiting, return_when=asyncio.FIRST_COMPLETED)
            )
        finally:
            if not body.done():
                body.cancel()
                with contextlib.suppress(BaseException):
                    await body
        if body.done() and not body.cancelled():
            return body.result()
        raise self._sampler_failure()

    def _sampler_failure(self) -> MissionError:
        stage = self.stage or Stage.CONNECT
        sampler = self._sampler
        err = (
            sampler.exception() if sampler and sampler.done() and not sampler.cancelled() else None
        )
        if isinstance(err, RecordsFailed):
            return MissionError(stage, str(err), ExitStatus.RECORDS_FAILED)
        what = f"{type(err).__name__}: {err}" if err else "it stopped"
        return MissionError(stage, f"telemetry sampler died ({what})", ExitStatus.HARNESS_ERROR)

    def _failed(self, status: ExitStatus, reason: str, stage: Stage | None = None) -> None:
        """Record why the mission ended (in memory only: the safety path writes nothing)."""
        self.result.status, self.result.reason = status, reason
        self.result.stage = stage if stage is not None else self.stage

    def _failed_on(self, e: Exception) -> None:
        if isinstance(e, MissionError):
            self._failed(e.status, e.reason, e.stage)
        elif isinstance(e, VehicleError | SimTimeout):  # a wait outside a stage wrapper
            self._failed(ExitStatus.STAGE_FAILED, f"{self.stage.value if self.stage else '?'}: {e}")
        else:  # a bug or an unexpected exception in the harness
            self._failed(ExitStatus.HARNESS_ERROR, f"{type(e).__name__}: {e}")
            self._after_safe.append(("harness_error", {"error": repr(e)}))

    async def _close(self) -> None:
        """After the vehicle is safe: stop the hooks and the sampler, then write the events."""
        d = self.drone
        with contextlib.suppress(Exception):
            await self.hooks.close()
        if self._sampler:
            self._sampler.cancel()
            with contextlib.suppress(BaseException):
                await self._sampler
        t = d.clock.now()
        if self.stage is not None and self.stage.value in self.result.stage_times:
            self.result.stage_times[self.stage.value][1] = t
        self.result.achieved_speed = d.clock.achieved_speed()
        for kind, data in self._after_safe:
            self.rec.event(data.pop("t", t), kind, **data)
        self._after_safe.clear()
        self.rec.event(
            t,
            "end",
            status=self.result.status.value,
            reason=self.result.reason,
            stage=self.result.stage.value if self.result.stage else None,
        )

    async def _make_safe(self) -> None:
        """Offboard stopped, then land and wait until down and disarmed (bounded by the land
        timeout); nothing to do if the vehicle is on the ground. Writes nothing: what it did is
        logged by ``_close`` afterwards."""
        d = self.drone
        if d.system is None:
            return
        t = d.clock.now()
        try:
            with contextlib.suppress(Exception):
                if await d.offboard.is_active():
                    await d.stop_offboard()
            if not d.tel.in_air:
                return
            t = d.clock.now()
            await d.land(wait=False)
            self._after_safe.append(("safe", {"t": t, "action": "land"}))
            await d.wait_until(lambda: not d.tel.armed, self.sc.timeouts.land_s, "safe landing")
        except Exception as e:  # the vehicle may refuse or be gone; say so, never hide it
            self._after_safe.append(("safe_failed", {"t": d.clock.now(), "reason": str(e)}))

    async def fly_line(self) -> None:
        """From in the air near A1: climb to the start point, start offboard, track A1->A2
        with the guidance law, hold at A2 (the stages the flight card flies too)."""
        if self.hover_thrust is None:
            self.hover_thrust = await self.drone.hover_thrust()
        self.interface = interface_for(
            self.sc.mission.control, self.hover_thrust, self.params.tilt_max_rad
        )
        await self._stage(Stage.CLIMB, self._climb())
        if self.sc.mission.control == ControlMode.MISSION:
            self._begin(Stage.TRACK)
            await self._track_mission()
            await self._stage(Stage.HOLD, self._hold(offboard=False))
            return
        await self._stage(Stage.OFFBOARD, self._start_offboard())
        self._begin(Stage.TRACK)
        await self._track()
        await self._stage(Stage.HOLD, self._hold())

    # -- stages --------------------------------------------------------------------------------
    async def _ready(self) -> None:
        """PX4's readiness (health_all_ok, is_armable, home), then the start point within
        ``mission.max_start_distance_m`` of the vehicle: the runner never flies an unplanned
        transit to a far-away A1 (a vehicle whose home is elsewhere, or wrong coordinates)."""
        d, to = self.drone, self.sc.timeouts
        deadline = d.clock.now() + to.ready_s
        await d.wait_until_ready(to.ready_s)
        await d.wait_until(
            lambda: math.isfinite(d.tel.lat) and math.isfinite(d.tel.lon),
            max(0.0, deadline - d.clock.now()),
            "global position",
        )
        self.check_start_distance()

    def check_start_distance(self) -> None:
        """Refuse (``MissionError`` at ``ready``) a start point farther than
        ``mission.max_start_distance_m`` from the vehicle's reported position."""
        d, m = self.drone, self.sc.mission
        lat, lon = self.start_point()
        here = self.frame.to_ned(d.tel.lat, d.tel.lon, 0.0)
        dist = math.dist(here, self.frame.to_ned(lat, lon, 0.0))  # chord: exact at any range
        if not dist <= m.max_start_distance_m:
            where = f"{dist / 1000:.1f} km" if dist >= 10_000 else f"{dist:.0f} m"
            start = (
                "A1"
                if m.start_offset_m == 0
                else f"the start point, {m.start_offset_m:+g} m off A1,"
            )
            raise MissionError(
                Stage.READY,
                f"{start} is {where} from the vehicle, more than "
                f"mission.max_start_distance_m = {m.max_start_distance_m:g} m: put the "
                "vehicle's home at A1 or raise the limit",
            )

    def start_point(self) -> tuple[float, float]:
        """A1, shifted sideways by ``start_offset_m`` (right of A1->A2 positive)."""
        off = self.sc.mission.start_offset_m
        b = self.frame.bearing_rad
        lat, lon, _ = self.frame.to_geodetic(-off * math.sin(b), off * math.cos(b), 0.0)
        return lat, lon

    async def _climb(self) -> None:
        """Go to the start point at the mission altitude, facing A2. The timeout is
        ``timeouts.climb_s`` plus the transit there at 2/3 of the vehicle's cruise speed
        (``MPC_XY_CRUISE``, 5 m/s if it cannot be read), so any start within
        ``mission.max_start_distance_m`` can be reached."""
        d, sc = self.drone, self.sc
        lat, lon = self.start_point()
        alt = d.tel.home_alt + sc.mission.altitude_m
        yaw = math.degrees(self.frame.bearing_rad)
        here = self.frame.to_ned(d.tel.lat, d.tel.lon, 0.0)
        target = self.frame.to_ned(lat, lon, 0.0)
        distance = math.dist(here[:2], target[:2])
        cruise = 5.0
        with contextlib.suppress(Exception):  # not every vehicle has it
            cruise = await d.param.get_param_float("MPC_XY_CRUISE")
        await d.goto(lat, lon, alt, yaw)

        def arrived() -> bool:
            n, e, _ = self.frame.to_ned(d.tel.lat, d.tel.lon, 0.0)
            return (
                math.hypot(n - target[0], e - target[1]) < 0.2
                and abs(d.tel.rel_alt - sc.mission.altitude_m) < 0.2
                and math.hypot(d.tel.vn, d.tel.ve) < 0.2
                and abs(wrap_pi(math.radians(d.tel.yaw_deg) - self.frame.bearing_rad)) < 0.1
            )

        timeout = transit_timeout_s(sc.timeouts.climb_s, distance, cruise)
        await d.wait_until(arrived, timeout, "climb to the start point")

    async def _start_offboard(self, lead_in_s: float = 0.5) -> None:
        """Stream the hover setpoint for ``lead_in_s`` of sim time, then switch to offboard.

        PX4 accepts OFFBOARD only while setpoints are fresh, so on a lossy link one setpoint
        before ``start()`` is not enough: keep streaming at the control rate and retry a refused
        start until the stage's timeout."""
        d = self.drone
        yaw = math.degrees(self.frame.bearing_rad)
        dt = 1.0 / self.sc.mission.control_rate_hz

        iface = self._interface()

        async def send() -> None:
            await iface.hold(yaw).send(d)

        async def stream(seconds: float) -> None:  # on the control periods' grid
            t_end = d.clock.now() + seconds
            while d.clock.now() < t_end:
                await send()
                t_next = period_start(d.clock.now(), dt) + dt
                await d.clock.sleep_until(t_next, t_next + dt)

        deadline = d.clock.now() + self.sc.timeouts.offboard_s
        await stream(lead_in_s)
        while True:
            pump = asyncio.ensure_future(stream(self.sc.timeouts.offboard_s))
            try:
                await d.start_offboard(max(0.5, deadline - d.clock.now()))
                return
            except VehicleError as e:
                if d.clock.now() + lead_in_s >= deadline:
                    raise
                self.rec.event(d.clock.now(), "offboard_retry", reason=str(e))
            finally:
                pump.cancel()
                with contextlib.suppress(BaseException):
                    await pump
            await stream(lead_in_s)

    async def _hold(self, offboard: bool = True) -> None:
        """Offboard off (PX4 Hold), reposition onto A2, hover ``hold_s``."""
        d, sc = self.drone, self.sc
        if offboard:
            await d.stop_offboard()
        a2 = self.frame.a2
        alt = d.tel.home_alt + sc.mission.altitude_m
        await d.goto(a2.lat_deg, a2.lon_deg, alt, math.degrees(self.frame.bearing_rad))

        def settled() -> bool:
            n, e, _ = self.frame.to_ned(d.tel.lat, d.tel.lon, 0.0)
            along, cross = self.frame.track(n, e)
            return (
                math.hypot(along - self.frame.length_m, cross) < sc.mission.acceptance_radius_m
                and math.hypot(d.tel.vn, d.tel.ve) < 0.1
            )

        await d.wait_until(settled, sc.timeouts.hold_s, "settle at A2")
        await d.clock.sleep(sc.mission.hold_s)

    # -- tracking ------------------------------------------------------------------------------
    def _interface(self) -> SetpointInterface:
        if self.interface is None:
            raise RuntimeError("the setpoint interface is made by fly_line()")
        return self.interface

    def _newest_message_t(self) -> float:
        """Sim time of the newest message from the vehicle (its last attitude timestamp):
        a position is stale against *that*, not against the extrapolated clock, so a stall of
        the harness itself (everything late together) is not taken for a position loss."""
        clock = self.drone.clock
        return clock.newest() if clock.synced else clock.now()

    def _gps_transition(self, t: float, what: str, watch: GpsWatch, policy: GpsLossPolicy) -> None:
        """Log a GPS transition and apply the policy (land / abort end the tracking here)."""
        extra: dict[str, Any] = {}
        if what == "lost":
            self._gps_lost = True
            extra = {"reason": watch.reason, "anchor_age_s": round(t - watch.anchor_t, 3)}
        elif what == "regained":
            self._gps_lost = False
            extra = {"dr_error_m": round(watch.regain_jump_m, 3), "lost_s": round(watch.lost_s, 3)}
        elif what == "stale":
            extra = {"note": "no position from the vehicle: dead reckoning on the setpoint"}
        elif what == "suspect":
            extra = {
                "distance_m": round(watch.suspect_m, 3),
                "note": "vehicle position too far from dead reckoning: not trusted yet",
            }
        self.result.gps_transitions.append((t, what))
        self.rec.event(t, "gps", state=what, policy=policy.value, **extra)
        if what == "lost" and policy == GpsLossPolicy.ABORT:
            raise MissionError(
                Stage.TRACK, f"GPS lost: {watch.reason} (policy: abort)", ExitStatus.GPS_ABORT
            )
        if what == "lost" and policy == GpsLossPolicy.LAND:
            raise MissionError(
                Stage.TRACK, f"GPS lost: {watch.reason} (policy: land)", ExitStatus.GPS_LAND
            )

    async def _track(self) -> None:
        """The law at the control rate until A2: what to fly on (``GpsWatch``), the law, the
        course and speed reference, the interface's setpoint, the logging, the stop rule."""
        d, sc, fr, iface = self.drone, self.sc, self.frame, self._interface()
        m = sc.mission
        dt = 1.0 / m.control_rate_hz
        chi_p = fr.bearing_rad
        length = fr.length_m
        chi_cmd = chi_p
        speed_ref = SpeedReference()
        policy = sc.gps_loss.policy
        watch = GpsWatch(fr, noise_m=sc.environment.gps_noise_m)
        vn_cmd = ve_cmd = 0.0
        deadline = d.clock.now() + sc.track_timeout_s()
        t_next = period_start(d.clock.now(), dt)
        while True:
            t_next += dt
            t = await self._next_period(t_next, deadline)
            tel = d.tel
            self._check_mode((FlightMode.OFFBOARD,), "offboard")
            # GPS: the reported position while it is good, else dead reckoning (GpsWatch).
            newest = self._newest_message_t()
            for what in watch.update(tel, t, vn_cmd, ve_cmd, newest):
                self._gps_transition(t, what, watch, policy)
            along, cross = fr.track(watch.n, watch.e)
            speed = math.hypot(watch.vn, watch.ve)
            moving = speed > self.params.min_speed_m_s
            course = math.atan2(watch.ve, watch.vn) if moving else chi_cmd
            out = guidance_step(self.params, GuidanceInput(cross, along, course, chi_p, speed))
            self._guidance = _law_row(course, out)  # logged now, not after the (slow) send
            remaining = length - along
            self.hooks.tracking(along / length, t)
            hover = self._gps_lost and policy == GpsLossPolicy.HOVER
            if not hover:
                if moving:
                    # Anchor on the measured course: a first-order course response with time
                    # constant ``lead_s`` then turns at exactly the law's rate chi' (eq. 17).
                    chi_cmd = wrap_pi(course + out.course_rate_rad_s * iface.lead_s)
                else:
                    chi_cmd = wrap_pi(chi_cmd + out.course_rate_rad_s * dt)
            v_cmd, a_ref = speed_ref.step(m.speed_m_s, remaining, hover, dt)
            vn_cmd, ve_cmd = v_cmd * math.cos(chi_cmd), v_cmd * math.sin(chi_cmd)
            # A stale altitude/velocity is not flown on: hold the trim (errors taken as 0).
            alt_err = m.altitude_m - tel.rel_alt if watch.fresh else 0.0
            state = TrackState(tel, watch, out, chi_cmd, v_cmd, a_ref, alt_err, hover, dt)
            setpoint = iface.step(state)
            self._setpoint = setpoint.log()
            await setpoint.send(d)
            if t_next % 0.25 < dt:
                self._report(Progress(Stage.TRACK.value, t, 100 * along / length, cross))
            if self._gps_lost:
                continue  # never "arrive" on dead reckoning: hover there until GPS is back
            if remaining <= 0.02 or (
                math.hypot(remaining, cross) < m.acceptance_radius_m and speed < 0.3
            ):
                self.rec.event(t, "arrived", along=along, cross=cross)
                return

    async def _next_period(self, t_next: float, deadline: float) -> float:
        """Sleep to the control period at ``t_next``: the sim time reached, or the track
        stage's timeout (a ``MissionError`` naming it) once past ``deadline``."""
        await self.drone.clock.sleep_until(t_next, t_next + 1.0 / self.sc.mission.control_rate_hz)
        t = self.drone.clock.now()
        if t > deadline:
            raise MissionError(
                Stage.TRACK, f"A2 not reached within {self.sc.track_timeout_s():g} s"
            )
        return t

    def _check_mode(self, allowed: tuple[FlightMode, ...], what: str) -> None:
        """A failsafe took the vehicle out of ``allowed`` modes: the track stage fails so."""
        mode = self.drone.tel.flight_mode
        if mode not in allowed:
            name = mode.name if mode else "?"
            raise MissionError(
                Stage.TRACK, f"vehicle left {what} (now {name})", ExitStatus.FAILSAFE
            )

    async def _track_mission(self) -> None:
        """The baseline (``mission.control = "mission"``): no law, the autopilot flies the
        line itself. A1 (the start point) and A2 go up as a two-waypoint mission through
        MAVSDK's Mission plugin (speed ``mission.speed_m_s``, A2's acceptance radius
        ``mission.acceptance_radius_m``, heading along the line) and the vehicle's own
        position controller follows the line between them; the stage ends when the mission
        is finished. Telemetry is sampled as for the law's flights, so it scores the same."""
        d, sc, fr = self.drone, self.sc, self.frame
        m = sc.mission
        nan = math.nan
        yaw = math.degrees(fr.bearing_rad)

        def waypoint(lat: float, lon: float, fly_through: bool, radius: float) -> MissionItem:
            return MissionItem(
                lat, lon, m.altitude_m, m.speed_m_s, fly_through, nan, nan,
                MissionItem.CameraAction.NONE, nan, nan, radius, yaw, nan,
                MissionItem.VehicleAction.NONE,
            )  # fmt: skip

        lat, lon = self.start_point()
        plan = MissionPlan(
            [
                waypoint(lat, lon, True, nan),
                *(waypoint(wlat, wlon, True, nan) for wlat, wlon in m.waypoints),
                waypoint(fr.a2.lat_deg, fr.a2.lon_deg, False, m.acceptance_radius_m),
            ]
        )
        await d.upload_mission(plan)
        await d.start_mission()
        dt = 1.0 / m.control_rate_hz
        deadline = d.clock.now() + sc.track_timeout_s()
        t_next = period_start(d.clock.now(), dt)
        started = False
        while True:
            t_next += dt
            t = await self._next_period(t_next, deadline)
            tel = d.tel
            started = started or tel.flight_mode == FlightMode.MISSION
            if started:
                self._check_mode((FlightMode.MISSION, FlightMode.HOLD), "the mission")
            n, e, _ = fr.to_ned(tel.lat, tel.lon, 0.0)
            along, cross = fr.track(n, e)
            self.hooks.tracking(along / fr.length_m, t)
            if t_next % 0.25 < dt:
                self._report(Progress(Stage.TRACK.value, t, 100 * along / fr.length_m, cross))
            if started and await d.mission_finished():
                self.rec.event(t, "arrived", along=along, cross=cross)
                return

    async def _sample_loop(self) -> None:
        """One telemetry row per control period of sim time, for the whole mission (in
        lockstep from the vehicle's ticks: the sampler takes no part in the grants). A row is
        taken at its time and written once the next grant is out (``clock.every``'s
        ``after``), while the vehicle flies it: formatting and writing a row was a quarter of
        the harness's path from a tracking marker to the next grant."""
        rate = self.sc.mission.control_rate_hz
        await self.drone.clock.every(1.0 / rate, self._sample, self._write_rows)

    def _sample(self) -> None:
        """The row of the sim time reached: the vehicle as then, the stage and the law's last
        output as the runner last set them."""
        d, fr = self.drone, self.frame
        tel = d.tel
        n = e = along = cross = math.nan
        if math.isfinite(tel.lat):
            n, e, _ = fr.to_ned(tel.lat, tel.lon, 0.0)
            along, cross = fr.track(n, e)
        row = {
            "t": d.clock.now(), "stage": self.stage.value if self.stage else "",
            "lat": tel.lat, "lon": tel.lon, "alt": tel.alt_amsl, "rel_alt": tel.rel_alt,
            "n": n, "e": e, "vn": tel.vn, "ve": tel.ve, "vd": tel.vd,
            "roll_deg": tel.roll_deg, "pitch_deg": tel.pitch_deg, "yaw_deg": tel.yaw_deg,
            "gps_fix": tel.gps_fix, "gps_sats": tel.gps_sats, "along_m": along,
            "cross_m": cross, "speed_m_s": math.hypot(tel.vn, tel.ve),
            "gps_lost": int(self._gps_lost),
        }  # fmt: skip
        if self.stage == Stage.TRACK:
            row.update(self._guidance)
            row.update(self._setpoint)
        self._rows.append(row)

    def _write_rows(self) -> None:
        """The rows taken since the last write, to telemetry.csv (flushed)."""
        rows, self._rows = self._rows, []
        for row in rows:
            self.rec.sample(row)
        if self.rec.errors:
            raise RecordsFailed(f"records: {self.rec.unwritten()}")
