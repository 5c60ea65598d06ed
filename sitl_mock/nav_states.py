"""PX4 navigation states, their MAVLink custom_mode, and what each needs to run.

custom_mode layout and the nav_state -> (main, sub) table: src/modules/commander/px4_custom_mode.h
(``get_px4_custom_mode``): ``custom_mode = main << 16 | sub << 24``. Mode requirements:
src/modules/commander/ModeUtil/mode_requirements.cpp (read at PX4-Autopilot commit d9039b0c).
"""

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


class AutoSub(IntEnum):
    READY = 1
    TAKEOFF = 2
    LOITER = 3
    MISSION = 4
    RTL = 5
    LAND = 6


class Nav(IntEnum):
    """vehicle_status_s::NAVIGATION_STATE_* values (the subset the mock flies)."""

    MANUAL = 0
    ALTCTL = 1
    POSCTL = 2
    AUTO_LOITER = 4
    AUTO_RTL = 5
    DESCEND = 12
    TERMINATION = 13
    OFFBOARD = 14
    STAB = 15
    AUTO_TAKEOFF = 17
    AUTO_LAND = 18


#: nav_state -> (main, sub); DESCEND reports as AUTO/LAND and TERMINATION as MANUAL, as in PX4.
_CUSTOM = {
    Nav.MANUAL: (Main.MANUAL, 0),
    Nav.ALTCTL: (Main.ALTCTL, 0),
    Nav.POSCTL: (Main.POSCTL, 0),
    Nav.AUTO_LOITER: (Main.AUTO, AutoSub.LOITER),
    Nav.AUTO_RTL: (Main.AUTO, AutoSub.RTL),
    Nav.DESCEND: (Main.AUTO, AutoSub.LAND),
    Nav.TERMINATION: (Main.MANUAL, 0),
    Nav.OFFBOARD: (Main.OFFBOARD, 0),
    Nav.STAB: (Main.STABILIZED, 0),
    Nav.AUTO_TAKEOFF: (Main.AUTO, AutoSub.TAKEOFF),
    Nav.AUTO_LAND: (Main.AUTO, AutoSub.LAND),
}


def custom_mode(nav: Nav) -> int:
    main, sub = _CUSTOM[nav]
    return (int(main) << 16) | (int(sub) << 24)


def nav_from_request(main: int, sub: int) -> Nav | None:
    """The nav_state a DO_SET_MODE / SET_MODE request asks for, or None if the mock lacks it."""
    if main == Main.AUTO:
        return {
            AutoSub.TAKEOFF: Nav.AUTO_TAKEOFF,
            AutoSub.LOITER: Nav.AUTO_LOITER,
            AutoSub.RTL: Nav.AUTO_RTL,
            AutoSub.LAND: Nav.AUTO_LAND,
        }.get(sub)
    return {
        Main.MANUAL: Nav.MANUAL,
        Main.ALTCTL: Nav.ALTCTL,
        Main.POSCTL: Nav.POSCTL,
        Main.OFFBOARD: Nav.OFFBOARD,
        Main.STABILIZED: Nav.STAB,
    }.get(main)


def nav_name(nav: Nav) -> str:
    return {
        Nav.AUTO_LOITER: "Hold",
        Nav.AUTO_RTL: "Return",
        Nav.AUTO_TAKEOFF: "Takeoff",
        Nav.AUTO_LAND: "Land",
        Nav.DESCEND: "Descend",
        Nav.TERMINATION: "Termination",
        Nav.OFFBOARD: "Offboard",
        Nav.POSCTL: "Position",
        Nav.ALTCTL: "Altitude",
        Nav.STAB: "Stabilized",
        Nav.MANUAL: "Manual",
    }[nav]


# Requirement names (failsafe_flags_s mode_req_*), per nav_state, from mode_requirements.cpp.
ANG, ATT, LPOS, LPOS_RELAXED, GPOS, LALT, OFFB, HOME, MANUAL_CTL, PREVENT_ARM = (
    "angular_velocity", "attitude", "local_position", "local_position_relaxed", "global_position",
    "local_alt", "offboard_signal", "home_position", "manual_control", "prevent_arming",
)
REQUIREMENTS: dict[Nav, frozenset[str]] = {
    Nav.MANUAL: frozenset({MANUAL_CTL}),
    Nav.ALTCTL: frozenset({ANG, ATT, LALT, MANUAL_CTL}),
    Nav.POSCTL: frozenset({ANG, ATT, LALT, LPOS_RELAXED, MANUAL_CTL}),
    Nav.AUTO_LOITER: frozenset({ANG, ATT, LPOS, GPOS, LALT}),
    Nav.AUTO_RTL: frozenset({ANG, ATT, LPOS, GPOS, LALT, HOME, PREVENT_ARM}),
    Nav.DESCEND: frozenset({ANG, ATT, PREVENT_ARM}),
    Nav.TERMINATION: frozenset({PREVENT_ARM}),
    Nav.OFFBOARD: frozenset({ANG, ATT, OFFB}),
    Nav.STAB: frozenset({ANG, ATT, MANUAL_CTL}),
    Nav.AUTO_TAKEOFF: frozenset({ANG, ATT, LPOS, LALT}),
    Nav.AUTO_LAND: frozenset({ANG, ATT, LALT, LPOS_RELAXED, PREVENT_ARM}),
}


def missing_requirements(nav: Nav, invalid: frozenset[str]) -> frozenset[str]:
    """Requirements of ``nav`` among the currently ``invalid`` conditions.

    As FailsafeBase::modeCanRun (framework.cpp) this ignores manual control and prevent_arming;
    arming checks add those (``sitl_mock.commander.Commander``).
    """
    return (REQUIREMENTS[nav] - {MANUAL_CTL, PREVENT_ARM}) & invalid
