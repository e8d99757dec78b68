"""The MAVLink mission protocol, vehicle side, as PX4's ``mavlink_mission`` does it.

Upload: MISSION_COUNT -> MISSION_REQUEST_INT(seq) -> MISSION_ITEM_INT ... -> MISSION_ACK.
Download: MISSION_REQUEST_LIST -> MISSION_COUNT -> MISSION_REQUEST_INT -> MISSION_ITEM_INT ...
-> MISSION_ACK from the client. Also MISSION_CLEAR_ALL and MISSION_SET_CURRENT; three plan types
(mission, fence, rally). One transfer at a time. Every timer is sim time: an upload re-requests
the item it waits for every 0.25 s and is dropped after 5 s without a partner message
("Operation timeout", no ACK, the stored plan unchanged: an abandoned, partial upload never
replaces a plan). Items are stored and echoed bit-exact; what they mean is ``navigator.py``'s.
"""

from __future__ import annotations

import math
import struct
import zlib
from collections.abc import Callable
from dataclasses import dataclass, field
from enum import Enum
from typing import Any

from .mavlink import mav

# MAV_MISSION_TYPE
MISSION, FENCE, RALLY, ALL = 0, 1, 2, 255
TYPE_NAMES = {MISSION: "mission", FENCE: "fence", RALLY: "rally"}
# Capacity per type: fence 64 and rally 32 as PX4's dataman; the mission's is PX4's
# NUM_MISSION_ITMES_SUPPORTED of a SITL build.
CAPACITY = {MISSION: 1000, FENCE: 64, RALLY: 32}

# MAV_MISSION_RESULT
ACCEPTED, ERROR, UNSUPPORTED_FRAME, UNSUPPORTED, NO_SPACE, INVALID = 0, 1, 2, 3, 4, 5
INVALID_PARAM1, INVALID_PARAM5, INVALID_PARAM6 = 6, 10, 11
INVALID_SEQUENCE, DENIED, CANCELLED = 13, 14, 15

RETRY_S = 0.25  # re-request of the awaited item (PX4 MAVLINK_MISSION_RETRY_TIMEOUT_DEFAULT)
TIMEOUT_S = 5.0  # no partner message for this long ends a transfer (PX4 _action_timeout)

# Frames PX4 takes: global (0, 3, 5, 6: relative, int or not) and mission (2).
POSITION_FRAMES = frozenset((0, 3, 5, 6))
MISSION_FRAME = 2

