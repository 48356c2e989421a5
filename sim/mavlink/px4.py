"""PX4's flight modes as they appear on the wire, and the HEARTBEAT fields derived from them.

PX4 packs its mode into HEARTBEAT.custom_mode as ``(sub_mode << 24) | (main_mode << 16)`` (the
``px4_custom_mode`` union: two reserved bytes, then main mode, then sub mode). Commands carry the
two bytes separately: MAV_CMD_DO_SET_MODE has param2 = main mode, param3 = sub mode; the SET_MODE
message carries the packed value. Numbers follow PX4's ``px4_custom_mode.h``.
"""

from __future__ import annotations

import enum

from pymavlink.dialects.v20 import common as mavlink

__all__ = [
    "AutoSubMode",
    "MainMode",
    "NavState",
    "base_mode_for",
    "custom_mode_for",
    "nav_state_from_custom",
]


class MainMode(enum.IntEnum):
    """PX4_CUSTOM_MAIN_MODE_*."""

    MANUAL = 1
    ALTCTL = 2
    POSCTL = 3
    AUTO = 4
    ACRO = 5
    OFFBOARD = 6
    STABILIZED = 7
    RATTITUDE_LEGACY = 8
    SIMPLE = 9
    TERMINATION = 10


class AutoSubMode(enum.IntEnum):
    """PX4_CUSTOM_SUB_MODE_AUTO_*."""

    READY = 1
    TAKEOFF = 2
    LOITER = 3
    MISSION = 4
    RTL = 5
    LAND = 6
    FOLLOW_TARGET = 8
    PRECLAND = 9
    VTOL_TAKEOFF = 10


class NavState(enum.Enum):
    """The navigation states this simulator knows, each with its (main, sub) wire encoding.

    The value is ``(main_mode, sub_mode)``; the name is what a ground station shows.
    """

    MANUAL = (MainMode.MANUAL, 0)
    ALTCTL = (MainMode.ALTCTL, 0)
    POSCTL = (MainMode.POSCTL, 0)
    AUTO_MISSION = (MainMode.AUTO, AutoSubMode.MISSION)
    AUTO_LOITER = (MainMode.AUTO, AutoSubMode.LOITER)
    AUTO_RTL = (MainMode.AUTO, AutoSubMode.RTL)
    AUTO_TAKEOFF = (MainMode.AUTO, AutoSubMode.TAKEOFF)
    AUTO_LAND = (MainMode.AUTO, AutoSubMode.LAND)
    ACRO = (MainMode.ACRO, 0)
    OFFBOARD = (MainMode.OFFBOARD, 0)
    STAB = (MainMode.STABILIZED, 0)
    TERMINATION = (MainMode.TERMINATION, 0)

    @property
    def main_mode(self) -> int:
        return int(self.value[0])

    @property
    def sub_mode(self) -> int:
        return int(self.value[1])

    @property
    def is_auto(self) -> bool:
        return self.value[0] == MainMode.AUTO


def custom_mode_for(state: NavState) -> int:
    """HEARTBEAT.custom_mode for ``state``: ``(sub << 24) | (main << 16)``."""
    return (state.sub_mode << 24) | (state.main_mode << 16)


def nav_state_from_custom(main_mode: int, sub_mode: int) -> NavState | None:
    """The navigation state a (main, sub) pair asks for, as PX4's commander decodes it.

    Returns None for pairs PX4 would not map to a state (unknown main mode, unsupported auto
    sub mode). As in PX4, AUTO with sub mode 0 means AUTO_MISSION and POSCTL ignores its sub mode.
    """
    try:
        main = MainMode(int(main_mode))
    except ValueError:
        return None
    if main == MainMode.AUTO:
        if sub_mode == 0:
            return NavState.AUTO_MISSION
        for state in NavState:
            if state.is_auto and state.sub_mode == sub_mode:
                return state
        return None
    table = {
        MainMode.MANUAL: NavState.MANUAL,
        MainMode.ALTCTL: NavState.ALTCTL,
        MainMode.POSCTL: NavState.POSCTL,
        MainMode.ACRO: NavState.ACRO,
        MainMode.OFFBOARD: NavState.OFFBOARD,
        MainMode.STABILIZED: NavState.STAB,
        MainMode.TERMINATION: NavState.TERMINATION,
    }
    return table.get(main)


def base_mode_for(state: NavState, armed: bool) -> int:
    """HEARTBEAT.base_mode as PX4 reports it: custom mode enabled, armed flag, mode-class flags."""
    flags = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
    if armed:
        flags |= mavlink.MAV_MODE_FLAG_SAFETY_ARMED
    if state in (NavState.MANUAL, NavState.ACRO):
        flags |= mavlink.MAV_MODE_FLAG_MANUAL_INPUT_ENABLED
    elif state in (NavState.STAB, NavState.ALTCTL):
        flags |= (
            mavlink.MAV_MODE_FLAG_MANUAL_INPUT_ENABLED | mavlink.MAV_MODE_FLAG_STABILIZE_ENABLED
        )
    elif state == NavState.POSCTL:
        flags |= (
            mavlink.MAV_MODE_FLAG_MANUAL_INPUT_ENABLED
            | mavlink.MAV_MODE_FLAG_STABILIZE_ENABLED
            | mavlink.MAV_MODE_FLAG_GUIDED_ENABLED
        )
    elif state.is_auto or state == NavState.OFFBOARD:
        flags |= (
            mavlink.MAV_MODE_FLAG_AUTO_ENABLED
            | mavlink.MAV_MODE_FLAG_STABILIZE_ENABLED
            | mavlink.MAV_MODE_FLAG_GUIDED_ENABLED
        )
    return flags
