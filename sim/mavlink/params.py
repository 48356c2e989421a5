"""A small PX4-like parameter table and the wire encoding of its values.

PX4 sends integer parameters *bytewise*: the int32's four bytes travel in PARAM_VALUE.param_value
as if they were a float (MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE, which AUTOPILOT_VERSION
announces). Floats travel as themselves. On PARAM_SET an INT32-typed value is decoded bytewise
(the PARAM_SET handler, like PX4, refuses a wire type other than the parameter's own).

Every parameter can be set, and PARAM_SET's answer carries the value set. As on PX4, some take
effect only at the next boot (MAV_SYS_ID, MAV_COMP_ID, BAT1_N_CELLS, BAT1_CAPACITY); the
simulator never reboots, so it keeps the identity and battery it started with. Unlike PX4, values
are clamped to the parameter's range (PX4 stores them and only a ground station warns), so that
no parameter can make the simulated physics blow up; the answer then carries the clamped value.

Defaults are PX4's (v1.14 ``commander_params.yaml`` and friends) unless noted.
"""

from __future__ import annotations

import math
import struct
from collections.abc import Iterator
from dataclasses import dataclass
from typing import ClassVar

from pymavlink.dialects.v20 import common as mavlink

__all__ = ["PX4_PARAMS", "ParamSpec", "ParamTable", "decode_wire_value", "encode_wire_value"]

REAL32 = mavlink.MAV_PARAM_TYPE_REAL32
INT32 = mavlink.MAV_PARAM_TYPE_INT32


@dataclass(frozen=True)
class ParamSpec:
    """One parameter: name (<= 16 chars), MAV_PARAM_TYPE, default, allowed range."""

    name: str
    type: int
    default: float
    minimum: float = -math.inf
    maximum: float = math.inf
    doc: str = ""


PX4_PARAMS: tuple[ParamSpec, ...] = (
    ParamSpec("COM_OF_LOSS_T", REAL32, 1.0, 0.0, 60.0, "offboard loss timeout, s"),
    ParamSpec(
        "COM_OBL_RC_ACT",
        INT32,
        0,
        0,
        7,
        "offboard loss action: 0 pos,1 alt,2 stab (no RC here: land),3 RTL,4 land,5 hold,"
        "6 terminate,7 disarm",
    ),
    ParamSpec("COM_FAIL_ACT_T", REAL32, 5.0, 0.0, 25.0, "hold before the failsafe action, s"),
    ParamSpec("COM_DISARM_LAND", REAL32, 2.0, -1.0, 20.0, "auto disarm after landing, s"),
    ParamSpec("COM_DISARM_PRFLT", REAL32, 10.0, -1.0, 60.0, "auto disarm if no takeoff, s"),
    ParamSpec("COM_RC_IN_MODE", INT32, 4, 0, 8, "manual control source (4: none; sim has no RC)"),
    ParamSpec("NAV_DLL_ACT", INT32, 0, 0, 6, "GCS loss action (not simulated)"),
    ParamSpec("MIS_TAKEOFF_ALT", REAL32, 2.5, 0.0, 100.0, "takeoff altitude above home, m"),
    ParamSpec("MPC_TKO_SPEED", REAL32, 1.5, 0.1, 5.0, "takeoff climb rate, m/s"),
    ParamSpec("MPC_LAND_SPEED", REAL32, 0.7, 0.1, 3.0, "landing descent rate, m/s"),
    ParamSpec("MPC_XY_VEL_MAX", REAL32, 12.0, 0.0, 20.0, "horizontal speed limit, m/s"),
    ParamSpec("MPC_XY_CRUISE", REAL32, 5.0, 0.0, 20.0, "horizontal speed in auto modes, m/s"),
    ParamSpec("MPC_Z_VEL_MAX_UP", REAL32, 3.0, 0.5, 8.0, "climb rate limit, m/s"),
    ParamSpec("MPC_Z_VEL_MAX_DN", REAL32, 1.5, 0.5, 4.0, "descent rate limit, m/s"),
    ParamSpec("MPC_XY_P", REAL32, 0.95, 0.0, 2.0, "horizontal position gain, 1/s"),
    ParamSpec("MPC_Z_P", REAL32, 1.0, 0.0, 1.5, "vertical position gain, 1/s"),
    ParamSpec("MPC_YAWRAUTO_MAX", REAL32, 45.0, 0.0, 360.0, "auto yaw rate limit, deg/s"),
    ParamSpec("RTL_RETURN_ALT", REAL32, 60.0, 0.0, 150.0, "RTL altitude above home, m"),
    ParamSpec("BAT_LOW_THR", REAL32, 0.15, 0.12, 0.5, "low battery threshold, 0..1"),
    ParamSpec("BAT_CRIT_THR", REAL32, 0.07, 0.05, 0.25, "critical battery threshold, 0..1"),
    ParamSpec("BAT_EMERGEN_THR", REAL32, 0.05, 0.03, 0.1, "emergency battery threshold, 0..1"),
    ParamSpec("BAT1_N_CELLS", INT32, 4, 1, 16, "cells in series (at boot; sim: never)"),
    ParamSpec("BAT1_CAPACITY", REAL32, 5000.0, -1.0, 100000.0, "capacity, mAh (at boot)"),
    ParamSpec("SYS_AUTOSTART", INT32, 4001, 0, 9999999, "airframe (generic quadcopter)"),
    ParamSpec("MAV_SYS_ID", INT32, 1, 1, 250, "system id (at the next boot; sim: never)"),
    ParamSpec("MAV_COMP_ID", INT32, 1, 1, 250, "component id (at the next boot; sim: never)"),
)


