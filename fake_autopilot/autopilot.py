"""The fake autopilot process: link -> commander -> control -> mixer -> dynamics -> sensors ->
estimator -> link, paced by the sim clock (free-running) or by the harness's grants (lockstep,
``docs/lockstep.md``).

``FakeAutopilot(config).run()`` blocks until ``stop()`` (or SIGINT/SIGTERM in the CLI).
Ground truth for the harness goes to an optional CSV truth log (``truth_log``), flushed as it
is written, and to HIL_STATE_QUATERNION on request (MAVSDK ``Telemetry.ground_truth``).
"""

from __future__ import annotations

import contextlib
import csv
import logging
import math
import random
import select
import socket
import threading
import time
from collections.abc import Iterator
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any, TextIO

from . import commander as cmdr
from . import modes, orbit, px4_messages
from .clock import SimClock
from .commander import Commander, OffboardSetpoint
from .control import AttitudeSetpoint, RateSetpoint, TrajectorySetpoint
from .floats import finite
from .geodesy import GeoOrigin
from .geofence import Geofence, areas_from_plan
from .link import Endpoint, LinkFaults, LinkWindow, MavlinkLink, TlogWriter
from .links import GcsLink
from .lockstep import LOCKSTEP_IDLE_WALL_S, Lockstep, is_control, is_grant, is_tick_period, marker
from .lockstep import tick as lockstep_tick
from .mavlink import mav
from .mission_transfer import MissionTransfer, State
from .params import INT32, ParamError, ParamTable
from .sensors import GpsFault, GpsFaultKind, TimelineEntry, parse_timeline
from .simulation import Simulation, quat_to_euler
from .telemetry import HEARTBEAT_MIN_WALL_HZ, Telemetry

NAN = float("nan")
CATCH_UP_STEPS_PER_RECEIVE = 5
"""Free-running and behind the wall clock, the link is read once every this many steps (20 ms
sim): a flood then costs one bounded receive per 5 steps instead of one per step, so physics
keeps pace with a quarter of a core; commands still wait at most 5 steps."""
log = logging.getLogger(__name__)
PX4_SITL_HOME = (47.397742, 8.545594, 488.0)

# MAV_CMD
CMD_NAV_LAND, CMD_NAV_TAKEOFF, CMD_DO_SET_MODE, CMD_DO_CHANGE_SPEED = 21, 22, 176, 178
CMD_DO_SET_HOME, CMD_DO_REPOSITION, CMD_ARM_DISARM, CMD_INJECT_FAILURE = 179, 192, 400, 420
CMD_SET_MESSAGE_INTERVAL, CMD_REQUEST_MESSAGE, CMD_REQUEST_CAPABILITIES = 511, 512, 520
CMD_NAV_RTL, CMD_FLIGHTTERMINATION, CMD_PREFLIGHT_REBOOT = 20, 185, 246
CMD_DO_SET_MISSION_CURRENT = 224

# FAILURE_UNIT / FAILURE_TYPE
FAILURE_UNIT_GPS = 4
FAILURE_TYPES = {
    1: GpsFaultKind.OFF,
    2: GpsFaultKind.STUCK,
    3: GpsFaultKind.DEGRADED,  # GARBAGE
    4: GpsFaultKind.JUMP,  # WRONG (a drift when SIM_GPS_DRIFT > 0)
    5: GpsFaultKind.SLOW,
    6: GpsFaultKind.DELAYED,
    7: GpsFaultKind.INTERMITTENT,
}

TRUTH_COLUMNS = (
    "t", "lat", "lon", "alt", "n", "e", "d", "vn", "ve", "vd", "roll", "pitch", "yaw",
    "est_n", "est_e", "est_d", "est_vn", "est_ve", "est_vd", "est_lat", "est_lon",
    "gps_fix", "gps_sats", "eph", "pos_valid", "armed", "mode", "landed_state",
    "wind_n", "wind_e", "battery_pct", "gps_fault", "link_fault",
)  # fmt: skip
_TRUTH_ROW = (
    "%.3f,%.9f,%.9f,%.3f," "%.4f,%.4f,%.4f," "%.4f,%.4f,%.4f," "%.5f,%.5f,%.5f,"
    "%.4f,%.4f,%.4f," "%.4f,%.4f,%.4f," "%.9f,%.9f,"
    "%d,%d,%.3f," "%d,%d,%s,%d," "%.3f,%.3f,%.2f," "%s,%s\r\n"
)  # fmt: skip
"""A ``TRUTH_COLUMNS`` row as ``csv.writer`` writes it (excel dialect) when no text field
needs quoting: one format instead of 33 (``_write_truth``)."""
assert _TRUTH_ROW.count("%") == len(TRUTH_COLUMNS)
_TRUTH_TEXT = tuple(TRUTH_COLUMNS.index(k) for k in ("mode", "gps_fault", "link_fault"))
_NEEDS_QUOTES = frozenset(',"\r\n')
_TRANSFER_IDLE = State.IDLE  # a global: an enum member read off its class is a lookup


_EKF_SEVERITY = {"lost": cmdr.WARNING, "invalid": cmdr.CRITICAL, "reset": cmdr.WARNING}


def _link_window(entry: TimelineEntry) -> LinkWindow:
    k = entry.knobs
    return LinkWindow(
        entry.at_s,
        entry.end_s,
        outage=entry.kind == "link_outage",
        loss_pct=k.get("loss_pct", 0.0),
        uplink_loss_pct=k.get("uplink_loss_pct", 0.0),
        latency_s=k.get("latency_s", 0.0),
        jitter_s=k.get("jitter_s", 0.0),
    )


