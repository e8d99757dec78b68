"""Lockstep: the harness is the clock master (the grant protocol, ``docs/lockstep.md``).

A grant is ``NAMED_VALUE_INT{name="LOCKSTEP", time_boot_ms=T, value=k}`` from the harness: run
the simulation up to sim time T ms, then answer with the step-done marker, the same message from
the vehicle with the sim time reached and the same k, sent after everything the steps produced.
``NAMED_VALUE_INT{name="LOCKTICK", value=P}`` from the harness asks for a tick at each multiple
of P ms that a grant passes before its end (0: none): ``{name="LOCKTICK", time_boot_ms=t,
value=k}`` from the vehicle, sent after everything the steps up to t produced, so the harness
sees the vehicle at every period of a long grant (its telemetry rows) without a round trip.
Grants travel on the MAVLink link in order with the setpoints (MAVSDK sends both from one queue
on one socket), so a setpoint sent before grant k is applied from step k on.

MAVSDK re-sends the last offboard setpoint every 50 ms of wall time. A re-sent copy of the
setpoint before the newest one that lands after the newest (MAVSDK's re-send reads the stored
setpoint and posts it separately) would undo it; ``Lockstep.admit`` drops such a copy.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from typing import Any

from .frames import Frame
from .mavlink import mav

log = logging.getLogger(__name__)
_NAMED_VALUE_INT = mav.MAVLink_named_value_int_message
NAME = b"LOCKSTEP"
TICK_NAME = b"LOCKTICK"
LOCKSTEP_IDLE_WALL_S = 0.1  # how long the loop waits for a datagram while time stands

SETPOINT_IDS = frozenset(
    (
        mav.MAVLINK_MSG_ID_SET_POSITION_TARGET_LOCAL_NED,
        mav.MAVLINK_MSG_ID_SET_POSITION_TARGET_GLOBAL_INT,
        mav.MAVLINK_MSG_ID_SET_ATTITUDE_TARGET,
    )
)


def _name(msg: Any) -> bytes:
    raw = msg.name
    raw = raw.encode() if isinstance(raw, str) else bytes(raw)
    return raw.split(b"\x00", 1)[0]


def is_grant(msg: Any) -> bool:
    """A LOCKSTEP grant (any NAMED_VALUE_INT named LOCKSTEP that reaches the vehicle)."""
    return msg.get_msgId() == mav.MAVLINK_MSG_ID_NAMED_VALUE_INT and _name(msg) == NAME


def is_tick_period(msg: Any) -> bool:
    """The harness's LOCKTICK: the tick period it asks for."""
    return msg.get_msgId() == mav.MAVLINK_MSG_ID_NAMED_VALUE_INT and _name(msg) == TICK_NAME


def is_control(msg: Any) -> bool:
    """The lockstep's own messages (grant, tick period): not radio traffic, no link faults."""
    return msg.get_msgId() == mav.MAVLINK_MSG_ID_NAMED_VALUE_INT and _name(msg) in (
        NAME,
        TICK_NAME,
    )


def marker(t_sim: float, k: int) -> Frame:
    """The step-done marker for grant ``k``, at sim time ``t_sim`` (reported in ms)."""
    return Frame.of(_NAMED_VALUE_INT, round(t_sim * 1000.0), k, NAME)  # wire order


def tick(t_sim: float, k: int) -> Frame:
    """The tick at sim time ``t_sim`` inside grant ``k``."""
    return Frame.of(_NAMED_VALUE_INT, round(t_sim * 1000.0), k, TICK_NAME)  # wire order


def setpoint_key(msg: Any) -> tuple[int, bytes]:
    """A setpoint's identity: its id and payload without ``time_boot_ms`` (MAVSDK stamps each
    copy with host time; the first four payload bytes of all three setpoint messages)."""
    return msg.get_msgId(), bytes(msg.get_payload()[4:])


@dataclass
class Lockstep:
    """Grant bookkeeping: ``window`` counts grants; the setpoint filter remembers the newest
    setpoint, the one before it, and the window the newest arrived in."""

    window: int = 0
    tick_ms: int = 0  # the tick period the harness asked for (0: no ticks)
    _current: tuple[int, bytes] | None = None
    _previous: tuple[int, bytes] | None = None
    _current_window: int = -1

    def next_tick_ms(self, t_ms: int) -> int:
        """The first multiple of the tick period after ``t_ms`` (a huge one without ticks)."""
        return (t_ms // self.tick_ms + 1) * self.tick_ms if self.tick_ms > 0 else 1 << 62

    def admit(self, msg: Any) -> bool:
        """Whether to handle ``msg`` now. Every message is, except a copy of the setpoint
        *before* the newest arriving in the same window as the newest (a stale re-send)."""
        if msg.get_msgId() not in SETPOINT_IDS:
            return True
        key = setpoint_key(msg)
        if key == self._current:
            return True  # a repeat of the newest: it refreshes the offboard timer
        if key == self._previous and self._current_window == self.window:
            log.info(
                "dropped a stale re-send of the previous setpoint (grant window %d)", self.window
            )
            return False
        self._previous, self._current, self._current_window = self._current, key, self.window
        return True