# MAV_CMD of each plan type PX4 stores (the navigator executes the mission's).
NAV_WAYPOINT, NAV_LOITER_UNLIM, NAV_LOITER_TURNS, NAV_LOITER_TIME = 16, 17, 18, 19
NAV_RETURN_TO_LAUNCH, NAV_LAND, NAV_TAKEOFF, NAV_LOITER_TO_ALT, NAV_DELAY = 20, 21, 22, 31, 93
DO_JUMP, DO_CHANGE_SPEED, DO_SET_ROI_LOCATION, DO_SET_ROI_NONE = 177, 178, 195, 197
NAV_FENCE_RETURN_POINT, NAV_FENCE_POLY_INCL, NAV_FENCE_POLY_EXCL = 5000, 5001, 5002
NAV_FENCE_CIRCLE_INCL, NAV_FENCE_CIRCLE_EXCL, NAV_RALLY_POINT = 5003, 5004, 5100
PAYLOAD_COMMANDS = frozenset(
    (
        112,  # CONDITION_DELAY
        114,  # CONDITION_DISTANCE
        115,  # CONDITION_YAW
        183,  # DO_SET_SERVO
        189,  # DO_LAND_START
        200,  # DO_CONTROL_VIDEO
        201,  # DO_SET_ROI
        202,  # DO_DIGICAM_CONFIGURE
        203,  # DO_DIGICAM_CONTROL
        205,  # DO_MOUNT_CONTROL
        206,  # DO_SET_CAM_TRIGG_DIST
        214,  # DO_SET_CAM_TRIGG_INTERVAL
        530,  # SET_CAMERA_MODE
        531,  # SET_CAMERA_ZOOM
        532,  # SET_CAMERA_FOCUS
        1000,  # DO_GIMBAL_MANAGER_PITCHYAW
        1001,  # DO_GIMBAL_MANAGER_CONFIGURE
        2000,  # IMAGE_START_CAPTURE
        2001,  # IMAGE_STOP_CAPTURE
        2003,  # DO_TRIGGER_CONTROL
        2500,  # VIDEO_START_CAPTURE
        2501,  # VIDEO_STOP_CAPTURE
        3000,  # DO_VTOL_TRANSITION
        DO_SET_ROI_LOCATION,
        DO_SET_ROI_NONE,
        196,  # DO_SET_ROI_WPNEXT_OFFSET
    )
)
MISSION_COMMANDS = frozenset(
    (
        NAV_WAYPOINT, NAV_LOITER_UNLIM, NAV_LOITER_TURNS, NAV_LOITER_TIME, NAV_RETURN_TO_LAUNCH,
        NAV_LAND, NAV_TAKEOFF, NAV_LOITER_TO_ALT, NAV_DELAY, DO_JUMP, DO_CHANGE_SPEED,
    )
) | PAYLOAD_COMMANDS  # fmt: skip
FENCE_COMMANDS = frozenset(
    (
        NAV_FENCE_RETURN_POINT, NAV_FENCE_POLY_INCL, NAV_FENCE_POLY_EXCL,
        NAV_FENCE_CIRCLE_INCL, NAV_FENCE_CIRCLE_EXCL,
    )
)  # fmt: skip
RALLY_COMMANDS = frozenset((NAV_RALLY_POINT,))
COMMANDS = {MISSION: MISSION_COMMANDS, FENCE: FENCE_COMMANDS, RALLY: RALLY_COMMANDS}

OWN_COMPONENTS = (0, 1, 190)  # PX4 takes its own, MAV_COMP_ID_MISSIONPLANNER, or broadcast


@dataclass(frozen=True)
class Item:
    """One plan item as MISSION_ITEM_INT carries it (x, y in degE7 for global frames)."""

    seq: int
    frame: int
    command: int
    current: int
    autocontinue: int
    param1: float
    param2: float
    param3: float
    param4: float
    x: int
    y: int
    z: float
    mission_type: int = MISSION

    @classmethod
    def from_msg(cls, msg: Any) -> Item:
        """From MISSION_ITEM_INT, or MISSION_ITEM (float lat/lon, converted to degE7)."""
        x, y = msg.x, msg.y
        if msg.get_msgId() == mav.MAVLINK_MSG_ID_MISSION_ITEM:
            scale = 1e7 if msg.frame in POSITION_FRAMES else 1.0
            x = _i32(x * scale)
            y = _i32(y * scale)
        return cls(
            msg.seq, msg.frame, msg.command, msg.current, msg.autocontinue, msg.param1,
            msg.param2, msg.param3, msg.param4, x, y, msg.z, getattr(msg, "mission_type", 0),
        )  # fmt: skip

    @property
    def lat(self) -> float:
        return self.x * 1e-7

    @property
    def lon(self) -> float:
        return self.y * 1e-7

    @property
    def has_position(self) -> bool:
        return self.frame in POSITION_FRAMES

    def to_int_msg(self, target: tuple[int, int]) -> Any:
        return mav.MAVLink_mission_item_int_message(
            *target, self.seq, self.frame, self.command, self.current, self.autocontinue,
            self.param1, self.param2, self.param3, self.param4, self.x, self.y, self.z,
            self.mission_type,
        )  # fmt: skip

    def to_float_msg(self, target: tuple[int, int]) -> Any:
        scale = 1e-7 if self.has_position else 1.0
        return mav.MAVLink_mission_item_message(
            *target, self.seq, self.frame, self.command, self.current, self.autocontinue,
            self.param1, self.param2, self.param3, self.param4, self.x * scale, self.y * scale,
            self.z, self.mission_type,
        )  # fmt: skip

    def packed(self) -> bytes:
        return struct.pack(
            "<HBHBBffffiif", self.seq & 0xFFFF, self.frame, self.command, self.current,
            self.autocontinue, self.param1, self.param2, self.param3, self.param4, self.x,
            self.y, self.z,
        )  # fmt: skip