@dataclass
class AutopilotConfig:
    connect: str = "udpout:127.0.0.1:14540"
    home: tuple[float, float, float] = PX4_SITL_HOME
    sim_speed: float = 1.0  # free-running pace (sim s per wall s)
    seed: int = 0
    params_file: Path | None = None
    param_overrides: dict[str, float] = field(default_factory=dict)
    truth_log: Path | None = None
    truth_rate_hz: float = 50.0
    tlog: Path | None = None
    allow_remote: bool = False
    signing_key: bytes | None = None  # MAVLink 2 signing secret (32 bytes); None = unsigned
    physics_hz: float = 250.0
    exit_after_gcs_loss_s: float = 0.0  # wall seconds; 0 = never (a launcher sets it)
    # Lockstep: sim time advances only when a LOCKSTEP grant arrives (docs/lockstep.md);
    # ``sim_speed`` is then unused (the harness paces the grants).
    lockstep: bool = False
    # Sim-time fault timeline: [{kind, at_s, duration_s, knobs...}] (sensors.parse_timeline)
    faults: list[dict[str, Any]] = field(default_factory=list)
    gcs: str | None = None  # a second link for a ground station (links.py), e.g. udpout:...:14550


class FakeAutopilot:
    """One simulated PX4 quadrotor on one MAVLink link."""

    def __init__(self, config: AutopilotConfig) -> None:
        self.config = config
        self.params = ParamTable()
        if config.params_file:
            self.params.load_file(config.params_file)
        for k, v in config.param_overrides.items():
            self.params.set(k, v)
        self.rng = random.Random(config.seed)
        lat, lon, alt = config.home
        self.origin = GeoOrigin(lat, lon, alt)
        self.endpoint = Endpoint.parse(config.connect, config.allow_remote)
        self.sim = Simulation(self.origin, self.params, self.rng, dt=1.0 / config.physics_hz)
        self.params.set("MPC_THR_HOVER", round(self.sim.vehicle.hover_thrust_fraction, 3))
        self.commander = Commander(self.params, self.sim, self._status, self._mode_changed)
        self.commander.geofence = Geofence()
        self.telemetry = Telemetry(self.sim, self.commander, self.epoch_s)
        c = self.commander
        self.missions = MissionTransfer(
            c.mission_loaded, c.navigator.set_current, self._status, on_fence=self._fence_loaded
        )
        self.clock = SimClock(speed=config.sim_speed, dt=self.sim.dt)
        self.epoch0 = time.time()
        # The timeline is validated before any file is opened (sensors.FaultError).
        timeline = parse_timeline(config.faults)
        tlog = TlogWriter(config.tlog, self.epoch0) if config.tlog else None
        self._link_windows = [_link_window(e) for e in timeline if e.is_link]
        self._gps_timeline: list[TimelineEntry] = sorted(
            (e for e in timeline if not e.is_link), key=lambda e: e.at_s
        )
        self._gps_active: list[tuple[TimelineEntry, GpsFault]] = []
        self._gps_commanded: GpsFault | None = None
        self._next_timeline_s = self._gps_timeline[0].at_s if self._gps_timeline else math.inf
        self.link = MavlinkLink(
            self.endpoint, 1, 1, random.Random(config.seed + 1), None, tlog, config.signing_key
        )
        self.link.faults = self._link_faults()
        self.gcs = GcsLink(self, Endpoint.parse(config.gcs, config.allow_remote), config.seed,
                           config.signing_key) if config.gcs else None  # fmt: skip
        # A stop (a signal handler, another thread) wakes the loop's select at once.
        self._wake_r, self._wake_w = socket.socketpair()
        self._wake_r.setblocking(False)
        self._wake_w.setblocking(False)
        self._read_socks = [self.link.sock, self._wake_r] + ([self.gcs.sock] if self.gcs else [])
        self.params.on_change(self._param_changed)
        # A plain flag, not a threading.Event: stop() runs in signal handlers, and Event.set
        # takes a lock that a second signal arriving inside it would wait on forever.
        self._stopping = False
        self._hb_now = False
        self._outbox: list[Any] = []
        self._transfer_outbox: list[Any] | None = None  # the outbox of the mission transfer's link
        self._rebroadcast: list[tuple[float, str]] = []  # (due, name): see _param_changed
        self._truth_f: TextIO | None = None
        self._truth_w: Any = None
        self._next_truth = 0.0
        self._last_truth_t = -1.0
        self._truth_mode: Any = None  # the mode of the last row, and its name
        self._truth_mode_name = ""
        self._last_gcs_wall: float | None = None
        self._home_count = 0
        self._lockstep = Lockstep() if config.lockstep else None
        self.ready = threading.Event()
        if config.truth_log:
            self._truth_f = open(config.truth_log, "w", newline="")  # noqa: SIM115
            self._truth_w = csv.writer(self._truth_f)
            self._truth_w.writerow(TRUTH_COLUMNS)

    # -- public --------------------------------------------------------------------------------
    def epoch_s(self, t_sim: float) -> float:
        return self.epoch0 + t_sim

    @property
    def local_port(self) -> int:
        return self.link.local_port

    def stop(self) -> None:
        """End the main loop (safe from a signal handler, also one that interrupts another
        stop(): it takes no lock): it returns within one step."""
        self._stopping = True
        with contextlib.suppress(OSError):
            self._wake_w.send(b"\0")

    def run(self) -> None:
        """Main loop until stopped: free-running (paced by the wall clock) or lockstep."""
        if self._lockstep is not None:
            self._run_lockstep(self._lockstep)
        else:
            self._run_free()

    def _run_free(self) -> None:
        """Steps owed by the clock are run; the socket is read before them, and every
        ``CATCH_UP_STEPS_PER_RECEIVE`` steps of a catch-up, so commands wait at most 5 steps."""
        self.ready.set()
        clock, sim, link = self.clock, self.sim, self.link
        try:
            while not self._stopping:
                wait = clock.wall_until_next_step()
                if wait > 0:
                    select.select(self._read_socks, [], [], min(wait, 0.05))
                for msg in link.receive(sim.t):
                    self.handle(msg)
                if self.gcs:
                    self.gcs.poll()
                steps = min(clock.due_steps(), 50)
                for i in range(1, steps + 1):
                    self.step()
                    if steps > 5 and i % CATCH_UP_STEPS_PER_RECEIVE == 0:
                        for msg in link.receive(sim.t):
                            self.handle(msg)
                if steps:
                    self._flush()
                if self._gcs_gone():
                    break
        finally:
            self.close()

    def _run_lockstep(self, ls: Lockstep) -> None:
        """Sim time stands between grants. Messages are handled in arrival order: a command,
        parameter or request is answered at once (at the current sim time), a LOCKSTEP grant
        runs the steps up to its target and answers with the step-done marker. Heartbeats and
        parameter re-broadcasts go out on the wall clock while time stands."""
        self.ready.set()
        link = self.link
        try:
            while not self._stopping:
                if not link.pending:
                    select.select(self._read_socks, [], [], LOCKSTEP_IDLE_WALL_S)
                for msg in link.receive(self.sim.t, bypass=is_control):
                    if is_grant(msg):
                        self._grant(ls, msg)
                    elif is_tick_period(msg):
                        ls.tick_ms = max(0, int(msg.value))
                    elif ls.admit(msg):
                        self.handle(msg)
                if self.gcs:
                    self.gcs.poll()
                self._between_grants()
                if self._gcs_gone():
                    break
        finally:
            self.close()

    def _grant(self, ls: Lockstep, msg: Any) -> None:
        """Run the steps up to the grant's target (sim ms), with a tick at each multiple of
        the tick period passed before it, then send the marker; a grant for a time already
        reached only repeats the marker (the harness re-sent it)."""
        target = msg.time_boot_ms * 1e-3
        sim, link = self.sim, self.link
        next_tick = ls.next_tick_ms(round(sim.t * 1000.0))
        while sim.t + 1e-9 < target:
            self.step(flush=False)
            if link.held:  # messages a link latency held back
                for m in link.release_due(sim.t):
                    self.handle(m)
            t_ms = round(sim.t * 1000.0)
            if t_ms >= next_tick:
                next_tick = ls.next_tick_ms(t_ms)
                if sim.t + 1e-9 < target:  # at the end, the marker marks the time itself
                    link.send(lockstep_tick(sim.t, msg.value), sim.t, faulted=False)
        ls.window += 1
        self._flush()
        link.send(marker(sim.t, msg.value), sim.t, faulted=False)
        link.flush()

    def _between_grants(self) -> None:
        """What goes out while time stands: answers, mode changes, wall-clock heartbeats."""
        wall = time.monotonic()
        self._queue_state_changes()
        if wall - self.telemetry.last_heartbeat_wall >= 1.0 / HEARTBEAT_MIN_WALL_HZ:
            # Keeps MAVSDK connected while time stands; the link model (sim time) is frozen
            # too, so this one is not subject to its faults (a latency would hold it forever).
            self.link.send(self.telemetry.heartbeat_now(wall), self.sim.t, faulted=False)
        self._queue_rebroadcasts(wall)
        self._send_outbox(self.sim.t)
        self.link.flush()
        if self.gcs:
            self.gcs.between_grants(wall)

    def _queue_state_changes(self) -> None:
        """Heartbeat and EXTENDED_SYS_STATE at once on a mode/arming change, HOME_POSITION at
        once when home moves (as PX4 publishes them), so no client learns them late."""
        if self._hb_now:
            self._hb_now = False
            self._outbox.append(self.telemetry.heartbeat())
            self._outbox.append(self.telemetry.extended_sys_state())
        if self.commander.home_set_count != self._home_count:
            self._home_count = self.commander.home_set_count
            home = self.telemetry.home_position()
            if home is not None:
                self._outbox.append(home)

    def close(self) -> None:
        """The truth log ends with the state at exit (a lockstep flight stops the moment the
        harness has seen what it waited for, often between two 50 Hz rows)."""
        if self._truth_f:
            if self._truth_w and self._last_truth_t < self.sim.t:
                self._guard_truth(self._write_truth)
            with contextlib.suppress(OSError):
                self._truth_f.close()
            self._truth_f = None
        self.link.close()
        if self.gcs:
            self.gcs.close()
        for sock in (self._wake_r, self._wake_w):
            sock.close()

    # -- one step ------------------------------------------------------------------------------
    def step(self, flush: bool = True) -> None:
        """One physics step of the whole vehicle (the lockstep grant and the free-running loop
        run these; tests may too): commander, simulation, telemetry, truth log."""
        sim, c = self.sim, self.commander
        if sim.t + 1e-9 >= self._next_timeline_s:
            self._run_timeline()
        setpoint = c.update(sim.dt)
        sim.step(setpoint, c.armed, landed=not c.in_air)
        self.clock.advance()
        sim.gps_events.clear()  # the estimator queues its transitions (with texts) itself
        if sim.est.events:
            for _t, kind, text in sim.est.events:
                self._status(_EKF_SEVERITY.get(kind, cmdr.INFO), text)
            sim.est.events.clear()
        t = sim.t
        wall = time.monotonic()
        self._queue_state_changes()
        self._outbox.extend(self.telemetry.due(t, wall))
        self._mission_messages(t)
        self._queue_rebroadcasts(wall if self._lockstep else t)
        if self._truth_w and t + 1e-9 >= self._next_truth:
            self._next_truth = t + 1.0 / self.config.truth_rate_hz
            self._last_truth_t = t
            self._guard_truth(self._write_truth)
        self._send_outbox(t)
        if self.gcs:
            self.gcs.step(t, wall)
        if flush:
            self.link.flush()
            if self.gcs:
                self.gcs.flush()

    def _send_outbox(self, t: float) -> None:
        """Everything queued for the link (answers, state changes, telemetry) at sim ``t``."""
        send = self.link.send
        for msg in self._outbox:
            send(msg, t)
        self._outbox.clear()

    def _guard_truth(self, write: Any) -> None:
        """A full disk (or any write error) ends the truth log, never the flight."""
        try:
            write()
        except OSError as e:
            log.warning("truth log: %s: no more rows", e.strerror or e)
            self._truth_w = None

    def _flush(self) -> None:
        if self._truth_f and self._truth_w:
            self._guard_truth(self._truth_f.flush)
        if self.link.tlog:
            self.link.tlog.flush()

    def _write_truth(self) -> None:
        sim, c = self.sim, self.commander
        s, e = sim.truth, sim.est
        lat, lon, alt = self.origin.to_geodetic(s.pn, s.pe, s.pd)
        elat, elon, _ = self.origin.to_geodetic(e.pn, e.pe, e.pd)
        roll, pitch, yaw = quat_to_euler(s.qw, s.qx, s.qy, s.qz)
        fix = sim.gps.last_output
        if c.mode is not self._truth_mode:  # a new name only when the mode changes
            self._truth_mode, self._truth_mode_name = c.mode, modes.name(c.mode)
        mode = self._truth_mode_name
        gps_fault = sim.gps.fault.kind.value if sim.gps.fault else ""
        link_fault = self.link.faults.describe(sim.t)
        row = (
            sim.t, lat, lon, alt, s.pn, s.pe, s.pd, s.vn, s.ve, s.vd, roll, pitch, yaw,
            e.pn, e.pe, e.pd, e.vn, e.ve, e.vd, elat, elon,
            fix.fix_type if fix else 0, fix.satellites if fix else 0, e.eph,
            int(e.global_valid(sim.t)), int(c.armed), mode, c.landed_state,
            sim.wind_ned[0], sim.wind_ned[1], sim.battery.remaining_pct, gps_fault, link_fault,
        )  # fmt: skip
        if _NEEDS_QUOTES.isdisjoint(mode + gps_fault + link_fault):
            self._truth_f.write(_TRUTH_ROW % row)  # type: ignore[union-attr]
        else:  # text the csv module must quote: the numbers as above, the text quoted
            blank = tuple("" if i in _TRUTH_TEXT else v for i, v in enumerate(row))
            fields = (_TRUTH_ROW % blank).rstrip("\r\n").split(",")
            for i in _TRUTH_TEXT:
                fields[i] = str(row[i])
            self._truth_w.writerow(fields)

    def _gcs_gone(self) -> bool:
        """``exit_after_gcs_loss_s`` wall seconds since the last GCS heartbeat, or since the
        first call (the start of ``run``) if no GCS was ever heard."""
        limit = self.config.exit_after_gcs_loss_s
        if limit <= 0:
            return False
        if self._last_gcs_wall is None:
            self._last_gcs_wall = time.monotonic()
        if time.monotonic() - self._last_gcs_wall <= limit:
            return False
        log.warning("no GCS heartbeat for %g s: exiting", limit)
        return True

    # -- callbacks from the commander ----------------------------------------------------------
    def _status(self, severity: int, text: str) -> None:
        self.commander.events.append((self.sim.t, text))
        self._to_all_links(mav.MAVLink_statustext_message(severity, text.encode()[:50], 0, 0))

    def _to_all_links(self, msg: Any) -> None:
        """``msg`` for every link (the one being answered, and the GCS link if there is one)."""
        self._outbox.append(msg)
        if self.gcs:
            self.gcs.broadcast(msg)

    def _mode_changed(self) -> None:
        self._hb_now = True

    def _link_faults(self) -> LinkFaults:
        p = self.params
        outages = []
        if p["SIM_LINK_OUT_AT"] >= 0 and p["SIM_LINK_OUT_S"] > 0:
            outages.append((p["SIM_LINK_OUT_AT"], p["SIM_LINK_OUT_AT"] + p["SIM_LINK_OUT_S"]))
        return LinkFaults(
            p["SIM_LINK_LOSS"],
            p["SIM_LINK_ULOSS"],
            p["SIM_LINK_LAT"],
            p["SIM_LINK_JIT"],
            outages,
            list(self._link_windows),
        )

    def _param_changed(self, name: str, value: float) -> None:
        self.sim.apply_params()
        if name.startswith("SIM_LINK"):
            self.link.faults = self._link_faults()
            if name.startswith("SIM_LINK_OUT") and self.link.faults.outages:
                a, b = self.link.faults.outages[0]
                self.commander.events.append((self.sim.t, f"link outage {a:g}-{b:g} s (param)"))
        # PX4 re-broadcasts changed params shortly after the update (protocol note §9/§10);
        # at least 10 ms of wall time later, or MAVSDK (which runs in wall time) may take it
        # for the echo and its Failure plugin never sees SYS_FAILURE_EN change. In lockstep
        # time may stand for long: the re-broadcast then waits for 20 ms of wall time instead.
        if self._lockstep is not None:
            self._rebroadcast.append((time.monotonic() + 0.02, name))
        else:
            self._rebroadcast.append((self.sim.t + max(0.02, 0.01 * self.clock.speed), name))

    def _queue_rebroadcasts(self, now: float) -> None:
        """Changed parameters due for re-broadcast by ``now`` (wall s in lockstep, else sim s)."""
        while self._rebroadcast and self._rebroadcast[0][0] <= now:
            self._to_all_links(self._param_value(self._rebroadcast.pop(0)[1]))

    # -- fault timeline (sim time) -------------------------------------------------------------
    def _run_timeline(self) -> None:
        """Start and end timeline GPS faults that are due. Overlapping faults stack: the latest
        started is in force; when it ends the one below it is in force again."""
        t = self.sim.t
        changed = False
        while self._gps_timeline and self._gps_timeline[0].at_s <= t + 1e-9:
            entry = self._gps_timeline.pop(0)
            self._gps_active.append((entry, entry.gps_fault()))
            changed = True
        ended = [a for a in self._gps_active if a[0].end_s <= t + 1e-9]
        for a in ended:
            self._gps_active.remove(a)
            changed = True
        if changed:
            self._apply_gps_fault("timeline")
        ends = [a[0].end_s for a in self._gps_active]
        starts = [self._gps_timeline[0].at_s] if self._gps_timeline else []
        self._next_timeline_s = min(ends + starts, default=math.inf)

    def _apply_gps_fault(self, source: str) -> None:
        """Put the fault in force: a commanded one (MAV_CMD_INJECT_FAILURE), else the timeline's
        latest active one, else none."""
        fault = self._gps_commanded or (self._gps_active[-1][1] if self._gps_active else None)
        if fault is self.sim.gps.fault:
            return
        self.sim.gps.set_fault(fault)
        if fault is None:
            self._status(cmdr.INFO, f"GPS fault cleared ({source})")
        else:
            self._status(cmdr.WARNING, f"GPS fault injected: {fault.kind.value} ({source})")

    def set_gps_fault(self, fault: GpsFault | None, source: str = "command") -> None:
        """Inject (or with None clear) a commanded GPS fault; it overrides the timeline."""
        self._gps_commanded = fault
        self._apply_gps_fault(source)

    # -- message dispatch ----------------------------------------------------------------------
    def handle(self, msg: Any) -> None:
        mid = msg.get_msgId()
        if mid < 0:
            return
        src = msg.get_srcSystem()
        if src == 0:
            return
        if mid == mav.MAVLINK_MSG_ID_HEARTBEAT:
            if msg.type == mav.MAV_TYPE_GCS:
                self._last_gcs_wall = time.monotonic()
            return
        target = getattr(msg, "target_system", 0)
        if target not in (0, 1):
            return
        if self.missions.handle(msg, self.sim.t):
            self._transfer_outbox = self._outbox  # its timers answer on the link it came from
            self._mission_messages(self.sim.t)
            return
        handler = _HANDLERS.get(mid)
        if handler:
            handler(self, msg)

    def _fence_loaded(self, items: list[Any]) -> None:
        """An uploaded (or cleared) fence plan: its polygons and circles are the fence now."""

        def to_ne(lat: float, lon: float) -> tuple[float, float]:
            n, e, _ = self.origin.to_ned(lat, lon, self.origin.alt_m)
            return n, e

        self.commander.geofence.areas = areas_from_plan(items, to_ne)

    def _mission_messages(self, t: float) -> None:
        """The mission protocol's timers and progress at sim ``t``, and what they send."""
        c, missions = self.commander, self.missions
        if missions.state is not _TRANSFER_IDLE:  # its timers run only in a transfer
            missions.tick(t)
        if c.navigator.announced:
            c.navigator.tick(t, c.mission_state())
        if missions.out:  # answers and re-requests: to the link of the transfer
            to = self._outbox if self._transfer_outbox is None else self._transfer_outbox
            to.extend(missions.out)
            missions.out.clear()
        if c.navigator.out:  # progress (MISSION_CURRENT, ITEM_REACHED): to both links
            for msg in c.navigator.out:
                self._to_all_links(msg)
            c.navigator.out.clear()

    @contextlib.contextmanager
    def answering_on(self, outbox: list[Any], telemetry: Telemetry) -> Iterator[list[Any]]:
        """While a message from another link (``--gcs``) is handled: its answers, and the
        telemetry it asks for, go to that link's ``outbox`` and ``telemetry``; yields the API
        link's outbox (for what goes to both links)."""
        saved = self._outbox, self.telemetry
        self._outbox, self.telemetry = outbox, telemetry
        try:
            yield saved[0]
        finally:
            self._outbox, self.telemetry = saved

    def _ack(self, msg: Any, result: int, progress: int = 0) -> None:
        self._outbox.append(
            mav.MAVLink_command_ack_message(
                msg.command, result, progress, 0, msg.get_srcSystem(), msg.get_srcComponent()
            )
        )

    def _on_command(self, msg: Any) -> None:
        if getattr(msg, "target_component", 0) not in (0, 1):
            return
        result = self._command(msg)
        if result is not None:
            self._ack(msg, result)

    def _command(self, msg: Any) -> int | None:
        c = self.commander
        cmd = msg.command
        p = [msg.param1, msg.param2, msg.param3, msg.param4]
        is_int = msg.get_msgId() == mav.MAVLINK_MSG_ID_COMMAND_INT
        if is_int:
            p += [msg.x, msg.y, msg.z]
        else:
            p += [msg.param5, msg.param6, msg.param7]
        if cmd == CMD_ARM_DISARM:
            if not finite(p[0]):
                return cmdr.DENIED
            forced = finite(p[1]) and int(p[1]) == cmdr.FORCE_MAGIC
            return c.arm(forced) if p[0] >= 0.5 else c.disarm(forced, "external command")
        if cmd == CMD_NAV_TAKEOFF:
            return c.takeoff(p[6])
        if cmd == CMD_NAV_LAND:
            return c.land()
        if cmd == CMD_NAV_RTL:
            return c.set_mode(modes.Main.AUTO, modes.Sub.RTL)
        if cmd == CMD_DO_SET_MODE:
            if not (finite(p[0]) and finite(p[1])):
                return cmdr.DENIED
            if not int(p[0]) & 1:
                return cmdr.UNSUPPORTED
            return c.set_mode(int(p[1]), int(p[2]) if finite(p[2]) else 0)
        if cmd == CMD_DO_REPOSITION:
            return self._reposition(p, is_int)
        if cmd == orbit.CMD_DO_ORBIT:
            return orbit.command(self.commander, p, is_int)
        if cmd == CMD_DO_CHANGE_SPEED:
            return c.change_speed(p[1])
        if cmd == CMD_DO_SET_HOME:
            return self._set_home(p, is_int)
        if cmd == CMD_DO_SET_MISSION_CURRENT:  # its MISSION_CURRENT at once, as for the message
            self._ack(msg, c.navigator.set_current_command(p[0], p[1]))
            self._mission_messages(self.sim.t)
            return None
        if cmd == CMD_REQUEST_MESSAGE:
            return self._request_message(msg, p[0])
        if cmd == CMD_REQUEST_CAPABILITIES:
            self._ack(msg, cmdr.ACCEPTED)
            self._outbox.append(self.telemetry.autopilot_version())
            return None
        if cmd == CMD_SET_MESSAGE_INTERVAL:
            if not (finite(p[0]) and finite(p[1])):
                return cmdr.DENIED
            return (
                cmdr.ACCEPTED if self.telemetry.set_interval(int(p[0]), p[1]) else cmdr.UNSUPPORTED
            )
        if cmd == CMD_INJECT_FAILURE:
            return self.inject_failure(p)
        if cmd == CMD_FLIGHTTERMINATION:
            if not c.armed:
                return cmdr.DENIED
            if finite(p[0]) and p[0] >= 0.5:
                c.disarm(True, "flight termination")
            return cmdr.ACCEPTED
        return cmdr.UNSUPPORTED

    def _latlon(self, p: list[float], is_int: bool) -> tuple[float, float]:
        lat, lon = p[4], p[5]
        if is_int:
            lat, lon = lat * 1e-7, lon * 1e-7
        return lat, lon

    def _reposition(self, p: list[float], is_int: bool) -> int:
        c = self.commander
        est = self.sim.est
        if not px4_messages.reposition_changes_mode(p[1]):
            return cmdr.UNSUPPORTED  # PX4: MAV_DO_REPOSITION_FLAGS_CHANGE_MODE, nothing else
        lat, lon = self._latlon(p, is_int)
        if not (finite(lat) and finite(lon)) or (is_int and p[4] == 0 and p[5] == 0):
            n, e = c.carrot.n, c.carrot.e
        else:
            if not (-90 <= lat <= 90 and -180 <= lon <= 180):
                return cmdr.DENIED
            n, e, _ = self.origin.to_ned(lat, lon, self.origin.alt_m)
        alt = p[6]
        d = self.origin.alt_m - alt if finite(alt) else est.pd
        if not c.geofence.allows(c, n, e, d):  # PX4's navigator: not applied, Hold stays
            self._status(cmdr.WARNING, "Reposition is outside geofence")
            return c.set_mode(modes.Main.AUTO, modes.Sub.LOITER)
        if finite(p[0]) and p[0] > 0:
            c.change_speed(p[0])
        return c.reposition(n, e, d, p[3])

    def _set_home(self, p: list[float], is_int: bool) -> int:
        c = self.commander
        if finite(p[0]) and p[0] >= 0.5:
            c.set_home_here()
        else:
            lat, lon = self._latlon(p, is_int)
            if not all(finite(x) for x in (lat, lon, p[6])):
                return cmdr.DENIED
            if not (-90 <= lat <= 90 and -180 <= lon <= 180):
                return cmdr.DENIED
            c.home_ned = self.origin.to_ned(lat, lon, p[6])
            c.home_set_count += 1
        self._outbox.append(self.telemetry.home_position())
        return cmdr.ACCEPTED

    def _request_message(self, msg: Any, msg_id: float) -> int | None:
        if not finite(msg_id):
            return cmdr.DENIED
        built = self.telemetry.build(int(msg_id))
        if built is None:
            return cmdr.UNSUPPORTED
        self._ack(msg, cmdr.ACCEPTED)
        self._outbox.append(built)
        return None

    def inject_failure(self, p: list[float]) -> int:
        """MAV_CMD_INJECT_FAILURE with params ``p`` (param1 unit, param2 type, ...): the
        MAV_RESULT. GPS faults only; their knobs come from the ``SIM_GPS_*`` parameters."""
        if int(self.params["SYS_FAILURE_EN"]) != 1:
            self._status(cmdr.WARNING, "Failure injection denied: SYS_FAILURE_EN is 0")
            return cmdr.DENIED
        if not (finite(p[0]) and finite(p[1])):
            return cmdr.DENIED
        unit, ftype = int(p[0]), int(p[1])
        if unit != FAILURE_UNIT_GPS:
            return cmdr.UNSUPPORTED
        if ftype == 0:
            self.set_gps_fault(None, source="MAV_CMD_INJECT_FAILURE")
            return cmdr.ACCEPTED
        kind = FAILURE_TYPES.get(ftype)
        if kind is None:
            return cmdr.UNSUPPORTED
        pr = self.params
        if kind == GpsFaultKind.JUMP and pr["SIM_GPS_DRIFT"] > 0:
            kind = GpsFaultKind.DRIFT
        knobs = {
            GpsFaultKind.JUMP: {
                "jump_m": pr["SIM_GPS_JUMP"],
                "jump_bearing_deg": pr["SIM_GPS_BEAR"],
            },
            GpsFaultKind.DRIFT: {
                "drift_m_s": pr["SIM_GPS_DRIFT"],
                "drift_bearing_deg": pr["SIM_GPS_BEAR"],
            },
            GpsFaultKind.DEGRADED: {"eph_growth_m_s": pr["SIM_GPS_EPH_RT"]},
            GpsFaultKind.INTERMITTENT: {
                "period_s": pr["SIM_GPS_PERIOD"],
                "duty": pr["SIM_GPS_DUTY"],
            },
            GpsFaultKind.SLOW: {"rate_hz": pr["SIM_GPS_SLOW_HZ"]},
            GpsFaultKind.DELAYED: {"delay_s": pr["SIM_GPS_DELAY"]},
        }.get(kind, {})
        fault = GpsFault.from_spec(kind, self.sim.t, **knobs)
        now = self._gps_commanded
        if now is not None and replace(now, since_s=fault.since_s) == fault:
            return cmdr.ACCEPTED  # already in force: a repeat (a re-sent command) changes nothing
        self.set_gps_fault(fault, "MAV_CMD_INJECT_FAILURE")
        return cmdr.ACCEPTED

    # -- offboard setpoints --------------------------------------------------------------------
    def _on_position_target_local(self, msg: Any) -> None:
        if msg.target_component not in (0, 1):
            return
        m = msg.type_mask
        frame = msg.coordinate_frame
        pos = tuple(NAN if m & b else v for b, v in ((1, msg.x), (2, msg.y), (4, msg.z)))
        vel = tuple(NAN if m & b else v for b, v in ((8, msg.vx), (16, msg.vy), (32, msg.vz)))
        acc = tuple(NAN if m & b else v for b, v in ((64, msg.afx), (128, msg.afy), (256, msg.afz)))
        yaw = NAN if m & 1024 else msg.yaw
        yaw_rate = NAN if m & 2048 else msg.yaw_rate
        est = self.sim.est
        if frame == mav.MAV_FRAME_LOCAL_OFFSET_NED:
            pos = tuple(
                NAN if math.isnan(v) else v + o
                for v, o in zip(pos, (est.pn, est.pe, est.pd), strict=True)
            )
        kind = (
            "position" if not math.isnan(pos[0]) or not math.isnan(pos[2]) else
            "velocity" if not all(math.isnan(v) for v in vel) else
            "acceleration"
        )  # fmt: skip
        # pos, vel, acc are built per axis: 3-tuples that mypy sees as tuple[float, ...]
        sp = TrajectorySetpoint(pos, vel, acc, yaw, yaw_rate)  # type: ignore[arg-type]
        ob = OffboardSetpoint(sp, kind, self.sim.t)
        if frame in (mav.MAV_FRAME_BODY_NED, mav.MAV_FRAME_BODY_OFFSET_NED, mav.MAV_FRAME_BODY_FRD):
            ob.body_velocity = (
                0.0 if math.isnan(vel[0]) else vel[0],
                0.0 if math.isnan(vel[1]) else vel[1],
                0.0 if math.isnan(vel[2]) else vel[2],
            )
            ob.body_yaw_rate = 0.0 if math.isnan(yaw_rate) else yaw_rate
            sp.position = (NAN, NAN, NAN)
        self.commander.set_offboard(ob)

    def _on_position_target_global(self, msg: Any) -> None:
        if msg.target_component not in (0, 1):
            return
        m = msg.type_mask
        lat, lon = msg.lat_int * 1e-7, msg.lon_int * 1e-7
        if m & 7 != 7 and not (-90 <= lat <= 90 and -180 <= lon <= 180 and finite(msg.alt)):
            return  # not a place on Earth: ignored, the last setpoint stays in force
        c = self.commander
        if msg.coordinate_frame in (
            mav.MAV_FRAME_GLOBAL_RELATIVE_ALT,
            mav.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
        ):
            home_amsl = self.origin.alt_m - (c.home_ned[2] if c.home_ned else 0.0)
            alt = home_amsl + msg.alt
        else:  # AMSL (terrain frames are taken as AMSL: flat world)
            alt = msg.alt
        n, e, d = self.origin.to_ned(lat, lon, alt)
        pos = (NAN, NAN, NAN) if m & 7 == 7 else (n, e, d)
        vel = tuple(NAN if m & b else v for b, v in ((8, msg.vx), (16, msg.vy), (32, msg.vz)))
        yaw = NAN if m & 1024 else msg.yaw
        # vel is built per axis: a 3-tuple that mypy sees as tuple[float, ...]
        sp = TrajectorySetpoint(pos, vel, (NAN, NAN, NAN), yaw, NAN if m & 2048 else msg.yaw_rate)  # type: ignore[arg-type]
        c.set_offboard(OffboardSetpoint(sp, "position", self.sim.t))

    def _on_attitude_target(self, msg: Any) -> None:
        if msg.target_component not in (0, 1):
            return
        m = msg.type_mask
        thrust = min(1.0, max(0.0, msg.thrust)) if finite(msg.thrust) else 0.0
        if m & 128 == 0 and all(finite(x) for x in msg.q) and any(msg.q):
            qw, qx, qy, qz = msg.q
            norm = math.sqrt(qw * qw + qx * qx + qy * qy + qz * qz)
            sp: Any = AttitudeSetpoint(qw / norm, qx / norm, qy / norm, qz / norm, thrust)
            kind = "attitude"
        else:
            rates = [
                0.0 if (m & b or not finite(v)) else v
                for b, v in (
                    (1, msg.body_roll_rate),
                    (2, msg.body_pitch_rate),
                    (4, msg.body_yaw_rate),
                )
            ]
            sp = RateSetpoint(rates[0], rates[1], rates[2], thrust)
            kind = "rate"
        self.commander.set_offboard(OffboardSetpoint(sp, kind, self.sim.t))

    # -- parameters ----------------------------------------------------------------------------
    def _param_value(self, name: str) -> Any:
        pt = self.params
        return mav.MAVLink_param_value_message(
            name.encode(), pt.wire_value(name), pt.defs[name].type, len(pt.names), pt.index(name)
        )

    def _param_error(self, msg: Any, name: str, index: int, error: int) -> None:
        self._outbox.append(
            mav.MAVLink_param_error_message(
                msg.get_srcSystem(), msg.get_srcComponent(), name.encode(), index, error
            )
        )

    @staticmethod
    def _param_name(raw: Any) -> str:
        if isinstance(raw, bytes):
            raw = raw.decode(errors="replace")
        return raw.split("\x00", 1)[0]

    def _on_param_request_list(self, msg: Any) -> None:
        if msg.target_component not in (0, 1):
            return
        for name in self.params.names:
            self._outbox.append(self._param_value(name))

    def _on_param_request_read(self, msg: Any) -> None:
        if msg.target_component not in (0, 1):
            return
        name = self._param_name(msg.param_id)
        if msg.param_index >= 0:
            if msg.param_index >= len(self.params.names):
                self._param_error(msg, name, msg.param_index, mav.MAV_PARAM_ERROR_DOES_NOT_EXIST)
                return
            name = self.params.names[msg.param_index]
        if name not in self.params:
            self._param_error(msg, name, -1, mav.MAV_PARAM_ERROR_DOES_NOT_EXIST)
            return
        self._outbox.append(self._param_value(name))

    def _on_param_set(self, msg: Any) -> None:
        if msg.target_component not in (0, 1):
            return
        name = self._param_name(msg.param_id)
        pt = self.params
        if name not in pt:
            self._param_error(msg, name, -1, mav.MAV_PARAM_ERROR_DOES_NOT_EXIST)
            return
        value = pt.from_wire(name, msg.param_value, msg.param_type)
        if (pt.defs[name].type == INT32) != (msg.param_type != mav.MAV_PARAM_TYPE_REAL32):
            # Type mismatch: answer with the real type; MAVSDK reports WRONG_TYPE.
            self._outbox.append(self._param_value(name))
            return
        try:
            pt.set(name, value)
        except ParamError as e:
            self._status(cmdr.WARNING, f"Param rejected: {e}"[:50])
            self._param_error(msg, name, pt.index(name), mav.MAV_PARAM_ERROR_VALUE_OUT_OF_RANGE)
            return
        self._outbox.append(self._param_value(name))

    def _on_ping(self, msg: Any) -> None:
        if msg.target_system == 0:
            self._outbox.append(
                mav.MAVLink_ping_message(
                    msg.time_usec, msg.seq, msg.get_srcSystem(), msg.get_srcComponent()
                )
            )

    def _on_set_mode(self, msg: Any) -> None:
        px4_messages.on_set_mode(self.commander, msg)


