"""The flight envelope a link enforces whatever it is told (pure, numpy).

The planner keeps the swarm inside the mission's room with margins (the safety filter). This is
the last line below it, at the link, so that nothing outside the envelope reaches a motor even
when the planner is wrong, stale or not ours (a rogue publisher on the bus):

- **speed**: a set point's norm is cut to ``v_max`` (m/s);
- **room**: a set point's component towards a face of the room shrinks as the vehicle nears the
  face, ``u_out <= d / horizon_s`` with ``d`` the distance to the face less ``margin_m``: a
  first-order vehicle following it approaches the face and never crosses it. Motion away from a
  face, or along it, is never touched, and a vehicle already beyond the shrunk face is not pushed
  back (it may be on the floor before take-off), only kept from going further;
- **geofence**: an airborne vehicle found more than ``fence_m`` outside the room is held and
  landed by the link;
- **plausibility** (:class:`Plausibility`): a position more than ``plausible_m`` outside the room,
  or a jump from the last accepted one beyond what the vehicle can fly in the elapsed time
  (``max_speed_mps`` plus ``jump_slack_m``), is rejected as implausible. This is the one physical
  rule of the service: the estimator's gate downstream is statistical (innovation against the
  track), not physical.

Frames: world ENU, metres, as :class:`links.base.VehicleTelemetry`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

__all__ = ["Envelope", "Plausibility", "Verdict"]


@dataclass(frozen=True)
class Envelope:
    """What the link lets through. ``lo``/``hi``: the room's corners (m, ENU), or None for a
    link that knows only the speed limit.

    Args:
        v_max: largest set-point speed, m/s.
        lo, hi: (3,) the room's lowest and highest corners, m.
        margin_m: set points keep this far inside the room, m.
        horizon_s: the room rule's time constant, s.
        fence_m: a vehicle this far outside the room is held and landed, m.
        plausible_m: a position this far outside the room is not believed, m.
        max_speed_mps: fastest a vehicle can really fly (not the set-point limit), m/s.
        jump_slack_m: position noise allowed on top of ``max_speed_mps`` times the elapsed
            time, m.
        reacquire_s: how long consistent jumped positions must persist before they are believed
            (a re-localised position source), s.
    """

    v_max: float
    lo: tuple[float, float, float] | None = None
    hi: tuple[float, float, float] | None = None
    margin_m: float = 0.05
    horizon_s: float = 1.0
    fence_m: float = 0.3
    plausible_m: float = 2.0
    max_speed_mps: float = 5.0
    jump_slack_m: float = 0.5
    reacquire_s: float = 1.0

    def __post_init__(self) -> None:
        values = [
            self.v_max,
            self.margin_m,
            self.horizon_s,
            self.fence_m,
            self.plausible_m,
            self.max_speed_mps,
            self.jump_slack_m,
            self.reacquire_s,
        ]
        if not all(math.isfinite(x) and x >= 0.0 for x in values) or self.v_max <= 0.0:
            raise ValueError(f"envelope: limits must be finite and >= 0 (v_max > 0): {self}")
        if self.horizon_s <= 0.0:
            raise ValueError("envelope: horizon_s must be > 0")
        if (self.lo is None) != (self.hi is None):
            raise ValueError("envelope: give both corners of the room or neither")
        if self.lo is not None and self.hi is not None:
            lo, hi = np.asarray(self.lo, float), np.asarray(self.hi, float)
            if lo.shape != (3,) or hi.shape != (3,) or not np.all(np.isfinite(lo + hi)):
                raise ValueError("envelope: the room's corners must be 3 finite numbers each")
            if np.any(hi - lo <= 2 * self.margin_m):
                raise ValueError("envelope: the room is smaller than twice the margin")

    @property
    def has_room(self) -> bool:
        return self.lo is not None

    def describe(self) -> str:
        room = "no room limits"
        if self.lo is not None and self.hi is not None:
            room = "room " + " x ".join(
                f"[{a:g}, {b:g}]" for a, b in zip(self.lo, self.hi, strict=True)
            )
        return f"speed <= {self.v_max:g} m/s, {room}"

    def clip_velocity(self, velocity: np.ndarray, position: np.ndarray | None) -> np.ndarray:
        """The set point the link sends instead of ``velocity`` ((3,) m/s ENU) for a vehicle at
        ``position`` ((3,) m ENU, or None when unknown: speed limit only)."""
        # Plain floats, as in outside_by: this runs on every set point of every vehicle.
        if type(velocity) is not np.ndarray or velocity.shape != (3,):
            velocity = np.asarray(velocity, dtype=float).reshape(3)
        u = list(_xyz(velocity))
        if not (math.isfinite(u[0]) and math.isfinite(u[1]) and math.isfinite(u[2])):
            return np.zeros(3)
        if self.lo is not None and self.hi is not None and position is not None:
            p = _xyz(position)
            if math.isfinite(p[0]) and math.isfinite(p[1]) and math.isfinite(p[2]):
                m, h = self.margin_m, self.horizon_s
                for k in range(3):
                    up = (self.hi[k] - m - p[k]) / h
                    down = (self.lo[k] + m - p[k]) / h
                    u[k] = max(min(u[k], max(up, 0.0)), min(down, 0.0))
        speed = math.hypot(*u)
        if speed > self.v_max:
            f = self.v_max / speed
            u = [c * f for c in u]
        return np.array(u)

    def outside_by(self, position: np.ndarray) -> float:
        """How far ``position`` is outside the room, m (0 inside, inf without a room check
        possible: non-finite input)."""
        # Plain floats: this runs on every telemetry sample of every vehicle (the link's receive
        # path), where numpy's per-call overhead on 3-vectors costs ten times the arithmetic.
        x, y, z = _xyz(position)
        if not (math.isfinite(x) and math.isfinite(y) and math.isfinite(z)):
            return math.inf
        lo, hi = self.lo, self.hi
        if lo is None or hi is None:
            return 0.0
        return math.hypot(max(lo[0] - x, x - hi[0], 0.0), max(lo[1] - y, y - hi[1], 0.0),
                          max(lo[2] - z, z - hi[2], 0.0))

    def beyond_fence(self, position: np.ndarray) -> bool:
        return self.outside_by(position) > self.fence_m


@dataclass(frozen=True)
class Verdict:
    """One position sample judged: ``ok``, else ``reason`` says why it was rejected."""

    ok: bool
    reason: str = ""


@dataclass
class Plausibility:
    """The physical plausibility rule for one vehicle's position stream (see the module doc).

    ``judge(position, t)``: ``t`` is the sample's time on one monotonic clock (s).
    """

    envelope: Envelope
    _last: tuple[float, float, float] | None = None
    _last_t: float = -math.inf
    _candidate: tuple[float, float, float] | None = None
    _candidate_since: float = math.inf
    _candidate_t: float = -math.inf
    rejected: dict[str, int] = field(default_factory=dict)

    def judge(self, position: np.ndarray, t: float) -> Verdict:
        e = self.envelope
        p = _xyz(position)
        out = e.outside_by(p)
        if out > e.plausible_m:
            what = "not finite" if math.isinf(out) else f"{out:.3g} m outside the room"
            return self._reject("outside", f"position {_fmt(p)} is {what}")
        if self._last is None:
            return self._accept(p, t)
        dt = max(t - self._last_t, 0.0)
        reach = e.max_speed_mps * dt + e.jump_slack_m
        jump = math.dist(p, self._last)
        if jump <= reach:
            self._candidate = None
            return self._accept(p, t)
        # A genuine re-localisation (a position source that jumped) persists and is consistent
        # with itself; a glitch or a forged sample does not.
        if self._candidate is not None and (
            math.dist(p, self._candidate)
            <= e.max_speed_mps * max(t - self._candidate_t, 0.0) + e.jump_slack_m
        ):
            self._candidate, self._candidate_t = p, t
            if t - self._candidate_since >= e.reacquire_s:
                self._candidate = None
                return self._accept(p, t)
        else:
            self._candidate, self._candidate_since, self._candidate_t = p, t, t
        return self._reject(
            "jump", f"position jumped {jump:.3g} m in {dt:.3g} s (at most {reach:.3g} m possible)"
        )

    def _accept(self, p: tuple[float, float, float], t: float) -> Verdict:
        self._last, self._last_t = p, t
        return _BELIEVED

    def _reject(self, kind: str, reason: str) -> Verdict:
        self.rejected[kind] = self.rejected.get(kind, 0) + 1
        return Verdict(False, reason)


_BELIEVED = Verdict(True)


def _xyz(position: np.ndarray | tuple[float, float, float]) -> tuple[float, float, float]:
    x, y, z = position.tolist() if isinstance(position, np.ndarray) else position
    return (float(x), float(y), float(z))


def _fmt(p: tuple[float, float, float]) -> str:
    return "(" + ", ".join(f"{x:.4g}" for x in p) + ")"
