"""One vehicle of a MAVLink link, as the link core keeps it: who owns its system id, what it
reported, the set points it follows and the commands in flight to it (pure state: times are
passed in, seconds on the link's clock).

It also ties the commands to the telemetry: each command's effect (what its autopilot strategy
expects to see, :meth:`links.mavlink.autopilots.AutopilotStrategy.expectation`) is checked
against the telemetry received after the command was first sent, whenever a HEARTBEAT,
EXTENDED_SYS_STATE, LOCAL_POSITION_NED or home position arrives while a command is in flight,
so that a lost COMMAND_ACK does not fail a command whose effect the vehicle reports
(:mod:`links.mavlink.commands`).
"""

from __future__ import annotations

import math
from collections.abc import Hashable

import numpy as np

from links.base import VehicleTelemetry
from links.mavlink.autopilots import PX4, Expectation, GenericAutopilot
from links.mavlink.commands import CommandTracker, Effect, Params, RetryPolicy
from links.mavlink.messages import Inbound, mavlink
from links.mavlink.options import MavlinkOptions
from links.mavlink.parameters import ParamTracker
from links.mavlink.setpoints import SetpointStream
from links.mavlink.telemetry import Decoder, RateMeter, TelemetryState
from links.mavlink.worldframe import WorldFrame

__all__ = ["Address", "VehicleState"]

Address = Hashable  # where bytes came from or go to, as the transport names it
MSG = mavlink
# The telemetry that can show a command's effect, by message id -> what it refreshes.
_EVIDENCE = {
    MSG.MAVLINK_MSG_ID_HEARTBEAT: "heartbeat",
    MSG.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: "landed",
    MSG.MAVLINK_MSG_ID_LOCAL_POSITION_NED: "position",
    MSG.MAVLINK_MSG_ID_HOME_POSITION: "home",
    MSG.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: "home",
}
_NO_STRATEGY = GenericAutopilot()  # arming and take-off mean the same before a HEARTBEAT


