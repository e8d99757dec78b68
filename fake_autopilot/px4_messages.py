"""Messages and command flags PX4 answers beside the core protocol: the legacy SET_MODE message
and DO_REPOSITION's mode flag (PX4 ``mavlink_receiver.cpp``, ``Commander.cpp``)."""

from __future__ import annotations

import math
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from .commander import Commander

CUSTOM_MODE_ENABLED = 1  # MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
REPOSITION_CHANGE_MODE = 1  # MAV_DO_REPOSITION_FLAGS_CHANGE_MODE


def reposition_changes_mode(p2: float) -> bool:
    """DO_REPOSITION param2 as PX4 takes it: bit 0 (change mode) set and no other bit."""
    if not (math.isfinite(p2) and 0 <= p2 < 2**32):
        return False
    return int(p2) == REPOSITION_CHANGE_MODE


def on_set_mode(commander: Commander, msg: Any) -> None:
    """SET_MODE (11): as PX4, an internal DO_SET_MODE (base mode, main mode, sub mode from the
    custom mode's bytes 2 and 3) under the same rules; no COMMAND_ACK: the next HEARTBEAT shows
    the result. Without CUSTOM_MODE_ENABLED it is ignored (as DO_SET_MODE answers UNSUPPORTED)."""
    if msg.target_system != 1 or not msg.base_mode & CUSTOM_MODE_ENABLED:
        return
    main, sub = (msg.custom_mode >> 16) & 0xFF, (msg.custom_mode >> 24) & 0xFF
    commander.set_mode(main, sub)
