"""What a telemetry link does to true positions: noise, dropouts, latency, outliers, duplicates.

Pure and seeded: :class:`FaultInjector` turns the true positions of N vehicles at one sample time
into the deliveries a link would make (each later than its stamp), drawing from the
``numpy.random.Generator`` it was given; :class:`DeliveryQueue` releases deliveries whose time has
come. Nothing reads a clock. The settings, :class:`gcs.mission.TelemetryFaults`, are the
mission's ``telemetry_faults:`` section. ``gcs simulate`` and the simulated vehicles use these to
make their telemetry look like a real link's; the estimator's tests use them to make it hard.

Every call draws the same random numbers in the same order whatever the settings, so two runs
with the same seed and different fault settings see the same noise (common random numbers: a
comparison between settings is not blurred by a different draw).
"""

from __future__ import annotations

import heapq
from collections.abc import Iterable
from dataclasses import dataclass

import numpy as np

from gcs.mission import TelemetryFaults
from links.base import VehicleTelemetry

__all__ = ["Delivery", "DeliveryQueue", "FaultInjector"]


@dataclass(frozen=True)
class Delivery:
    """One sample as the link delivers it.

    Attributes:
        deliver_at_s: when it arrives, s (same clock as the stamp; >= ``stamp_s``).
        vehicle: index of the vehicle in the arrays given to :meth:`FaultInjector.apply`.
        stamp_s: the vehicle's stamp of the sample, s.
        position: (3,) measured position, m, world ENU.
        velocity: (3,) measured velocity, m/s, world ENU, or None if none was given.
        outlier: this sample was displaced (ground truth, for tests and statistics).
        duplicate: this is the second delivery of a sample.
    """

    deliver_at_s: float
    vehicle: int
    stamp_s: float
    position: np.ndarray
    velocity: np.ndarray | None = None
    outlier: bool = False
    duplicate: bool = False

    def telemetry(self, vehicle_id: str) -> VehicleTelemetry:
        """The snapshot a link would hand on (received at ``deliver_at_s``)."""
        return VehicleTelemetry(vehicle_id=vehicle_id, stamp_s=self.stamp_s,
                                received_s=self.deliver_at_s, position=self.position,
                                velocity=self.velocity)


class FaultInjector:
    """Applies :class:`TelemetryFaults` to samples, drawing from ``rng``."""

    def __init__(self, faults: TelemetryFaults, rng: np.random.Generator) -> None:
        self.faults = faults
        self.rng = rng

    def apply(self, stamp_s: float, true_positions: np.ndarray,
              true_velocities: np.ndarray | None = None) -> list[Delivery]:
        """Deliveries of the samples of N vehicles stamped ``stamp_s`` (s), in delivery order.

        ``true_positions`` (N, 3) m and ``true_velocities`` (N, 3) m/s or None, world ENU.
        """
        f, rng = self.faults, self.rng
        pos = np.asarray(true_positions, dtype=float).reshape(-1, 3)
        n = pos.shape[0]
        vel = None if true_velocities is None else np.asarray(true_velocities, float).reshape(n, 3)
        # Fixed draw order and sizes whatever the settings (see the module docstring).
        noise = rng.standard_normal((n, 3))
        vnoise = rng.standard_normal((n, 3))
        drop = rng.random(n) < f.dropout_probability
        outlier = rng.random(n) < f.outlier_probability
        direction = rng.standard_normal((n, 3))
        jitter = rng.random(n)
        dup = rng.random(n) < f.duplicate_probability
        dup_jitter = rng.random(n)

        norms = np.linalg.norm(direction, axis=1, keepdims=True)
        direction = direction / np.where(norms > 0, norms, 1.0)
        measured = pos + f.position_sigma_m * noise
        measured = measured + np.where(outlier[:, None], f.outlier_magnitude_m * direction, 0.0)
        vmeasured = None if vel is None else vel + f.velocity_sigma_mps * vnoise
        at = stamp_s + f.latency_s + f.latency_jitter_s * jitter
        at_dup = stamp_s + f.latency_s + f.latency_jitter_s * dup_jitter
        out: list[Delivery] = []
        for i in np.flatnonzero(~drop):
            v = None if vmeasured is None else vmeasured[i].copy()
            sample = Delivery(float(at[i]), int(i), float(stamp_s), measured[i].copy(), v,
                              bool(outlier[i]))
            out.append(sample)
            if dup[i]:
                out.append(Delivery(float(at_dup[i]), int(i), float(stamp_s), sample.position,
                                    v, bool(outlier[i]), duplicate=True))
        out.sort(key=lambda d: d.deliver_at_s)
        return out


class DeliveryQueue:
    """Deliveries waiting for their time (a heap; ties leave in the order they were pushed)."""

    def __init__(self) -> None:
        self._heap: list[tuple[float, int, Delivery]] = []
        self._seq = 0

    def __len__(self) -> int:
        return len(self._heap)

    def push(self, deliveries: Iterable[Delivery]) -> None:
        for d in deliveries:
            heapq.heappush(self._heap, (d.deliver_at_s, self._seq, d))
            self._seq += 1

    def next_due_s(self) -> float | None:
        """When the next delivery arrives, s (None if the queue is empty)."""
        return self._heap[0][0] if self._heap else None

    def pop_due(self, now_s: float) -> list[Delivery]:
        """Every delivery with ``deliver_at_s <= now_s``, in delivery order."""
        out = []
        while self._heap and self._heap[0][0] <= now_s:
            out.append(heapq.heappop(self._heap)[2])
        return out
