"""The one tester object: a MAVSDK connection to one vehicle and the mechanics of flying it.

``Drone`` subscribes to the telemetry the harness needs, keeps the latest values in a
``TelemetryCache`` and feeds the sim clock; every wait is in sim seconds. It talks to the
vehicle only through MAVSDK (``mavsdk.asyncio``), so it flies the bundled fake autopilot, PX4
SITL or a real vehicle alike.
"""

from __future__ import annotations

import asyncio
import contextlib
import ctypes
import json
import math
import time
from collections.abc import Awaitable, Callable
from dataclasses import dataclass, field
from typing import Any

from mavsdk.asyncio import ComponentType, Configuration, Mavsdk
from mavsdk.asyncio.plugins.action import ActionAsync
from mavsdk.asyncio.plugins.failure import FailureAsync, FailureType, FailureUnit
from mavsdk.asyncio.plugins.info import InfoAsync
from mavsdk.asyncio.plugins.mavlink_direct import MavlinkDirectAsync, MavlinkMessage
from mavsdk.asyncio.plugins.mission import MissionAsync, MissionPlan
from mavsdk.asyncio.plugins.offboard import OffboardAsync
from mavsdk.asyncio.plugins.param import ParamAsync
from mavsdk.asyncio.plugins.telemetry import FlightMode, LandedState, TelemetryAsync
from mavsdk.plugins.offboard import Attitude, PositionNedYaw, VelocityNedYaw

from .inbox import Inbox
from .lockstep import REQUEST_FLOW_SPEED, LockstepClock
from .simclock import SimClockView, SimTimeout

NAN = float("nan")


REQUEST_TIMEOUT_SIM_S = 0.5
"""MAVSDK's per-attempt timeout of a MAVLink request (DEFAULT_TIMEOUT_S), kept in sim seconds."""
MIN_REQUEST_TIMEOUT_WALL_S = 0.05  # never shorter than this much wall time (a loaded machine)
EXIT_POLL_WALL_S = 0.2  # how often a connect looks whether the vehicle's process is gone
LOCKSTEP_NAME = "LOCKSTEP"  # NAMED_VALUE_INT: a grant, or the vehicle's marker (docs/lockstep.md)
TICK_NAME = "LOCKTICK"  # NAMED_VALUE_INT: the tick period asked for, or the vehicle's tick
TICK_FIELD = f'"{TICK_NAME}"'  # in a NAMED_VALUE_INT's fields: the vehicle's tick, not a marker


def set_request_timeout(mavsdk: Mavsdk, wall_s: float) -> bool:
    """Set MAVSDK's per-attempt timeout of commands and parameter transfers, in wall seconds.

    MAVSDK times its retries in wall time (0.5 s, 4 sends for a command), so at speed S a lost
    ACK costs 0.5 S sim seconds: at 10x, 5 s, enough for PX4's preflight auto-disarm to fire
    between arm and takeoff. The C API has the setting (``mavsdk_set_timeout_s``); the Python
    binding does not wrap it, so it is called through the binding's own ctypes library and
    handle. Returns False (and MAVSDK keeps its default) where that is not possible."""
    try:
        inner = mavsdk._mavsdk
        fn = inner._lib.mavsdk_set_timeout_s
        fn.argtypes = [ctypes.c_void_p, ctypes.c_double]
        fn.restype = None
        fn(inner._handle, float(wall_s))
    except (AttributeError, TypeError, ctypes.ArgumentError):
        return False
    return True


FAILURE_EN_WALL_S = 1.0  # how long MAVSDK may take to learn SYS_FAILURE_EN (wall seconds)


class VehicleError(RuntimeError):
    """A vehicle operation failed; the message names the operation and the reason."""

    def __init__(self, message: str, reason: str = "") -> None:
        super().__init__(message)
        self.reason = reason  # MAVSDK's result name (TIMEOUT, DENIED, ...) when there is one


