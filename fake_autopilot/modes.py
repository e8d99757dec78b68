"""PX4 flight modes as they travel in HEARTBEAT.custom_mode (protocol note §5)."""

from __future__ import annotations

from enum import IntEnum


class Main(IntEnum):
    MANUAL = 1
    ALTCTL = 2
    POSCTL = 3
    AUTO = 4
    ACRO = 5
    OFFBOARD = 6
    STABILIZED = 7
    RATTITUDE = 8


class Sub(IntEnum):
    NONE = 0
    READY = 1
    TAKEOFF = 2
    LOITER = 3
    MISSION = 4
    RTL = 5
    LAND = 6


class PosctlSub(IntEnum):
    """POSCTL sub-modes (PX4_CUSTOM_SUB_MODE_POSCTL_*): bits 24-31 with main mode POSCTL."""

    NONE = 0
    ORBIT = 1


Mode = tuple[Main, int]  # (main, sub): Sub with AUTO, PosctlSub with POSCTL, else 0
HOLD: Mode = (Main.AUTO, Sub.LOITER)
TAKEOFF: Mode = (Main.AUTO, Sub.TAKEOFF)
LAND: Mode = (Main.AUTO, Sub.LAND)
RTL: Mode = (Main.AUTO, Sub.RTL)
MISSION: Mode = (Main.AUTO, Sub.MISSION)
OFFBOARD: Mode = (Main.OFFBOARD, Sub.NONE)
POSCTL: Mode = (Main.POSCTL, Sub.NONE)
ALTCTL: Mode = (Main.ALTCTL, Sub.NONE)
ORBIT: Mode = (Main.POSCTL, PosctlSub.ORBIT)  # DO_ORBIT: custom_mode 0x01030000, as PX4

NAMES = {
    HOLD: "Hold",
    TAKEOFF: "Takeoff",
    LAND: "Land",
    RTL: "Return",
    MISSION: "Mission",
    OFFBOARD: "Offboard",
    POSCTL: "Position",
    ALTCTL: "Altitude",
    ORBIT: "Orbit",
}


def custom_mode(mode: Mode) -> int:
    main, sub = mode
    return (int(main) << 16) | ((int(sub) if main in (Main.AUTO, Main.POSCTL) else 0) << 24)


def name(mode: Mode) -> str:
    return NAMES.get(mode, f"{mode[0].name}.{getattr(mode[1], 'name', mode[1])}")
