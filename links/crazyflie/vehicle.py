"""One Crazyflie as the service sees it: telemetry and commands (``links.base.VehicleHandle``).

Flight modes of the link (``VehicleTelemetry.mode``):

- ``IDLE``: on the ground, motors off.
- ``TAKEOFF`` -> ``HIGH_LEVEL``: the firmware's high-level commander climbs and then holds the
  position by itself (it feeds the firmware's set point watchdog, no streaming needed).
- ``VELOCITY``: streamed world-frame velocity set points (generic commander,
  ``send_velocity_world_setpoint``); the keep-alive re-sends one at least every ``keepalive_s``.
  Streaming pre-empts the high-level commander; leaving this mode sends ``notify setpoint stop``
  first so that the high-level commander may take over again (firmware rule).
- ``HOLD``: high-level ``go_to`` to the current position, then held by the firmware.
- ``LANDING`` -> ``IDLE``; ``EMERGENCY``: motors stopped, the supervisor is locked (reboot).

High-level commands are answered by the firmware with ``[cmd, b1, b2, errno]``; a non-zero errno
raises :class:`CommandError` (a command without an answer after every retry is counted in
``hl_unanswered`` and not fatal by itself). Take-off and landing then wait for the telemetry to
show the end state, or raise :class:`CommandTimeout`.
"""

from __future__ import annotations

import asyncio
import contextlib
import struct
import warnings
from collections.abc import Callable
from typing import TYPE_CHECKING

import numpy as np
from cflib.crazyflie.high_level_commander import HighLevelCommander
from cflib.crtp.crtpstack import CRTPPort

from links.base import CommandError, CommandTimeout, VehicleHandle, VehicleTelemetry
from links.crazyflie.keepalive import SetpointKeepAlive
from links.crazyflie.telemetry import SupervisorInfo, decode_state

if TYPE_CHECKING:
    from links.crazyflie.link import CrazyflieLink

__all__ = ["CrazyflieVehicle"]

HL_STOP, HL_GO_TO, HL_GO_TO_2, HL_TAKEOFF_2, HL_LAND_2 = 3, 4, 12, 7, 8
SUP_INFO_CH = 0
SUP_GET_BITFIELD, SUP_ARM = 0x0C, 0x01
BIT_LOCKED = 1 << 6
HOLD_GOTO_S = 1.0