@dataclass
class TelemetryCache:
    """Latest value of every stream the harness reads (NaN/None before the first message)."""

    lat: float = NAN
    lon: float = NAN
    alt_amsl: float = NAN
    rel_alt: float = NAN
    position_t: float = NAN  # sim time the last position arrived
    vn: float = NAN
    ve: float = NAN
    vd: float = NAN
    attitude_t: float = NAN  # the vehicle's stamp of the last attitude (sim s)
    roll_deg: float = NAN
    pitch_deg: float = NAN
    yaw_deg: float = NAN
    armed: bool = False
    in_air: bool = False
    landed_state: LandedState | None = None
    flight_mode: FlightMode | None = None
    health_all_ok: bool = False
    armable: bool = False
    global_position_ok: bool = False
    local_position_ok: bool = False
    home_ok: bool = False
    gps_fix: int = 0
    gps_sats: int = 0
    # The receiver's last fix (GPS_RAW_INT), stamped by the vehicle: fix_t (s, its time_usec),
    # position, ground speed and course over ground.
    fix_t: float = NAN
    fix_lat: float = NAN
    fix_lon: float = NAN
    fix_speed: float = NAN
    fix_cog_deg: float = NAN
    home_lat: float = NAN
    home_lon: float = NAN
    home_alt: float = NAN
    battery_pct: float = NAN
    status_texts: list[tuple[float, str]] = field(default_factory=list)
    truth_lat: float = NAN
    truth_lon: float = NAN
    truth_alt: float = NAN


@dataclass
class StreamRates:
    """Telemetry rates the harness asks for, in sim Hz (keep total below MAVSDK's ~5 k msg/s
    of wall time at the chosen speed factor)."""

    position_hz: float = 20.0
    attitude_hz: float = 20.0


UNREAD_STREAMS = ("odometry", "attitude_quaternion", "position_velocity_ned", "fixedwing_metrics")
"""Streams the cache does not read (ODOMETRY, ATTITUDE_QUATERNION, LOCAL_POSITION_NED,
VFR_HUD): switched off (MAVSDK's rate -1, SET_MESSAGE_INTERVAL -1) so neither the vehicle nor
MAVSDK spends time on them; PX4 applies intervals per link, so a ground station keeps them."""