_HANDLERS: dict[int, Any] = {  # by message id (a table after the class: mypyc compiles this)
    mav.MAVLINK_MSG_ID_COMMAND_LONG: FakeAutopilot._on_command,
    mav.MAVLINK_MSG_ID_COMMAND_INT: FakeAutopilot._on_command,
    mav.MAVLINK_MSG_ID_SET_POSITION_TARGET_LOCAL_NED: FakeAutopilot._on_position_target_local,
    mav.MAVLINK_MSG_ID_SET_POSITION_TARGET_GLOBAL_INT: FakeAutopilot._on_position_target_global,
    mav.MAVLINK_MSG_ID_SET_ATTITUDE_TARGET: FakeAutopilot._on_attitude_target,
    mav.MAVLINK_MSG_ID_PARAM_REQUEST_LIST: FakeAutopilot._on_param_request_list,
    mav.MAVLINK_MSG_ID_PARAM_REQUEST_READ: FakeAutopilot._on_param_request_read,
    mav.MAVLINK_MSG_ID_PARAM_SET: FakeAutopilot._on_param_set,
    mav.MAVLINK_MSG_ID_PING: FakeAutopilot._on_ping,
    mav.MAVLINK_MSG_ID_SET_MODE: FakeAutopilot._on_set_mode,
}