class CrazyflieVehicle(VehicleHandle):
    def __init__(self, vehicle_id: str, link: CrazyflieLink) -> None:
        self.vehicle_id = vehicle_id
        self._link = link
        self.mode = "IDLE"
        self._telemetry: VehicleTelemetry | None = None
        self._raw: dict[str, float] = {}
        self._ground_z_cf = 0.0
        self._waiters: list[asyncio.Future[None]] = []
        self._keepalive: SetpointKeepAlive | None = None
        self.setpoints_sent = 0
        self.setpoints_bad = 0
        self.setpoints_ignored = 0
        self.hl_unanswered = 0

    # --- called by the link ---------------------------------------------------------------------
    def on_connected(self) -> None:
        opts = self._link.options
        self._keepalive = SetpointKeepAlive(
            send=self._send_velocity,
            period_s=opts.keepalive_s,
            hold_s=opts.setpoint_hold_s,
            clock=self._link.clock,
            name=f"cf-keepalive-{self.vehicle_id}",
        )
        self._keepalive.start()

    def on_closing(self) -> None:
        if self._keepalive is not None:
            self._keepalive.stop()

    def on_lost(self) -> None:
        if self._keepalive is not None:
            self._keepalive.activate(False)

    def on_log(self, stamp_s: float, received_s: float, data: dict[str, float]) -> VehicleTelemetry:
        if self._telemetry is None:
            info = data.get("supervisor.info")
            if info is not None and SupervisorInfo(int(info)).flying:
                self.mode = "HIGH_LEVEL"  # joined a vehicle that is already in the air
            self._ground_z_cf = float(data["stateEstimate.z"]) if self.mode == "IDLE" else 0.0
        self._raw = data
        self._telemetry = decode_state(
            vehicle_id=self.vehicle_id,
            frame=self._link.frame,
            stamp_s=stamp_s,
            received_s=received_s,
            data=data,
            mode=self.mode,
            link_quality=self._link.link_quality(),
            ground_z_cf=self._ground_z_cf,
        )
        for fut in self._waiters:
            if not fut.done():
                fut.set_result(None)
        self._waiters.clear()
        return self._telemetry

    def stats(self) -> dict[str, int]:
        ka = self._keepalive
        return {
            "setpoints_sent": self.setpoints_sent,
            "setpoints_bad": self.setpoints_bad,
            "setpoints_ignored": self.setpoints_ignored,
            "keepalive_resent": ka.resent if ka else 0,
            "keepalive_hover": ka.hover_sent if ka else 0,
            "hl_unanswered": self.hl_unanswered,
        }

    # --- VehicleHandle --------------------------------------------------------------------------
    def telemetry(self) -> VehicleTelemetry | None:
        return self._telemetry

    def connected(self) -> bool:
        return self._link.connected()

    async def arm(self) -> None:
        await self._arming(True)

    async def disarm(self) -> None:
        await self._arming(False)

    async def takeoff(self, altitude_m: float) -> None:
        """Climb to ``altitude_m`` above the take-off point and hold; returns at that altitude.

        From the ground: high-level take-off. Already flying: a high-level go-to straight up or
        down to that altitude (the firmware refuses a take-off while its planner flies).
        """
        what = "takeoff"
        if not (np.isfinite(altitude_m) and altitude_m > 0):
            raise CommandError(self.vehicle_id, what, f"bad altitude {altitude_m!r} m")
        self._require_usable(what)
        info = self._info()
        if info is not None and not info.can_fly:
            raise CommandError(
                self.vehicle_id, what, f"cannot fly (supervisor.info=0x{info.bits:02x})"
            )
        opts = self._link.options
        airborne = self.mode in ("HIGH_LEVEL", "HOLD", "VELOCITY")
        x, y, z0 = self._position_cf()
        if not airborne:
            self._ground_z_cf = z0
        target = self._ground_z_cf + float(altitude_m)
        duration = max(abs(target - z0) / opts.takeoff_velocity_mps, opts.min_maneuver_s)
        self._leave_velocity_mode()
        if airborne:
            cmd = HL_GO_TO_2 if self._link.protocol_version >= 8 else HL_GO_TO
            await self._high_level(what, cmd, lambda hlc: hlc.go_to(x, y, target, 0.0, duration))
        else:
            await self._high_level(
                what, HL_TAKEOFF_2, lambda hlc: hlc.takeoff(target, duration, yaw=None),
                retried_refusal_ok=True,
            )
        self.mode = "TAKEOFF"
        tol = opts.position_tolerance_m
        try:
            await self._wait_state(
                lambda d: abs(d["stateEstimate.z"] - target) < tol
                and abs(d.get("stateEstimate.vz", 0.0)) < 0.1,
                duration + opts.settle_timeout_s, what, f"did not reach z={target:.2f} m",
            )
        finally:
            self.mode = "HIGH_LEVEL" if self.mode == "TAKEOFF" else self.mode

    async def start_velocity_control(self) -> None:
        what = "start_velocity_control"
        self._require_usable(what)
        if self.mode not in ("HIGH_LEVEL", "HOLD", "VELOCITY"):
            raise CommandError(
                self.vehicle_id, what, f"not flying (mode {self.mode}): take off first"
            )
        assert self._keepalive is not None
        self._keepalive.activate(True)
        self.mode = "VELOCITY"
        self._send_velocity(np.zeros(3))  # pre-empts the high-level commander now

    def set_velocity(self, velocity_enu: np.ndarray) -> None:
        """Stream one set point ((3,) m/s ENU). Sent only in VELOCITY mode; never raises."""
        try:
            v = np.asarray(velocity_enu, dtype=float).reshape(3)
        except (TypeError, ValueError):
            self.setpoints_bad += 1
            return
        if not np.all(np.isfinite(v)):
            self.setpoints_bad += 1
            v = np.zeros(3)
        top = self._link.options.max_speed_mps
        speed = float(np.linalg.norm(v))
        if speed > top:
            v = v * (top / speed)
        v_cf = self._link.frame.velocity_to_cf(v)
        ka = self._keepalive
        if ka is None or not ka.active or self.mode != "VELOCITY":
            self.setpoints_ignored += 1
            return
        try:
            self._send_velocity(v_cf)
        except Exception:  # a link that cflib is closing; loss is reported by the link
            self.setpoints_bad += 1
            return
        ka.note(v_cf, sent=True)

    async def hold(self) -> None:
        """Stop and hover where the vehicle is, held by the firmware (high-level go-to)."""
        what = "hold"
        self._require_usable(what)
        if self.mode in ("IDLE", "LANDING"):
            raise CommandError(self.vehicle_id, what, f"not flying (mode {self.mode})")
        x, y, z = self._position_cf()
        self._leave_velocity_mode()
        cmd = HL_GO_TO_2 if self._link.protocol_version >= 8 else HL_GO_TO
        await self._high_level(what, cmd, lambda hlc: hlc.go_to(x, y, z, 0.0, HOLD_GOTO_S))
        self.mode = "HOLD"

    async def land(self) -> None:
        """High-level landing to the take-off altitude; returns once the motors are off."""
        what = "land"
        if self.mode == "IDLE" and not self._flying():
            return
        self._require_usable(what)
        opts = self._link.options
        height = max(self._z_cf() - self._ground_z_cf, 0.0)
        duration = max(height / opts.land_velocity_mps, opts.min_maneuver_s)
        ground = self._ground_z_cf
        self._leave_velocity_mode()
        await self._high_level(
            what, HL_LAND_2, lambda hlc: hlc.land(ground, duration, yaw=None),
            retried_refusal_ok=True,
        )
        self.mode = "LANDING"
        try:
            await self._wait_state(
                lambda d: not self._flying(d)
                and abs(d["stateEstimate.z"] - ground) < opts.position_tolerance_m,
                duration + opts.settle_timeout_s, what, "still flying",
            )
        finally:
            if self.mode == "LANDING":
                self.mode = "IDLE"
        await self._high_level(what, HL_STOP, lambda hlc: hlc.stop())

    async def emergency_stop(self) -> None:
        """Motors off now. Confirmed through the supervisor's locked bit (protocol >= 12)."""
        what = "emergency_stop"
        if self._keepalive is not None:
            self._keepalive.activate(False)
        self.mode = "EMERGENCY"
        link = self._link
        if link.cf is None:
            raise CommandError(self.vehicle_id, what, "link not open")
        cf = link.cf
        if link.protocol_version < 12:  # no supervisor port: cflib falls back, unanswered
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                for _ in range(link.options.command_retries):
                    cf.supervisor.send_emergency_stop()
            return
        for _ in range(link.options.command_retries):
            cf.supervisor.send_emergency_stop()
            answer = await link.request(
                CRTPPort.SUPERVISOR, SUP_GET_BITFIELD,
                lambda: link.send_packet(CRTPPort.SUPERVISOR, SUP_INFO_CH,
                                         bytes((SUP_GET_BITFIELD,))),
                what,
            )
            locked = answer is not None and len(answer) >= 3 and (
                struct.unpack("<H", answer[1:3])[0] & BIT_LOCKED
            )
            if locked:
                return
        raise CommandTimeout(self.vehicle_id, what, "supervisor never reported locked")

    # --- internals ------------------------------------------------------------------------------
    def _send_velocity(self, v_cf: np.ndarray) -> None:
        cf = self._link.cf
        if cf is None:
            raise RuntimeError("link closed")
        cf.commander.send_velocity_world_setpoint(float(v_cf[0]), float(v_cf[1]),
                                                  float(v_cf[2]), 0.0)
        self.setpoints_sent += 1

    def _leave_velocity_mode(self) -> None:
        if self._keepalive is not None:
            self._keepalive.activate(False)
        if self.mode == "VELOCITY" and self._link.cf is not None:
            self._link.cf.commander.send_notify_setpoint_stop()

    def _require_usable(self, what: str) -> None:
        if self._link.cf is None or not self._link.connected():
            raise CommandError(self.vehicle_id, what, "vehicle not connected")
        if self.mode == "EMERGENCY":
            raise CommandError(self.vehicle_id, what, "emergency-stopped (reboot required)")
        if self._telemetry is None:
            raise CommandError(self.vehicle_id, what, "no telemetry yet")

    def _info(self) -> SupervisorInfo | None:
        bits = self._raw.get("supervisor.info")
        return None if bits is None else SupervisorInfo(int(bits))

    def _flying(self, data: dict[str, float] | None = None) -> bool:
        d = self._raw if data is None else data
        bits = d.get("supervisor.info")
        if bits is not None:
            return SupervisorInfo(int(bits)).flying
        return float(d.get("stateEstimate.z", 0.0)) > self._ground_z_cf + 0.05

    def _z_cf(self) -> float:
        return float(self._raw["stateEstimate.z"])

    def _position_cf(self) -> tuple[float, float, float]:
        d = self._raw
        return float(d["stateEstimate.x"]), float(d["stateEstimate.y"]), float(d["stateEstimate.z"])

    async def _high_level(
        self, what: str, cmd: int, send_with: Callable[[HighLevelCommander], None],
        retried_refusal_ok: bool = False,
    ) -> None:
        """Send through cflib's high-level commander until the firmware answers ``cmd``."""
        link = self._link
        attempts = 0

        def send() -> None:
            nonlocal attempts
            attempts += 1
            if link.cf is None:
                raise RuntimeError("link closed")
            send_with(link.cf.high_level_commander)

        answer = await link.request(CRTPPort.SETPOINT_HL, cmd, send, what)
        if answer is None:
            if not link.connected():
                raise CommandTimeout(self.vehicle_id, what, "no answer: vehicle not connected")
            # Firmware that does not answer high-level commands: the manoeuvre's telemetry
            # check (take-off, landing) is then the only confirmation.
            self.hl_unanswered += 1
            return
        ret = answer[3] if len(answer) >= 4 else 0
        if ret == 1 and attempts > 1 and retried_refusal_ok:
            return  # an earlier copy was accepted, its answer lost: the planner is now busy
        if ret:
            raise CommandError(self.vehicle_id, what,
                               f"refused by the high-level commander (errno {ret})")

    async def _arming(self, do_arm: bool) -> None:
        what = "arm" if do_arm else "disarm"
        link = self._link
        if link.cf is None:
            raise CommandError(self.vehicle_id, what, "link not open")
        cf = link.cf
        if link.protocol_version < 12:  # legacy platform request, unanswered
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                cf.supervisor.send_arming_request(do_arm)
            return
        answer = await link.request(
            CRTPPort.SUPERVISOR, SUP_ARM, lambda: cf.supervisor.send_arming_request(do_arm), what
        )
        if answer is None or len(answer) < 3:
            raise CommandTimeout(self.vehicle_id, what, "no answer from the supervisor")
        success, armed = bool(answer[1]), bool(answer[2])
        if not success or armed != do_arm:
            raise CommandError(self.vehicle_id, what,
                               f"supervisor refused (success={success}, armed={armed})")

    async def _wait_state(
        self, done: Callable[[dict[str, float]], bool], timeout: float, what: str, why: str
    ) -> None:
        loop = asyncio.get_running_loop()
        deadline = loop.time() + timeout
        while not (self._raw and done(self._raw)):
            if self.mode == "EMERGENCY":
                raise CommandError(self.vehicle_id, what, "emergency stop during the manoeuvre")
            remaining = deadline - loop.time()
            if remaining <= 0:
                raise CommandTimeout(self.vehicle_id, what, f"{why} after {timeout:.1f} s")
            fut: asyncio.Future[None] = loop.create_future()
            self._waiters.append(fut)
            with contextlib.suppress(asyncio.TimeoutError):
                await asyncio.wait_for(fut, min(remaining, 0.5))