def _i32(v: float) -> int:
    if not math.isfinite(v):
        return 0
    return max(-(2**31), min(2**31 - 1, round(v)))


def plan_crc(items: list[Item]) -> int:
    """The plan's identity (PX4 sends a CRC32 as opaque_id / mission_id)."""
    crc = 0
    for it in items:
        crc = zlib.crc32(it.packed(), crc)
    return crc


def check_item(item: Item, mission_type: int) -> int:
    """The MAV_MISSION_RESULT that refuses ``item`` in a plan of ``mission_type``, or ACCEPTED."""
    if item.mission_type != mission_type:
        return ERROR
    cmd = item.command
    if cmd not in COMMANDS[mission_type]:
        # A fence or rally item in a mission is an error; anything a fence or rally plan does
        # not know (a waypoint in a fence) is unsupported, as PX4's parser answers.
        misplaced = mission_type == MISSION and cmd in FENCE_COMMANDS | RALLY_COMMANDS
        return ERROR if misplaced else UNSUPPORTED
    if item.frame not in POSITION_FRAMES and item.frame != MISSION_FRAME:
        return UNSUPPORTED_FRAME
    if item.has_position and not abs(item.x) <= 900_000_000:
        return INVALID_PARAM5  # latitude off the Earth
    if item.has_position and not abs(item.y) <= 1_800_000_000:
        return INVALID_PARAM6
    if cmd in (NAV_FENCE_POLY_INCL, NAV_FENCE_POLY_EXCL) and not (
        math.isfinite(item.param1) and item.param1 >= 3
    ):
        return ERROR  # a polygon needs at least three vertices
    if cmd in (NAV_FENCE_CIRCLE_INCL, NAV_FENCE_CIRCLE_EXCL) and not (
        math.isfinite(item.param1) and item.param1 >= 0
    ):
        return INVALID_PARAM1  # PX4 stores any radius, 0 too; NaN or negative is refused here
    return ACCEPTED


class State(Enum):
    IDLE = "idle"
    GETLIST = "upload"  # receiving a plan from a client
    SENDLIST = "download"  # sending a plan to a client


