"""AUTO.MISSION for a multicopter, as PX4's navigator flies it (``mission_block``, ``mission``).

The stored mission (``mission_transfer.Item``) is flown item by item: NAV_TAKEOFF climbs in
place, NAV_WAYPOINT / NAV_LOITER_TIME / NAV_LOITER_UNLIM / NAV_LAND fly the **straight line from
the previous position setpoint to the item** (``LineTracker``: the setpoint slides along the
line at cruise speed with bounded acceleration, the position controller follows it), reached
within the item's radius (param2) or ``NAV_ACC_RAD`` horizontally and ``NAV_MC_ALT_RAD``
vertically, then the yaw (``MIS_YAW_ERR``, ``MIS_YAW_TMT``) and the hold time. DO_CHANGE_SPEED
sets the cruise speed, DO_JUMP jumps (param2 repeats, -1 forever), NAV_DELAY waits, payload
items (camera, gimbal, video, ROI, servo) have no payload to drive and are stepped over.
NAV_RETURN_TO_LAUNCH hands over to RTL. A mission started on the ground climbs in place to the
first position item's altitude, at least ``MIS_TAKEOFF_ALT``. When the last item is done the
mission is COMPLETE and the vehicle holds. Progress goes out as MISSION_CURRENT (1 Hz and on
change, with mission_state) and MISSION_ITEM_REACHED (on change, then 1 Hz, 10 times).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field
from math import atan2, hypot, remainder
from typing import Any

from . import mission_transfer as mt
from .control import TrajectorySetpoint
from .floats import isfinite
from .mavlink import mav
from .mission_transfer import Item

NAN = float("nan")
Vec3 = tuple[float, float, float]

# MISSION_STATE
UNKNOWN, NO_MISSION, NOT_STARTED, ACTIVE, PAUSED, COMPLETE = 0, 1, 2, 3, 4, 5
NAV_ACC = 2.0  # setpoint acceleration along the line, m/s^2 (PX4 MPC_ACC_HOR default 3)
REACHED_REPEATS = 10  # MISSION_ITEM_REACHED re-sent at 1 Hz this often (PX4)
NO_POSITION = (0, -(2**31))  # x/y of an item "without" lat/lon (MAVSDK sends int32(NaN))


@dataclass
class LineTracker:
    """A setpoint moving along the straight segment ``a`` -> ``b`` (NED, m).

    ``s`` is the distance along the segment and ``v`` the speed; the speed follows a trapezoid
    (accelerate to ``speed``, decelerate to ``end_speed`` at ``b``), its vertical part within
    the climb and descent limits. What the controller gets is the point on the line and the
    velocity along it as feed-forward, so the vehicle is pulled onto the line, not towards
    ``b``: the cross-track error is the controller's, not the guidance's."""

    a: Vec3
    b: Vec3
    s: float = 0.0
    v: float = 0.0

    @property
    def length(self) -> float:
        return math.dist(self.a, self.b)

    @property
    def unit(self) -> Vec3:
        n = self.length
        if n < 1e-9:
            return (0.0, 0.0, 0.0)
        return tuple((q - p) / n for p, q in zip(self.a, self.b, strict=True))  # type: ignore[return-value]

    def speed_limit(self, v_xy: float, v_up: float, v_dn: float) -> float:
        """The largest speed along the line within the horizontal and vertical limits."""
        un, ue, ud = self.unit
        h = hypot(un, ue)
        lim = v_xy / h if h > 1e-6 else math.inf
        if ud < -1e-6:
            lim = min(lim, v_up / -ud)
        elif ud > 1e-6:
            lim = min(lim, v_dn / ud)
        return lim if isfinite(lim) else v_xy

    def step(self, dt: float, speed: float, end_speed: float = 0.0, acc: float = NAV_ACC) -> None:
        rest = max(0.0, self.length - self.s)
        want = min(speed, math.sqrt(end_speed * end_speed + 2.0 * acc * 0.8 * rest))
        self.v += max(-acc * dt, min(acc * dt, want - self.v))
        self.v = max(0.0, self.v)
        self.s = min(self.length, self.s + self.v * dt)
        if self.s >= self.length and end_speed <= 0.0:
            self.v = 0.0

    @property
    def point(self) -> Vec3:
        u = self.unit
        return tuple(p + self.s * k for p, k in zip(self.a, u, strict=True))  # type: ignore[return-value]

    @property
    def velocity(self) -> Vec3:
        return tuple(self.v * k for k in self.unit)  # type: ignore[return-value]

    def cross_track(self, pos: Vec3) -> float:
        """Horizontal distance of ``pos`` from the (infinite) line through a and b."""
        dn, de = self.b[0] - self.a[0], self.b[1] - self.a[1]
        h = hypot(dn, de)
        if h < 1e-9:
            return hypot(pos[0] - self.a[0], pos[1] - self.a[1])
        return abs((pos[0] - self.a[0]) * de - (pos[1] - self.a[1]) * dn) / h


@dataclass
class Navigator:
    """The mission's progress and the setpoint that flies it.

    ``sim`` is the Simulation (for the estimate, home's origin and time); the Commander calls
    ``start`` on entering AUTO.MISSION and ``setpoint`` every control step in it. Messages to
    send (MISSION_CURRENT, MISSION_ITEM_REACHED) are appended to ``out``."""

    params: Any
    sim: Any
    status: Callable[[int, str], None]
    items: list[Item] = field(default_factory=list)
    current: int = 0
    reached: int = -1
    finished: bool = False
    out: list[Any] = field(default_factory=list)
    tracker: LineTracker | None = None
    landing: bool = False
    _jumps: dict[int, int] = field(default_factory=dict)
    _phase: str = ""  # "", "climb", "track", "yaw", "hold", "descend"
    _phase_t: float = 0.0
    _hold_sp: Vec3 | None = None
    _yaw: float = NAN
    _reached_left: int = 0
    _next_current_t: float = 0.0
    _next_reached_t: float = 0.0
    _sent_current: tuple[int, int, int] | None = None
    _checked: str | None = None  # the last feasibility verdict announced
    _feas_key: Any = None
    announced: bool = False  # a mission message touched the plan: MISSION_CURRENT from now on
    _feas: str | None = None

    # -- plan ----------------------------------------------------------------------------------
    def load(self, items: list[Item], current: int) -> None:
        """A new mission (or none) was stored: progress starts over at ``current``."""
        same = [it.packed() for it in items] == [it.packed() for it in self.items]
        self.items = list(items)
        if same and items:
            return  # PX4: a re-upload of the same plan does not reset the navigator
        self.current = current if 0 <= current < len(items) else 0
        self.reached = -1
        self.finished = False
        self._jumps.clear()
        self._reached_left = 0
        self._reset_item()
        self._checked = None
        self._send_current()

    def set_current(self, seq: int) -> bool:
        if not 0 <= seq < len(self.items):
            return False
        self.current = seq
        self.finished = False
        self._reset_item()
        self._send_current()
        return True

    def set_current_command(self, seq: float, reset: float) -> int:
        """MAV_CMD_DO_SET_MISSION_CURRENT (224), as PX4's navigator answers it: param1 the item
        (-1: keep the current one), param2 a MAV_BOOL (1: reset the DO_JUMP counters). DENIED
        for a non-finite param1 below -1 or a param2 other than 0/1, FAILED without a mission
        or out of range, else ACCEPTED: the mission goes on from that item (a finished one is
        no longer finished), as with MISSION_SET_CURRENT."""
        if not (isfinite(seq) and seq >= -1 and isfinite(reset) and reset in (0.0, 1.0)):
            return int(mav.MAV_RESULT_DENIED)
        index = self.current if int(seq) == -1 else int(seq)
        if not 0 <= index < len(self.items):
            return int(mav.MAV_RESULT_FAILED)
        if reset:
            self._jumps.clear()
        if index != self.current or self.finished or reset:
            self.set_current(index)
        return int(mav.MAV_RESULT_ACCEPTED)

    def _reset_item(self) -> None:
        """A new current item; ``_hold_sp`` (the previous position setpoint) stays: the next
        line starts there."""
        self.tracker = None
        self.landing = False
        self._phase = ""

    def feasibility(self, home: Vec3 | None) -> str | None:
        """Why the mission cannot be flown (PX4's feasibility checker), or None."""
        key = (home, id(self.items), self.params["MIS_DIST_1WP"])
        if key != self._feas_key:
            self._feas_key, self._feas = key, self._feasibility(home)
        return self._feas

    def _feasibility(self, home: Vec3 | None) -> str | None:
        if not self.items:
            return "no mission"
        limit = self.params["MIS_DIST_1WP"]
        first = next((it for it in self.items if _is_position(it)), None)
        if home is not None and first is not None and limit > 0 and _has_latlon(first):
            n, e, _ = self.sim.origin.to_ned(first.lat, first.lon, self.sim.origin.alt_m)
            dist = hypot(n - home[0], e - home[1])
            if dist > limit:
                return f"first waypoint too far ({dist:.0f} m)"  # > MIS_DIST_1WP
        return None

    def check(self, home: Vec3 | None) -> str | None:
        """``feasibility``, with "Mission rejected: ..." said once per verdict."""
        why = self.feasibility(home)
        if why is not None and why != "no mission" and why != self._checked:
            self.status(2, f"Mission rejected: {why}")
        self._checked = why
        return why

    # -- flying --------------------------------------------------------------------------------
    def start(self, in_air: bool) -> None:
        """Entering AUTO.MISSION: resume the current item from where the vehicle is (a line
        from here), or start over after a finished mission."""
        if self.finished or self.current >= len(self.items):
            self.current, self.finished, self.reached = 0, False, -1
            self._jumps.clear()
        self._reset_item()
        est = self.sim.est
        self._hold_sp = (est.pn, est.pe, est.pd)
        self._yaw = self.sim.yaw_est
        if not in_air:
            self._phase = "climb"
        self._send_current()

    def setpoint(self, dt: float, c: Any) -> TrajectorySetpoint:
        """One control step of AUTO.MISSION; ``c`` is the Commander (speed, home, modes)."""
        if self.finished:
            return self._hold()
        for _ in range(len(self.items) + 1):  # DO items complete at once, in one step
            if self.current >= len(self.items):
                self._finish(c)
                return self._hold()
            item = self.items[self.current]
            sp = self._fly(dt, item, c)
            if sp is not None:
                return sp
        return self._hold()

    def _fly(self, dt: float, item: Item, c: Any) -> TrajectorySetpoint | None:
        """The setpoint for ``item``, or None if it completed now (the next one runs)."""
        cmd = item.command
        if self._phase == "climb":  # started on the ground: up in place first
            return self._climb(dt, self._first_alt_d(c), c, then="")
        if cmd == mt.DO_CHANGE_SPEED:
            if isfinite(item.param2) and item.param2 > 0:
                c.change_speed(item.param2)
            self._advance()
            return None
        if cmd == mt.DO_JUMP:
            self._jump(item)
            return None
        if cmd in mt.PAYLOAD_COMMANDS:
            self._advance()  # no camera, gimbal or servo: stepped over, as PX4
            return None
        if cmd == mt.NAV_RETURN_TO_LAUNCH:
            c.mission_rtl()
            return self._hold()
        if cmd == mt.NAV_DELAY:
            return self._wait(item.param1)
        if cmd == mt.NAV_TAKEOFF:
            d = min(self._item_d(item, c), c.home_d() - self.params["MIS_TAKEOFF_ALT"])
            return self._climb(dt, d, c, then="done")
        return self._position_item(dt, item, c)

    def _position_item(self, dt: float, item: Item, c: Any) -> TrajectorySetpoint | None:
        p, est = self.params, self.sim.est
        if self._phase in ("", "track"):
            target = self._item_ned(item, c)
            if item.command == mt.NAV_LAND:  # level to the point first, then down
                target = (target[0], target[1], self._hold_sp[2] if self._hold_sp else est.pd)
            if self.tracker is None:
                start = self._hold_sp or (est.pn, est.pe, est.pd)
                self.tracker = LineTracker(start, target)
                if self.tracker.length > 1.0 and not isfinite(item.param4):
                    un, ue, _ = self.tracker.unit
                    if hypot(un, ue) > 0.3:
                        self._yaw = atan2(ue, un)  # MPC_YAW_MODE 0: towards the waypoint
                if isfinite(item.param4) and item.command == mt.NAV_WAYPOINT:
                    self._yaw = math.radians(item.param4)
                self._phase = "track"
            tr = self.tracker
            end = 0.0 if (item.param1 > 0 or self._last_position(self.current)) else 1.0
            v = min(
                c.cruise(), tr.speed_limit(c.cruise(), p["MPC_Z_VEL_MAX_UP"], p["MPC_Z_VEL_MAX_DN"])
            )
            tr.step(dt, v, end)
            radius = (
                item.param2
                if item.command == mt.NAV_WAYPOINT and item.param2 > 0
                else p["NAV_ACC_RAD"]
            )
            dh = hypot(est.pn - tr.b[0], est.pe - tr.b[1])
            if dh <= radius and abs(est.pd - tr.b[2]) <= p["NAV_MC_ALT_RAD"]:
                self._hold_sp = tr.b
                self._phase = "yaw" if item.command == mt.NAV_WAYPOINT else "hold"
                if item.command == mt.NAV_LAND:
                    self._phase = "descend"
                    self.landing = True
                self._phase_t = self.sim.t
            return TrajectorySetpoint(tr.point, tr.velocity, (NAN, NAN, NAN), self._yaw, NAN)
        if self._phase == "yaw":
            err = abs(remainder(self.sim.yaw_est - self._yaw, math.tau))
            tmt = p["MIS_YAW_TMT"]
            timed_out = tmt >= 0 and self.sim.t - self._phase_t >= tmt
            if not isfinite(item.param4) or err <= math.radians(p["MIS_YAW_ERR"]) or timed_out:
                self._phase, self._phase_t = "hold", self.sim.t
            return self._hold()
        if self._phase == "hold":
            wait = item.param1 if item.command in (mt.NAV_WAYPOINT, mt.NAV_LOITER_TIME) else 0.0
            if item.command == mt.NAV_LOITER_UNLIM:
                return self._hold()
            if self.sim.t - self._phase_t + 1e-9 >= max(0.0, wait if isfinite(wait) else 0.0):
                self._advance()
                return None
            return self._hold()
        if self._phase == "descend":
            if not c.in_air:
                self.landing = False
                self._advance()
                return None
            est = self.sim.est
            n, e, _ = self._hold_sp or (est.pn, est.pe, est.pd)
            return TrajectorySetpoint(
                (n, e, NAN), (0.0, 0.0, p["MPC_LAND_SPEED"]), (NAN, NAN, NAN), self._yaw, NAN
            )
        return self._hold()

    def _climb(self, dt: float, d: float, c: Any, then: str) -> TrajectorySetpoint | None:
        est, p = self.sim.est, self.params
        n, e, _ = self._hold_sp or (est.pn, est.pe, est.pd)
        if self.tracker is None:
            self.tracker = LineTracker(
                (n, e, self._hold_sp[2] if self._hold_sp else est.pd), (n, e, d)
            )
        tr = self.tracker
        tr.step(dt, min(p["MPC_TKO_SPEED"], p["MPC_Z_VEL_MAX_UP"]), 0.0)
        if est.pd <= d + p["NAV_MC_ALT_RAD"] and c.in_air:
            self._hold_sp = (n, e, d)
            self.tracker = None
            if then == "done":
                self._advance()
                return None
            self._phase = ""
            return self._hold()
        return TrajectorySetpoint(tr.point, tr.velocity, (NAN, NAN, NAN), self._yaw, NAN)

    def _wait(self, seconds: float) -> TrajectorySetpoint | None:
        if self._phase != "hold":
            self._phase, self._phase_t = "hold", self.sim.t
        if self.sim.t - self._phase_t + 1e-9 >= (seconds if isfinite(seconds) else 0.0):
            self._advance()
            return None
        return self._hold()

    def _jump(self, item: Item) -> None:
        target, repeat = int(_finite_or(item.param1, -1)), int(_finite_or(item.param2, 0))
        done = self._jumps.get(item.seq, 0)
        if 0 <= target < len(self.items) and target != item.seq and (repeat < 0 or done < repeat):
            self._jumps[item.seq] = done + 1
            self.current = target
            self._reset_item()
            self._send_current()
            return None
        return self._advance(reached=False)

    def _advance(self, reached: bool = True) -> None:
        """The current item is done: reached (a DO_JUMP never is, as in PX4, which resolves
        jumps as it reads the items), and on to the next."""
        if reached:
            self._mark_reached(self.current)
        self.current += 1
        self._reset_item()
        self._send_current()
        return None

    def _finish(self, c: Any) -> None:
        if not self.finished:
            self.finished = True
            self.current = max(0, len(self.items) - 1)
            self.status(6, "Mission finished, loitering" if c.in_air else "Mission finished")
            self._send_current()
            c.mission_finished()

    def _hold(self) -> TrajectorySetpoint:
        if self._hold_sp is None:
            est = self.sim.est
            self._hold_sp = (est.pn, est.pe, est.pd)
        return TrajectorySetpoint(self._hold_sp, (0.0, 0.0, 0.0), (NAN, NAN, NAN), self._yaw, NAN)

    # -- geometry ------------------------------------------------------------------------------
    def _item_d(self, item: Item, c: Any) -> float:
        if not isfinite(item.z):
            return self._hold_sp[2] if self._hold_sp else self.sim.est.pd
        if item.frame in (3, 6):  # relative to home
            return c.home_d() - item.z
        return self.sim.origin.alt_m - item.z  # AMSL

    def _item_ned(self, item: Item, c: Any) -> Vec3:
        d = self._item_d(item, c)
        if not _has_latlon(item):
            n, e, _ = self._hold_sp or (self.sim.est.pn, self.sim.est.pe, 0.0)
            return (n, e, d)
        n, e, _ = self.sim.origin.to_ned(item.lat, item.lon, self.sim.origin.alt_m)
        return (n, e, d)

    def _first_alt_d(self, c: Any) -> float:
        """Climb target of a mission started on the ground: the first position item's
        altitude, at least MIS_TAKEOFF_ALT above home."""
        floor = c.home_d() - self.params["MIS_TAKEOFF_ALT"]
        first = next((it for it in self.items[self.current :] if _is_position(it)), None)
        return floor if first is None else min(floor, self._item_d(first, c))

    def _last_position(self, seq: int) -> bool:
        """Whether no position item follows ``seq`` (the vehicle stops there)."""
        return not any(_is_position(it) for it in self.items[seq + 1 :])

    # -- progress messages ---------------------------------------------------------------------
    def mission_state(self, mode_is_mission: bool, mode_is_hold: bool, valid: bool) -> int:
        """PX4's get_mission_state."""
        if not self.items or not valid:
            return UNKNOWN
        if self.finished:
            return COMPLETE
        if self.reached < 0 and not mode_is_mission:
            return NOT_STARTED
        if mode_is_mission:
            return ACTIVE
        return PAUSED if mode_is_hold else UNKNOWN

    def _mark_reached(self, seq: int) -> None:
        self.reached = seq
        self._reached_left = REACHED_REPEATS
        self._next_reached_t = self.sim.t
        self.out.append(mav.MAVLink_mission_item_reached_message(seq))

    def _send_current(self) -> None:
        self._next_current_t = -math.inf  # the next tick sends it
        self.announced = True

    def tick(self, t: float, state: int) -> None:
        """MISSION_CURRENT at 1 Hz and on change; MISSION_ITEM_REACHED repeated at 1 Hz.
        Nothing until a mission protocol message first touched the plan (PX4 streams it from
        boot; here a flight that never uses missions keeps its link traffic, so a lossy link
        drops the same messages as before missions existed)."""
        if not self.announced:
            return
        total = len(self.items) if self.items else 65535
        now = (self.current, total, state)
        if t >= self._next_current_t or now != self._sent_current:
            self._sent_current = now
            self._next_current_t = t + 1.0
            self.out.append(mav.MAVLink_mission_current_message(self.current, total, state, 0))
        if self._reached_left > 0 and t >= self._next_reached_t + 1.0:
            self._reached_left -= 1
            self._next_reached_t = t
            self.out.append(mav.MAVLink_mission_item_reached_message(self.reached))


def _finite_or(x: float, default: float) -> float:
    return x if isfinite(x) else default


def _is_position(it: Item) -> bool:
    return it.command in (
        mt.NAV_WAYPOINT, mt.NAV_LOITER_UNLIM, mt.NAV_LOITER_TIME, mt.NAV_LAND, mt.NAV_TAKEOFF,
        mt.NAV_LOITER_TURNS, mt.NAV_LOITER_TO_ALT,
    )  # fmt: skip


def _has_latlon(it: Item) -> bool:
    return it.has_position and not (it.x in NO_POSITION and it.y in NO_POSITION)