def encode_wire_value(value: float, param_type: int) -> float:
    """The float that carries ``value`` in PARAM_VALUE/PARAM_SET (bytewise for INT32)."""
    if param_type == INT32:
        return struct.unpack("<f", struct.pack("<i", int(value)))[0]
    return float(value)


def decode_wire_value(wire: float, wire_type: int, stored_type: int) -> float | None:
    """The parameter value a PARAM_SET carries, or None if it cannot be decoded (an int
    parameter sent typed other than INT32, as a C-cast sender does, is rounded; PX4 refuses
    it, and so does :func:`sim.mavlink.commands.on_param_set` before calling this)."""
    if not isinstance(wire, float):
        return None
    if stored_type == INT32:
        if wire_type == INT32:
            return float(struct.unpack("<i", struct.pack("<f", wire))[0])
        if math.isfinite(wire):
            return float(round(wire))
        return None
    return wire if math.isfinite(wire) else None


class ParamTable:
    """The parameters of one simulated vehicle, in a fixed order (the PARAM_VALUE index).

    PX4's by default; an autopilot with other parameters and another wire encoding subclasses it
    (:class:`sim.mavlink.apparams.ApParamTable`) by naming its ``SPECS``, its system id
    parameter ``SYSTEM_ID``, its ``READ_ONLY`` ones and its :meth:`wire_value`.
    """

    SPECS: ClassVar[tuple[ParamSpec, ...]] = PX4_PARAMS
    SYSTEM_ID: ClassVar[str] = "MAV_SYS_ID"
    READ_ONLY: ClassVar[frozenset[str]] = frozenset()

    def __init__(self, overrides: dict[str, float] | None = None, system_id: int = 1) -> None:
        self._specs = {spec.name: spec for spec in self.SPECS}
        self._order = [spec.name for spec in self.SPECS]
        self._values = {spec.name: float(spec.default) for spec in self.SPECS}
        self._values[self.SYSTEM_ID] = float(system_id)
        self.version = 0  # counts changes, so readers can cache what they derive from values
        for name, value in (overrides or {}).items():
            if name not in self._specs:
                raise KeyError(f"unknown parameter {name!r}; known: {', '.join(self._order)}")
            self._values[name] = self._clamp(self._specs[name], float(value))

    def __len__(self) -> int:
        return len(self._order)

    def __iter__(self) -> Iterator[str]:
        return iter(self._order)

    def __getitem__(self, name: str) -> float:
        return self._values[name]

    def spec(self, name: str) -> ParamSpec | None:
        return self._specs.get(name)

    def index(self, name: str) -> int:
        return self._order.index(name)

    def name_at(self, index: int) -> str | None:
        return self._order[index] if 0 <= index < len(self._order) else None

    def set(self, name: str, value: float) -> bool:
        """Set a parameter (clamped to its range, integers rounded). False if unknown,
        read-only or ``value`` not finite."""
        spec = self._specs.get(name)
        if spec is None or name in self.READ_ONLY or not math.isfinite(value):
            return False
        self._values[name] = self._clamp(spec, value)
        self.version += 1
        return True

    @staticmethod
    def _clamp(spec: ParamSpec, value: float) -> float:
        value = min(max(value, spec.minimum), spec.maximum)
        return float(round(value)) if spec.type != REAL32 else value

    def wire_value(self, value: float, param_type: int) -> float:
        """PARAM_VALUE.param_value of a stored value: PX4 sends integers bytewise."""
        return encode_wire_value(value, param_type)

    def param_value_message(self, name: str) -> mavlink.MAVLink_param_value_message:
        """PARAM_VALUE for ``name`` (which must exist)."""
        spec = self._specs[name]
        return mavlink.MAVLink_param_value_message(
            name.encode("ascii"),
            self.wire_value(self._values[name], spec.type),
            spec.type,
            len(self._order),
            self._order.index(name),
        )