@dataclass
class MissionTransfer:
    """The transfer state machine and the three stored plans.

    ``on_mission(items, current)`` is called when a new mission (type 0) is stored or cleared,
    ``on_fence(items)`` likewise for the fence plan, ``on_set_current(seq)`` on
    MISSION_SET_CURRENT, ``status(severity, text)`` for status texts. Messages to send are
    appended to ``out``."""

    on_mission: Callable[[list[Item], int], None]
    on_set_current: Callable[[int], bool]
    status: Callable[[int, str], None]
    on_fence: Callable[[list[Item]], None] = lambda items: None
    plans: dict[int, list[Item]] = field(
        default_factory=lambda: {MISSION: [], FENCE: [], RALLY: []}
    )
    out: list[Any] = field(default_factory=list)
    state: State = State.IDLE
    mission_type: int = MISSION
    partner: tuple[int, int] = (0, 0)
    count: int = 0
    expected: int = 0
    buffer: list[Item] = field(default_factory=list)
    last_partner_t: float = 0.0
    last_request_t: float = 0.0
    use_int: bool = True
    _last_done: tuple[tuple[int, int], int, int] | None = None  # (partner, type, count) uploaded

    # -- the client's messages -----------------------------------------------------------------
    def handle(self, msg: Any, t: float) -> bool:
        """Handle ``msg`` if it is a mission-protocol message for us; whether it was one."""
        handler = _HANDLERS.get(msg.get_msgId())
        if handler is None:
            return False
        if getattr(msg, "target_component", 0) not in OWN_COMPONENTS:
            return True
        handler(self, msg, (msg.get_srcSystem(), msg.get_srcComponent()), t)
        return True

    def _ack(self, to: tuple[int, int], result: int, mission_type: int) -> None:
        self.out.append(mav.MAVLink_mission_ack_message(*to, result, mission_type))

    def _request(self, t: float) -> None:
        self.last_request_t = t
        if self.use_int:
            msg = mav.MAVLink_mission_request_int_message(
                *self.partner, self.expected, self.mission_type
            )
        else:
            msg = mav.MAVLink_mission_request_message(
                *self.partner, self.expected, self.mission_type
            )
        self.out.append(msg)

    def _idle(self) -> None:
        self.state = State.IDLE
        self.buffer = []

    def _on_count(self, msg: Any, src: tuple[int, int], t: float) -> None:
        mtype = getattr(msg, "mission_type", MISSION)
        if mtype not in CAPACITY:
            self._ack(src, INVALID, mtype)
            return
        if self.state == State.GETLIST:
            if src == self.partner and mtype == self.mission_type and self.expected == 0:
                self.last_partner_t = t
                self._request(t)  # a repeated COUNT before item 0: the first count stands
            else:
                self._ack(src, ERROR, mtype)  # busy: the open upload lives until its timeout
            return
        if self.state == State.SENDLIST:
            self._ack(src, ERROR, mtype)
            return
        if msg.count > CAPACITY[mtype]:
            self.status(4, f"{TYPE_NAMES[mtype]} too large: {msg.count} > {CAPACITY[mtype]}")
            self._ack(src, NO_SPACE, mtype)
            return
        if msg.count == 0:
            self._store(mtype, [], 0)
            self._ack(src, ACCEPTED, mtype)
            return
        self.state, self.mission_type, self.partner = State.GETLIST, mtype, src
        self.count, self.expected, self.buffer = msg.count, 0, []
        self.use_int = True
        self.last_partner_t = t
        self._last_done = None
        self._request(t)

    def _on_item(self, msg: Any, src: tuple[int, int], t: float) -> None:
        item = Item.from_msg(msg)
        if self.state != State.GETLIST:
            done = self._last_done
            if done and done == (src, item.mission_type, item.seq + 1):
                self._ack(src, ACCEPTED, item.mission_type)  # the last item again: ACK lost
            return
        if src != self.partner:
            self._ack(src, ERROR, item.mission_type)
            return
        self.last_partner_t = t
        if item.mission_type != self.mission_type:
            self._ack(src, ERROR, item.mission_type)
            self._idle()
            return
        if item.seq != self.expected:
            return  # ignored: the re-request timer asks for the right one again
        self.use_int = msg.get_msgId() == mav.MAVLINK_MSG_ID_MISSION_ITEM_INT
        result = check_item(item, self.mission_type)
        if result != ACCEPTED:
            name = TYPE_NAMES[self.mission_type]
            self.status(3, f"{name} item {item.seq} refused: command {item.command}")
            self._ack(src, result, self.mission_type)
            self._idle()
            return
        self.buffer.append(item)
        self.expected += 1
        if self.expected < self.count:
            self._request(t)
            return
        current = next((it.seq for it in self.buffer if it.current), 0)
        self._store(self.mission_type, self.buffer, current)
        self._last_done = (src, self.mission_type, self.count)
        self._ack(src, ACCEPTED, self.mission_type)
        self._idle()

    def _on_request_list(self, msg: Any, src: tuple[int, int], t: float) -> None:
        mtype = getattr(msg, "mission_type", MISSION)
        if self.state != State.IDLE:
            return  # ignored while another transfer runs
        if mtype not in CAPACITY:
            self._ack(src, INVALID, mtype)
            return
        items = self.plans[mtype]
        self.out.append(mav.MAVLink_mission_count_message(*src, len(items), mtype))
        if items:
            self.state, self.mission_type, self.partner = State.SENDLIST, mtype, src
            self.count, self.expected = len(items), 0
            self.last_partner_t = t

    def _on_request(self, msg: Any, src: tuple[int, int], t: float) -> None:
        mtype = getattr(msg, "mission_type", MISSION)
        if self.state != State.SENDLIST:
            # PX4 answers a request for an item of a plan already sent in full (the client
            # lost the last item) from the stored plan.
            items = self.plans.get(mtype, [])
            if self.state == State.IDLE and 0 <= msg.seq < len(items):
                self._send_item(items[msg.seq], src, msg)
            return
        if src != self.partner or mtype != self.mission_type:
            self._ack(src, ERROR, mtype)
            return
        self.last_partner_t = t
        if msg.seq >= self.count or msg.seq not in (self.expected, self.expected - 1):
            self.status(3, f"{TYPE_NAMES[mtype]} download: wrong sequence {msg.seq}")
            self._ack(src, ERROR, mtype)
            self._idle()
            return
        self._send_item(self.plans[mtype][msg.seq], src, msg)
        self.expected = max(self.expected, msg.seq + 1)

    def _send_item(self, item: Item, to: tuple[int, int], request: Any) -> None:
        as_int = request.get_msgId() == mav.MAVLINK_MSG_ID_MISSION_REQUEST_INT
        self.out.append(item.to_int_msg(to) if as_int else item.to_float_msg(to))

    def _on_ack(self, msg: Any, src: tuple[int, int], t: float) -> None:
        if self.state == State.SENDLIST and src == self.partner:
            self._idle()  # the download is over (ACCEPTED or not)
        elif self.state == State.GETLIST and src == self.partner and msg.type == CANCELLED:
            self.status(6, "Upload cancelled")
            self._idle()

    def _on_clear_all(self, msg: Any, src: tuple[int, int], t: float) -> None:
        mtype = getattr(msg, "mission_type", MISSION)
        if self.state != State.IDLE:
            return  # PX4: busy, no ACK
        if mtype == ALL:
            for k in (MISSION, FENCE, RALLY):
                self._store(k, [], 0)
        elif mtype in CAPACITY:
            self._store(mtype, [], 0)
        else:
            self._ack(src, INVALID, mtype)
            return
        self._ack(src, ACCEPTED, mtype)

    def _on_set_current(self, msg: Any, src: tuple[int, int], t: float) -> None:
        if self.state != State.IDLE:
            return
        if not 0 <= msg.seq < len(self.plans[MISSION]):
            self.status(3, f"Set current: seq {msg.seq} out of range")
            return
        self.on_set_current(msg.seq)

    def _store(self, mtype: int, items: list[Item], current: int) -> None:
        self.plans[mtype] = list(items)
        if mtype == MISSION:
            self.on_mission(self.plans[MISSION], current)
        elif mtype == FENCE:
            self.on_fence(self.plans[FENCE])

    # -- sim time ------------------------------------------------------------------------------
    def tick(self, t: float) -> None:
        """Timers (sim time): re-request, then the 5 s operation timeout."""
        if self.state == State.IDLE:
            return
        if t - self.last_partner_t > TIMEOUT_S:
            self.status(4, "Operation timeout")
            self._idle()
        elif self.state == State.GETLIST and t - self.last_request_t >= RETRY_S:
            self._request(t)


_HANDLERS: dict[int, Callable[[MissionTransfer, Any, tuple[int, int], float], None]] = {
    mav.MAVLINK_MSG_ID_MISSION_COUNT: MissionTransfer._on_count,
    mav.MAVLINK_MSG_ID_MISSION_ITEM_INT: MissionTransfer._on_item,
    mav.MAVLINK_MSG_ID_MISSION_ITEM: MissionTransfer._on_item,
    mav.MAVLINK_MSG_ID_MISSION_REQUEST_LIST: MissionTransfer._on_request_list,
    mav.MAVLINK_MSG_ID_MISSION_REQUEST_INT: MissionTransfer._on_request,
    mav.MAVLINK_MSG_ID_MISSION_REQUEST: MissionTransfer._on_request,
    mav.MAVLINK_MSG_ID_MISSION_ACK: MissionTransfer._on_ack,
    mav.MAVLINK_MSG_ID_MISSION_CLEAR_ALL: MissionTransfer._on_clear_all,
    mav.MAVLINK_MSG_ID_MISSION_SET_CURRENT: MissionTransfer._on_set_current,
}
