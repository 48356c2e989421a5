"""The velocity set-point stream of one MAVLink vehicle, and why it is bounded (pure state).

The caller's set point goes out at once (lowest latency). Between calls the keep-alive re-sends
the last set point whenever none went out for about one period of ``control_rate_hz`` (>= 5 Hz),
so a planner running slower than the autopilot's offboard timeout, or a dropped datagram, does
not throw the vehicle out of OFFBOARD.

A set point expires ``expire_s`` after the caller gave it (three control periods, at least
0.3 s): the keep-alive then sends zero velocity, i.e. the vehicle brakes and hovers. That is the
planner's own assumption (its safety filter checks every command as "this for one period, then
zero"), so a planner that stalls or dies is never impersonated with a velocity it meant for one
step. The re-sending stops altogether ``keepalive_s`` (1 s by default) after the caller's last
set point; the autopilot's own offboard-loss failsafe (PX4 COM_OF_LOSS_T, ArduPilot GUIDED
timeout) then takes over, and the bus bridge's watchdog holds and lands the vehicle.

While a *forced* zero stream is on (before PX4 OFFBOARD is requested, and while the mode change
is in flight), zero velocity is re-sent however long it lasts; the keep-alive window starts when
the forced stream ends.
"""

from __future__ import annotations

import logging
import math

__all__ = ["SetpointStream"]

log = logging.getLogger(__name__)

NedVelocity = tuple[float, float, float]  # (vn, ve, vd), m/s, local NED


class SetpointStream:
    """What set point a vehicle follows, and when it must go out again.

    Args:
        vehicle_id: named in the log line when the stream stops.
        control_rate_hz: keep-alive rate, Hz.
        keepalive_s: how long the last set point is re-sent after the caller's last one, s.
        expire_s: after this long without a new set point the stream sends zero velocity, s
            (default: three control periods, at least 0.3 s).
    """

    def __init__(self, vehicle_id: str, control_rate_hz: float, keepalive_s: float,
                 expire_s: float | None = None) -> None:
        self.vehicle_id = vehicle_id
        self.keepalive_s = keepalive_s
        self.expire_s = max(0.3, 3.0 / control_rate_hz) if expire_s is None else expire_s
        self.expired = 0  # set points that expired into zero
        self._resend_after_s = 0.8 / control_rate_hz
        self.setpoint: NedVelocity | None = None
        self._user_s = -math.inf
        self._sent_s = -math.inf
        self._forced = 0
        self.sent = 0

    def follow(self, setpoint: NedVelocity, now: float) -> None:
        """The caller's new set point (to be sent now)."""
        self.setpoint = setpoint
        self._user_s = now

    def begin_zero(self) -> None:
        """Stream zero velocity until :meth:`end_zero` (zero, not the caller's last set point:
        entering OFFBOARD must not replay a stale one)."""
        self.setpoint = (0.0, 0.0, 0.0)
        self._forced += 1

    def end_zero(self, now: float) -> None:
        self._forced -= 1
        self._user_s = now

    def stop(self) -> None:
        self.setpoint = None

    def keepalive_due(self, now: float) -> bool:
        """Whether the keep-alive must re-send the set point now; ends the stream once the
        keep-alive window has passed."""
        if self.setpoint is None:
            return False
        if self._forced:
            self._user_s = now
        elif now - self._user_s > self.keepalive_s:
            log.info(
                "%s: no new set point for %.2f s, stopping the stream",
                self.vehicle_id,
                now - self._user_s,
            )
            self.setpoint = None
            return False
        elif now - self._user_s > self.expire_s and self.setpoint != (0.0, 0.0, 0.0):
            self.setpoint = (0.0, 0.0, 0.0)
            self.expired += 1
            return True
        return now - self._sent_s >= self._resend_after_s

    def note_sent(self, at: float) -> None:
        """A set point packed at ``at`` went out."""
        self._sent_s = at
        self.sent += 1