class VehicleState:
    """One vehicle of the link: who owns its system id, its telemetry, set points, commands."""

    def __init__(
        self,
        *,
        vehicle_id: str,
        system_id: int,
        options: MavlinkOptions,
        inbound: dict[int, Inbound],
        command_out: list,  # Attempt | Finished | ParamSend | ParamDone, drained by the core
        created_s: float,
    ) -> None:
        self.vehicle_id = vehicle_id
        self.system_id = system_id
        self.created_s = created_s  # zero of the set points' time_boot_ms
        self._loss_timeout_s = options.loss_timeout_s
        self._gcs_system_id = options.gcs_system_id
        # Routing: the source that is this vehicle's autopilot.
        self.owner_addr: Address | None = None
        self.owner_comp: int | None = None
        self.rogues: set[tuple[Address, int]] = set()
        self.last_heard = -math.inf
        self.lost = False
        self.trimmed: set[int] = set()  # message ids asked to stop (options.trim_streams)
        self.telemetry = TelemetryState(
            vehicle_id, _world_of(vehicle_id, options), inbound, options.offboard_lead_s
        )
        self.setpoints = SetpointStream(
            vehicle_id, options.control_rate_hz, options.setpoint_keepalive_s
        )
        self.commands = CommandTracker(
            vehicle_id,
            command_out,
            policy=RetryPolicy.from_options(options.command_timeout_s, options.command_retries),
            in_progress_timeout_s=options.in_progress_timeout_s,
            effects=self._effect_of,
        )
        # Parameter reads and sets (links.mavlink.parameters), on the commands' retry policy;
        # PX4 sends integer parameters bytewise.
        self.params = ParamTracker(
            vehicle_id,
            command_out,
            policy=self.commands.policy,
            bytewise=lambda: isinstance(self.telemetry.strategy, PX4),
        )
        # When each kind of evidence last arrived, s (link clock).
        self._heard: dict[str, float] = dict.fromkeys(_EVIDENCE.values(), -math.inf)
        self.expected_position_hz = options.position_rate_hz
        self._peak_position_hz = 0.0
        self._snapshot: VehicleTelemetry | None = None
        self._snapshot_at = -math.inf
        self._ack = inbound[mavlink.MAVLINK_MSG_ID_COMMAND_ACK]
        self.dispatch: dict[int, Decoder] = self.telemetry.decoders()
        for msgid, kind in _EVIDENCE.items():
            self.dispatch[msgid] = self._evidence(self.dispatch[msgid], kind)
        self.dispatch[mavlink.MAVLINK_MSG_ID_COMMAND_ACK] = self._on_command_ack
        self._param_value = inbound.get(mavlink.MAVLINK_MSG_ID_PARAM_VALUE)
        if self._param_value is not None:
            self.dispatch[mavlink.MAVLINK_MSG_ID_PARAM_VALUE] = self._on_param_value

    def _evidence(self, decode: Decoder, kind: str) -> Decoder:
        """``decode``, then note when ``kind`` was heard and let the commands in flight see it."""
        heard = self._heard
        commands = self.commands

        def decoder(payload: bytes, now: float) -> bool:
            changed = decode(payload, now)
            heard[kind] = now
            if commands.busy():
                commands.on_telemetry(now)
            return changed

        return decoder

    def _effect_of(self, command: int, params: Params) -> Effect | None:
        """The effect of ``command`` as telemetry shows it (None: it cannot)."""
        t = self.telemetry
        expectation = (t.strategy or _NO_STRATEGY).expectation(command, params)
        if expectation is None:
            return None
        start_up = float(t.position[2]) if t.position is not None else None
        return lambda since: self._shows(expectation, since, start_up)

    def _shows(self, e: Expectation, since: float, start_up: float | None) -> bool:
        """Whether telemetry received after ``since`` (s) shows ``e``; ``start_up`` is the
        height (m, world up) when the command was first sent."""
        t, heard = self.telemetry, self._heard
        if heard["heartbeat"] > since:
            if e.armed is not None and t.armed == e.armed:
                return True
            if t.mode in e.modes:
                return True
        if e.landed and heard["landed"] > since and t.landed in e.landed:
            return True
        if (
            e.climb_m is not None
            and start_up is not None
            and heard["position"] > since
            and t.position is not None
            and float(t.position[2]) - start_up >= e.climb_m
        ):
            return True
        return e.home and heard["home"] > since and t.home_amsl_m is not None

    def _on_command_ack(self, payload: bytes, now: float) -> bool:
        v = self._ack.decode(payload)
        s = self._ack.slots
        if v[s["target_system"]] not in (0, self._gcs_system_id):
            return False  # an answer to another GCS
        self.commands.on_ack(v[s["command"]], v[s["result"]], v[s["progress"]], now)
        return False

    def _on_param_value(self, payload: bytes, now: float) -> bool:
        spec = self._param_value
        params = self.params
        if spec is None or not (params.busy() or params.owes_answers()):
            return False
        v = spec.decode(payload)
        s = spec.slots
        raw = v[s["param_id"]]
        name = raw.split(b"\x00", 1)[0].decode("ascii", "replace")
        if not params.wants(name):
            return False
        params.on_value(name, float(v[s["param_value"]]), int(v[s["param_type"]]), now)
        return False

    def link_quality(self, now: float) -> float:
        """Share of the expected LOCAL_POSITION_NED samples that arrived in the last second."""
        rate = self.telemetry.position_rate.rate(now)
        if rate is None:
            return 1.0 if now - self.last_heard <= self._loss_timeout_s else 0.0
        if rate > self._peak_position_hz:
            self._peak_position_hz = rate
        expected = self.expected_position_hz or max(self._peak_position_hz, 1.0)
        return min(1.0, rate / expected)

    def build(self, now: float) -> VehicleTelemetry:
        snap = self.telemetry.snapshot(self.link_quality(now))
        self._snapshot = snap
        self._snapshot_at = now
        return snap

    def changed(self) -> None:
        self._snapshot = None

    def snapshot(self, now: float) -> VehicleTelemetry | None:
        """The newest snapshot (rebuilt when older than a rate bucket), None before the vehicle
        was heard."""
        if self.owner_addr is None:
            return None
        snap = self._snapshot
        if snap is None or now - self._snapshot_at > RateMeter.BUCKET_S:
            snap = self.build(now)
        return snap

    def connected(self, now: float) -> bool:
        return self.owner_addr is not None and now - self.last_heard <= self._loss_timeout_s

    def placement_problem(self) -> str | None:
        """Why the vehicle has no world position yet (one short phrase, e.g. "waiting for its
        origin (GPS_GLOBAL_ORIGIN or HOME_POSITION)"), None once its local origin is placed in
        the world frame (:mod:`links.mavlink.worldframe`)."""
        return self.telemetry.placement_problem()


def _world_of(vehicle_id: str, options: MavlinkOptions) -> WorldFrame:
    """The world frame that places ``vehicle_id``: the process's (``options.world``, with the
    vehicle's ``origins`` entry fixed in it), or, without one, the local-is-world default."""
    world = options.world
    if world is None:
        return WorldFrame.local_is_world(options.origins)
    origin = options.origins.get(vehicle_id)
    if origin is not None:
        world.add_fixed(vehicle_id, np.asarray(origin, dtype=float))
    return world