class Drone:
    """Connect, wait until ready, arm, take off, fly offboard, land: the flight-card mechanics."""

    def __init__(
        self,
        sim_speed: float = 1.0,
        on_status: Callable[[float, str], None] | None = None,
        lockstep: bool = False,
        pipeline: bool = True,
    ):
        """``lockstep``: the vehicle is a lockstep fake autopilot and this drone its clock
        master, granting sim time at most ``sim_speed`` x real time (``math.inf``: as fast as
        it computes), one grant ahead if ``pipeline``; else ``sim_speed`` is the vehicle's own
        pace, a hint until measured."""
        self.sim_speed = sim_speed
        self.lockstep = lockstep
        self.clock: SimClockView | LockstepClock = (
            LockstepClock(sim_speed, pipeline=pipeline) if lockstep else SimClockView(sim_speed)
        )
        # Lockstep: let sim time flow while a request waits for its answer. Only for a link that
        # may delay or drop messages (else requests are answered while time stands, which keeps
        # a flight reproducible).
        self.requests_need_time = False
        self.tel = TelemetryCache()
        self.url = ""
        self._mavsdk: Mavsdk | None = None
        self.system: Any = None
        self._inbox: Inbox | None = None
        self._on_status = on_status
        self.command_retries = 3  # repeats of a request that timed out (see ``request``)
        self.request_timeout_wall_s = 0.5  # MAVSDK's per attempt (see ``set_request_timeout``)
        self.on_command_retry: Callable[[float, str], None] | None = None
        self.vehicle_exit: Callable[[], str | None] = lambda: None
        """How the vehicle's process ended, None while it runs: the bundled fake's
        ``LaunchedAutopilot.exit_reason`` (a launcher sets it before ``connect``). A vehicle
        known to be gone fails a connect or a request at once, and a lockstep grant at its
        first re-send, naming why."""

    # -- connection ----------------------------------------------------------------------------
    async def connect(self, url: str, timeout_s: float = 20.0) -> None:
        """Add the connection and wait for an autopilot. MAVSDK's discovery is paced by its
        wall-clock heartbeat, so this one wait is never shorter than 5 wall seconds."""
        self.url = url
        config = Configuration.create_with_component_type(ComponentType.GROUND_STATION)
        self._mavsdk = Mavsdk(config)
        # Lockstep: sim time stands while a request waits, so MAVSDK's default is right, unless
        # the link may delay or drop it; then time flows at REQUEST_FLOW_SPEED meanwhile.
        pace = REQUEST_FLOW_SPEED if self.requests_need_time else self.sim_speed
        if (not self.lockstep or self.requests_need_time) and pace > 1.0:
            wall = max(MIN_REQUEST_TIMEOUT_WALL_S, REQUEST_TIMEOUT_SIM_S / pace)
            self.request_timeout_wall_s = wall if set_request_timeout(self._mavsdk, wall) else 0.5
        try:
            await self._mavsdk.add_any_connection(url)
        except Exception as e:  # MavsdkConnectionError and friends
            raise VehicleError(f"connect: cannot open {url}: {e}") from None
        pace = 1.0 if self.lockstep else self.sim_speed  # discovery runs on the wall clock
        wall = max(5.0, timeout_s / max(pace, 1e-3))
        system = await self._first_autopilot(wall)
        if system is None:
            raise VehicleError(f"connect: no autopilot answered at {url} within {wall:.0f} s")
        self.system = system
        self.telemetry = TelemetryAsync(system)
        self.action = ActionAsync(system)
        self.offboard = OffboardAsync(system)
        self._offboard = self.offboard._plugin  # the binding's synchronous plugin behind it
        self.param = ParamAsync(system)
        self.failure = FailureAsync(system)
        self.mission = MissionAsync(system)
        self.info = InfoAsync(system)
        self._start_streams()
        if isinstance(self.clock, LockstepClock):
            await self._start_lockstep(system, self.clock)
        else:
            await self._wait_wall(lambda: self.clock.synced, 5.0, "first attitude timestamp")

    async def _first_autopilot(self, wall_s: float) -> Any:
        """MAVSDK's discovery, given up as soon as the vehicle's process is known to be gone."""
        assert self._mavsdk is not None
        found = asyncio.ensure_future(self._mavsdk.first_autopilot(timeout_s=wall_s))
        try:
            while not found.done():
                await asyncio.wait({found}, timeout=EXIT_POLL_WALL_S)
                exited = self.vehicle_exit()
                if exited is not None and not found.done():
                    raise VehicleError(f"connect: {exited}")
            return found.result()
        finally:  # also when the connect itself is cancelled (SIGTERM, a caller's timeout)
            if not found.done():
                found.cancel()  # MAVSDK's wait is cancellable (it stops the search)
                with contextlib.suppress(asyncio.CancelledError):
                    await found

    async def _start_lockstep(self, system: Any, clock: LockstepClock) -> None:
        """Read the step-done markers (MavlinkDirect, through the same inbox as telemetry, so
        a marker is applied after everything sent before it) and make the first grant."""
        self.direct = MavlinkDirectAsync(system)
        self._direct = self.direct._plugin  # the binding's synchronous plugin behind it

        inbox = self._inbox
        assert inbox is not None

        def on_marker(m: Any) -> bool:
            with contextlib.suppress(ValueError, KeyError, TypeError):
                f = json.loads(m.fields_json)
                if f.get("name") == LOCKSTEP_NAME:
                    hold = clock.on_marker(int(f["value"]), int(f["time_boot_ms"]))
                    inbox.deferring = clock.granted_ahead  # a grant ahead: its marker wakes
                    return hold
            return False

        def on_tick(m: Any) -> None:
            with contextlib.suppress(ValueError, KeyError, TypeError):
                clock.on_tick(int(json.loads(m.fields_json)["time_boot_ms"]))

        marker = inbox.subscriber(on_marker, wakes=True)
        tick = inbox.subscriber(on_tick)  # inside a grant: it waits for the grant's marker

        def on_named_value_int(m: Any, user_data: Any = None) -> None:  # MAVSDK's thread
            (tick if TICK_FIELD in m.fields_json else marker)(m, user_data)

        self._direct.subscribe_message("NAMED_VALUE_INT", on_named_value_int)
        clock.vehicle_exit = self.vehicle_exit
        try:
            await asyncio.wait_for(
                clock.attach(self._send_grant, inbox.release, self._send_tick_period), 10.0
            )
        except (TimeoutError, SimTimeout):
            exited = self.vehicle_exit()
            if exited is not None:
                raise VehicleError(f"connect: {exited}") from None
            raise VehicleError(
                f"connect: {self.url} answered no lockstep grant: is it a fake autopilot "
                "started with --lockstep?"
            ) from None

    def _send_grant(self, k: int, target_ms: int) -> None:
        """Sent from the loop's own thread: MAVSDK only queues it for its io thread (no
        executor hop), behind the setpoint this thread sent before it."""
        assert self._inbox is not None  # set before the first grant (_start_streams)
        self._inbox.deferring = True  # until the marker, only the marker wakes the loop
        self._send_named_int(LOCKSTEP_NAME, target_ms, k)

    def _send_tick_period(self, period_ms: int) -> None:
        """Ask the vehicle for a tick at each multiple of ``period_ms`` inside a grant (from the
        next grant on: it travels in order with them)."""
        self._send_named_int(TICK_NAME, 0, period_ms)

    def _send_named_int(self, name: str, time_boot_ms: int, value: int) -> None:
        """A lockstep NAMED_VALUE_INT through MavlinkDirect, in order with the setpoints."""
        fields = f'{{"time_boot_ms":{int(time_boot_ms)},"name":"{name}","value":{int(value)}}}'
        self._direct.send_message(MavlinkMessage("NAMED_VALUE_INT", 0, 0, 0, 0, fields))

    async def set_rates(self, rates: StreamRates) -> None:
        """Ask for what the runner reads (best effort: some vehicles refuse rate changes)."""
        with contextlib.suppress(Exception):
            await self.telemetry.set_rate_position(rates.position_hz)
        with contextlib.suppress(Exception):
            await self.telemetry.set_rate_attitude_euler(rates.attitude_hz)
        for stream in UNREAD_STREAMS:
            with contextlib.suppress(Exception):
                await getattr(self.telemetry, f"set_rate_{stream}")(-1.0)

    async def set_rates_for(self, control_rate_hz: float) -> None:
        await self.set_rates(StreamRates(control_rate_hz, control_rate_hz))

    def _start_streams(self) -> None:
        """Subscribe the cache to what the runner reads, through one ``Inbox``: MAVSDK's
        callbacks (its one callback thread, arrival order) are applied on the loop in order."""
        c = self.tel
        clock = self.clock
        self._inbox = Inbox(asyncio.get_running_loop(), clock.heard, on_deferred=clock.heard)
        # The binding's synchronous plugin behind ``TelemetryAsync`` (no second C++ plugin).
        t = self.telemetry._plugin

        def now() -> float:
            return clock.now()

        def on_att(a):
            if a.timestamp_us:
                c.attitude_t = a.timestamp_us * 1e-6
                clock.observe(c.attitude_t)
            c.roll_deg, c.pitch_deg, c.yaw_deg = a.roll_deg, a.pitch_deg, a.yaw_deg

        def on_pos(p):
            c.lat, c.lon, c.alt_amsl, c.rel_alt = (
                p.latitude_deg,
                p.longitude_deg,
                p.absolute_altitude_m,
                p.relative_altitude_m,
            )
            c.position_t = now()

        def on_vel(v):
            c.vn, c.ve, c.vd = v.north_m_s, v.east_m_s, v.down_m_s

        def on_health(h):
            c.global_position_ok = h.is_global_position_ok
            c.local_position_ok = h.is_local_position_ok
            c.home_ok = h.is_home_position_ok
            c.armable = h.is_armable

        def on_gps(g):
            c.gps_fix, c.gps_sats = int(g.fix_type), g.num_satellites

        def on_raw_gps(g):
            if not g.timestamp_us:
                return
            fix = g.hdop < 655.0  # eph = UINT16_MAX (hdop 655.35): no fix, lat/lon are 0
            c.fix_t = g.timestamp_us * 1e-6
            c.fix_lat, c.fix_lon = (g.latitude_deg, g.longitude_deg) if fix else (NAN, NAN)
            c.fix_speed, c.fix_cog_deg = g.velocity_m_s, g.cog_deg

        def on_home(h):
            c.home_lat, c.home_lon, c.home_alt = (
                h.latitude_deg,
                h.longitude_deg,
                h.absolute_altitude_m,
            )

        def on_text(s):
            c.status_texts.append((now(), s.text))
            if self._on_status:
                self._on_status(now(), s.text)

        def on_truth(g):
            c.truth_lat, c.truth_lon, c.truth_alt = (
                g.latitude_deg,
                g.longitude_deg,
                g.absolute_altitude_m,
            )

        def setter(name: str) -> Callable[[Any], None]:
            return lambda v: setattr(c, name, v)

        streams = [
            (t.subscribe_attitude_euler, on_att),
            (t.subscribe_position, on_pos),
            (t.subscribe_velocity_ned, on_vel),
            (t.subscribe_armed, setter("armed")),
            (t.subscribe_in_air, setter("in_air")),
            (t.subscribe_landed_state, setter("landed_state")),
            (t.subscribe_flight_mode, setter("flight_mode")),
            (t.subscribe_health, on_health),
            (t.subscribe_health_all_ok, setter("health_all_ok")),
            (t.subscribe_gps_info, on_gps),
            (t.subscribe_raw_gps, on_raw_gps),
            (t.subscribe_home, on_home),
            (t.subscribe_battery, lambda b: setattr(c, "battery_pct", b.remaining_percent)),
            (t.subscribe_status_text, on_text),
            (t.subscribe_ground_truth, on_truth),
        ]
        for subscribe, apply in streams:
            subscribe(self._inbox.subscriber(apply))

    async def close(self) -> None:
        if isinstance(self.clock, LockstepClock):
            self.clock.detach()  # before destroy(): a grant's re-send timer may be pending
        if self._inbox is not None:
            self._inbox.closed = True  # MAVSDK's callbacks may still fire until destroy()
        if self._mavsdk is not None:
            with contextlib.suppress(Exception):
                await self._mavsdk.destroy()
            self._mavsdk = None

    async def _wait_wall(self, pred: Callable[[], bool], wall_s: float, what: str) -> None:
        end = time.monotonic() + wall_s
        while not pred():
            if time.monotonic() > end:
                raise VehicleError(f"connect: no {what} from {self.url} within {wall_s:.0f} s")
            await asyncio.sleep(0.01)

    # -- waits (sim seconds) -------------------------------------------------------------------
    async def wait_until(self, pred: Callable[[], bool], timeout_s: float, what: str) -> None:
        try:
            await self.clock.wait_for(pred, timeout_s, what)
        except SimTimeout as e:
            raise VehicleError(str(e)) from None

    async def wait_until_ready(self, timeout_s: float = 30.0) -> None:
        """Like PX4's mavsdk_tests: health_all_ok, then is_armable; then home is known."""
        await self.wait_until(lambda: self.tel.health_all_ok, timeout_s, "health_all_ok")
        await self.wait_until(lambda: self.tel.armable, timeout_s, "is_armable")
        # The runner needs home's altitude; the home stream can lag the health flag.
        await self.wait_until(lambda: math.isfinite(self.tel.home_alt), timeout_s, "home position")

    # -- actions -------------------------------------------------------------------------------
    async def request(self, what: str, request: Callable[[], Awaitable[Any]]) -> Any:
        """Run one MAVSDK request; on TIMEOUT (MAVSDK's own retries all lost, as on a lossy
        link) send it again, up to ``command_retries`` times, unless the vehicle is gone (the
        clock's stall rule: nothing heard for ``stall_wall_s`` of wall time). A short outage
        does not count as gone: the re-send is what gets the request through after it. A
        vehicle whose process is known to have exited (``vehicle_exit``) gets no request: it
        fails at once, naming how the process ended.

        Every request sent this way is idempotent on PX4 and on the fake autopilot (arm when
        armed, switch to the mode it is in, set a parameter to its value, inject the failure
        already in force), so a repeat of one whose acknowledgement was lost is harmless."""
        for attempt in range(self.command_retries + 1):
            self._raise_if_exited(what)  # nobody to answer: say so now, not after MAVSDK's retries
            try:
                if self.requests_need_time:
                    return await self.clock.while_waiting(request())
                return await request()
            except Exception as e:
                reason = getattr(getattr(e, "result", None), "name", None) or str(e)
                self._raise_if_exited(what)
                heard = self.clock.silent_for() < self.clock.stall_wall_s
                if reason != "TIMEOUT" or attempt == self.command_retries or not heard:
                    raise VehicleError(f"{what}: {reason}", reason) from None
                if self.on_command_retry is not None:
                    self.on_command_retry(self.clock.now(), what)
        raise AssertionError("unreachable")

    def _raise_if_exited(self, what: str) -> None:
        """``VehicleError`` naming ``what`` and how the vehicle's process ended, if it has."""
        exited = self.vehicle_exit()
        if exited is not None:
            raise VehicleError(f"{what}: {exited}", "VEHICLE_EXITED") from None

    async def set_takeoff_altitude(self, alt_m: float) -> None:
        await self.request("set_takeoff_altitude", lambda: self.action.set_takeoff_altitude(alt_m))

    async def arm(self, timeout_s: float = 10.0) -> None:
        await self.request("arm", self.action.arm)
        await self.wait_until(lambda: self.tel.armed, timeout_s, "armed")

    async def takeoff(
        self,
        alt_m: float | None = None,
        timeout_s: float = 30.0,
        tol_m: float = 0.3,
        target: float | None = None,
    ) -> None:
        """Take off (to ``alt_m`` if given, else MIS_TAKEOFF_ALT) and wait for Hold there."""
        if alt_m is not None:
            await self.set_takeoff_altitude(alt_m)
            target = alt_m
        if target is None:
            target = await self.request("get_takeoff_altitude", self.action.get_takeoff_altitude)
        await self.request("takeoff", self.action.takeoff)
        await self.wait_until(
            lambda: (
                self.tel.in_air
                and abs(self.tel.rel_alt - target) < tol_m
                and self.tel.flight_mode == FlightMode.HOLD
            ),
            timeout_s,
            f"takeoff to {target:g} m",
        )

    async def land(self, timeout_s: float = 60.0, wait: bool = True) -> None:
        """Land (AUTO.LAND); with ``wait``, until the vehicle is on the ground."""
        await self.request("land", self.action.land)
        if wait:
            await self.wait_until(lambda: not self.tel.in_air, timeout_s, "landed")

    async def wait_until_disarmed(self, timeout_s: float = 15.0) -> None:
        await self.wait_until(lambda: not self.tel.armed, timeout_s, "disarmed")

    async def hold(self) -> None:
        await self.request("hold", self.action.hold)

    async def goto(self, lat: float, lon: float, alt_amsl: float, yaw_deg: float) -> None:
        await self.request(
            "goto_location", lambda: self.action.goto_location(lat, lon, alt_amsl, yaw_deg)
        )

    async def set_param(self, name: str, value: float, integer: bool = False) -> None:
        """Set a parameter (Param plugin), retried like every request (see ``request``)."""
        if integer:
            await self.request(f"set {name}", lambda: self.param.set_param_int(name, int(value)))
        else:
            await self.request(
                f"set {name}", lambda: self.param.set_param_float(name, float(value))
            )

    async def hover_thrust(self) -> float:
        """PX4's MPC_THR_HOVER (normalised collective), or 0.5 if the vehicle has none."""
        try:
            return float(await self.param.get_param_float("MPC_THR_HOVER"))
        except Exception:
            return 0.5

    # -- offboard ------------------------------------------------------------------------------
    # Setpoints go out synchronously from the loop's thread (MAVSDK sends them at once from
    # the caller's thread): no executor hop, and in order with the grant that follows them.
    async def set_velocity_ned(self, vn: float, ve: float, vd: float, yaw_deg: float) -> None:
        self._offboard.set_velocity_ned(VelocityNedYaw(vn, ve, vd, yaw_deg))

    async def set_position_ned(self, n: float, e: float, d: float, yaw_deg: float) -> None:
        self._offboard.set_position_ned(PositionNedYaw(n, e, d, yaw_deg))

    async def set_attitude(self, roll_deg: float, pitch_deg: float, yaw_deg: float, thrust: float):
        self._offboard.set_attitude(Attitude(roll_deg, pitch_deg, yaw_deg, thrust))

    async def start_offboard(self, timeout_s: float = 5.0) -> None:
        await self.request("offboard start", self.offboard.start)
        await self.wait_until(
            lambda: self.tel.flight_mode == FlightMode.OFFBOARD, timeout_s, "offboard mode"
        )

    async def stop_offboard(self) -> None:
        await self.request("offboard stop", self.offboard.stop)

    # -- missions (the autopilot flies them itself) --------------------------------------------
    async def upload_mission(self, plan: MissionPlan) -> None:
        await self.request("mission upload", lambda: self.mission.upload_mission(plan))

    async def start_mission(self) -> None:
        await self.request("mission start", self.mission.start_mission)

    async def mission_finished(self) -> bool:
        return bool(await self.mission.is_mission_finished())

    # -- failure injection ---------------------------------------------------------------------
    async def inject_gps_failure(self, failure_type: FailureType, enable: bool = False) -> None:
        """Failure.inject, sent as every ``request``. MAVSDK checks its own cached
        SYS_FAILURE_EN first, which it learns from the vehicle's re-broadcast some ms of *wall*
        time after a change (protocol note §9): a DISABLED is asked again for up to
        ``FAILURE_EN_WALL_S`` of wall time (in lockstep time stands meanwhile). With ``enable``
        (the fault engine), a vehicle that refuses (DENIED: SYS_FAILURE_EN is 0) gets
        SYS_FAILURE_EN = 1 first, a re-broadcast MAVSDK missed is made again every 10 tries,
        and the wall-time bound is the clock's "vehicle gone" rule (``stall_wall_s``): how
        long MAVSDK takes to learn the parameter depends on the machine's load, never the
        verdict."""
        end = time.monotonic() + (self.clock.stall_wall_s if enable else FAILURE_EN_WALL_S)
        refusals = 0
        while True:
            try:
                await self.request(
                    "inject GPS failure",
                    lambda: self.failure.inject(FailureUnit.SENSOR_GPS, failure_type, 0),
                )
                return
            except VehicleError as e:
                again = e.reason == "DISABLED" or (enable and e.reason == "DENIED")
                if not again or time.monotonic() > end:
                    raise
                if e.reason == "DENIED":
                    await self.set_param("SYS_FAILURE_EN", 1, integer=True)
                elif enable and refusals % 10 == 4:  # the re-broadcast was missed: again
                    await self.set_param("SYS_FAILURE_EN", 0, integer=True)
                    await self.set_param("SYS_FAILURE_EN", 1, integer=True)
                refusals += 1
            await asyncio.sleep(max(0.02, self.clock.wall_for(0.1)) if enable else 0.01)

    # -- helpers -------------------------------------------------------------------------------
    async def system_info(self) -> Any:
        """AUTOPILOT_VERSION as MAVSDK decodes it (``Info.get_version``), retried briefly."""
        for _ in range(20):
            try:
                return await self.info.get_version()
            except Exception:
                await asyncio.sleep(0.1)
        return await self.info.get_version()

    async def local_north_east(self) -> tuple[float, float]:
        """Reported position as north/east metres from home (WGS84 tangent plane)."""
        import pymap3d

        t = self.tel
        n, e, _ = pymap3d.geodetic2ned(t.lat, t.lon, 0.0, t.home_lat, t.home_lon, 0.0)
        return n, e

    def saw_status(self, fragment: str, since: float = -math.inf) -> bool:
        return any(fragment in text for t, text in self.tel.status_texts if t >= since)
