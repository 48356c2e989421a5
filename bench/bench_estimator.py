"""Estimator cost (filterpy reference vs numpy batch) and accuracy (filtered vs raw telemetry).

    .venv/bin/python -m bench.bench_estimator            # cost tables (about a minute)
    .venv/bin/python -m bench.bench_estimator --rms      # and the accuracy table (~1 more min)

Cost, measured in one run so the ratios compare like with like on a shared machine (CPU time of
this process, best of ``--repeat``):
1. one sample update, in steady state: filterpy ``VehicleTrack.update``; ``BatchTracks.update``
   called with one sample; and with N samples per call (per sample = call / N);
2. a whole swarm with 50 Hz telemetry and a 20 Hz planner: per telemetry message
   ``SwarmEstimator.ingest(VehicleTelemetry)``, one ``flush`` per telemetry tick, an
   ``estimate`` per planner step; reported as a share of one core (CPU s per simulated s), plus
   the filter maths alone (``BatchTracks.update`` on ready arrays) for the batch backend.

Accuracy (``--rms``): Eq. (8) vehicles flying curves at up to 0.5 m/s (and, second scenario,
abrupt 0.5 m/s velocity steps), telemetry at 50 Hz through ``TelemetryFaults``, planner at 20 Hz;
RMS distance between what the planner is given for its step time and the truth, for the filter
(CV, and the CA variant on the filterpy reference) and for the raw newest delivered sample.
The scenario is the one of tests/estimation/test_estimator_scenario.py, longer and over three seeds.
"""

from __future__ import annotations

import argparse
import time
from collections.abc import Callable
from dataclasses import replace

import numpy as np

from gcs.app.faults import DeliveryQueue, FaultInjector
from gcs.estimation import (
    BatchTracks,
    EstimatorSettings,
    Rejection,
    SwarmEstimator,
    VehicleTrack,
)
from gcs.mission import TelemetryFaults
from links.base import VehicleTelemetry
from sim.vehicle_model import VehicleModel
from tests.support.flights import curving_commands

TELEMETRY_HZ, PLANNER_HZ = 50, 20
LOCAL = EstimatorSettings(stamp_clock="local")


def cpu(fn: Callable[[], None], repeat: int) -> float:
    """Best CPU time of ``repeat`` runs of ``fn``, s."""
    best = float("inf")
    for _ in range(repeat):
        t0 = time.process_time()
        fn()
        best = min(best, time.process_time() - t0)
    return best


def noisy_samples(n: int, ticks: int, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """(ticks,) stamps and (ticks, n, 3) positions of n vehicles on circles, 1 cm noise."""
    rng = np.random.default_rng(seed)
    t = np.arange(ticks) / TELEMETRY_HZ
    phase = rng.uniform(0, 2 * np.pi, n)
    ang = 0.5 * t[:, None] + phase[None]
    pos = np.stack([np.cos(ang), np.sin(ang), np.ones_like(ang)], axis=2)
    return t, pos + rng.normal(0, 0.01, pos.shape)


# ---------------------------------------------------------------- 1. one update


def per_update(n: int, repeat: int) -> dict[str, float]:
    """µs per sample update for each way of doing it (steady state: each repeat carries on
    with the next samples of the same warmed-up tracks)."""
    ticks, warmup = 60, 10
    t, pos = noisy_samples(n, warmup + ticks * repeat)
    out = {}

    track = VehicleTrack(LOCAL)
    for k in range(warmup):
        track.update(t[k], pos[k, 0], received_s=t[k] + 0.06)
    cursor = iter(range(warmup, len(t)))

    def filterpy_one() -> None:
        for _, k in zip(range(ticks), cursor, strict=False):
            track.update(t[k], pos[k, 0], received_s=t[k] + 0.06)

    out["filterpy VehicleTrack.update"] = cpu(filterpy_one, repeat) / ticks * 1e6

    def batch(m: int) -> float:
        b = BatchTracks(LOCAL, capacity=m)
        rows = np.array([b.add() for _ in range(m)])
        for k in range(warmup):
            b.update(rows, np.full(m, t[k]), pos[k, :m], received=np.full(m, t[k] + 0.06))
        cur = iter(range(warmup, len(t)))

        def go() -> None:
            for _, k in zip(range(ticks), cur, strict=False):
                b.update(rows, np.full(m, t[k]), pos[k, :m], received=np.full(m, t[k] + 0.06))

        return cpu(go, repeat) / (ticks * m) * 1e6

    out["batch, 1 sample per call"] = batch(1)
    out[f"batch, {n} samples per call"] = batch(n)
    return out


# ---------------------------------------------------------------- 2. whole swarm


def swarm_share(n: int, backend: str, seconds: float, repeat: int) -> float:
    """CPU s per simulated s (share of one core) of SwarmEstimator at 50 Hz for n vehicles."""
    ticks, warmup = int(seconds * TELEMETRY_HZ), 5
    t, pos = noisy_samples(n, ticks + warmup)
    ids = [f"v{i}" for i in range(n)]
    tels = [[VehicleTelemetry(ids[i], t[k], t[k] + 0.06, pos[k, i]) for i in range(n)]
            for k in range(ticks + warmup)]  # built beforehand: a link's cost, not ours
    best = float("inf")
    for _ in range(repeat):
        est = SwarmEstimator(replace(LOCAL, backend=backend))
        for k in range(warmup):
            for tel in tels[k]:
                est.ingest(tel)
            est.flush()
        t0 = time.process_time()
        next_plan = t[warmup]
        for k in range(warmup, warmup + ticks):
            for tel in tels[k]:
                est.ingest(tel)
            est.flush()
            if t[k] >= next_plan:  # 20 Hz planner step
                est.estimate(ids, t[k] + 0.07)
                next_plan += 1.0 / PLANNER_HZ
        best = min(best, time.process_time() - t0)
    return best / seconds


def math_share(n: int, seconds: float, repeat: int) -> float:
    """Share of one core of BatchTracks.update alone (arrays ready), n vehicles at 50 Hz."""
    ticks = int(seconds * TELEMETRY_HZ)
    t, pos = noisy_samples(n, ticks + 1)
    rows_all = np.arange(n)

    def go() -> None:
        b = BatchTracks(LOCAL, capacity=n)
        for _ in range(n):
            b.add()
        for k in range(ticks + 1):
            b.update(rows_all, np.full(n, t[k]), pos[k], received=np.full(n, t[k] + 0.06))

    return cpu(go, repeat) / seconds


# ---------------------------------------------------------------- 3. accuracy

DT = 0.01


def step_commands(n: int, steps: int, rng: np.random.Generator, vmax: float = 0.5
                  ) -> np.ndarray:
    """Abrupt set-point changes (a goal switch): a new random 0.5 m/s direction every 1-3 s."""
    out, cur, change = np.zeros((steps, n, 3)), np.zeros((n, 3)), np.zeros(n)
    for k in range(steps):
        due = k * DT >= change
        if due.any():
            d = rng.standard_normal((due.sum(), 3)) * [1.0, 1.0, 0.3]
            cur[due] = vmax * d / np.linalg.norm(d, axis=1, keepdims=True)
            change[due] = k * DT + rng.uniform(1, 3, due.sum())
        out[k] = cur
    return out


def fly(settings: EstimatorSettings, faults: TelemetryFaults, commands: Callable,
        horizon_s: float, n: int = 4, seconds: float = 30.0, seed: int = 1
        ) -> tuple[float, float, int, int]:
    """RMS error (m) at the planner's steps of (filtered, raw) against the truth at step time +
    ``horizon_s`` (the raw sample is what a planner without filter would use for it); OUTLIER
    rejections; outlier deliveries injected (more rejections than that: real motion gated)."""
    rng = np.random.default_rng(seed)
    model = VehicleModel(DT, floor_z=None)
    steps = int(seconds / DT)
    cmd = commands(n, steps, rng)
    state = model.initial(np.column_stack([rng.uniform(-2, 2, (n, 2)), np.ones(n)]))
    truth = np.empty((steps, n, 3))
    for k in range(steps):
        truth[k] = state.position
        state = model.step(state, cmd[k])
    inj, queue = FaultInjector(faults, np.random.default_rng(seed + 1)), DeliveryQueue()
    ids = [f"cf{i}" for i in range(n)]
    est, raw = SwarmEstimator(settings), SwarmEstimator(replace(settings, enabled=False))
    ahead = round(horizon_s / DT)
    err_f, err_r = [], []
    injected = 0
    for k in range(steps - ahead):
        tk = k * DT
        if k % 2 == 0:
            queue.push(inj.apply(tk, truth[k]))
        if k % 5 == 0:
            for d in queue.pop_due(tk):
                injected += d.outlier
                tel = d.telemetry(ids[d.vehicle])
                est.ingest(tel)
                raw.ingest(tel)
            if tk >= 1.0:
                pf, _ = est.estimate(ids, tk, horizon_s=horizon_s)
                pr, _ = raw.estimate(ids, tk)
                err_f.append(np.linalg.norm(pf - truth[k + ahead], axis=1))
                err_r.append(np.linalg.norm(pr - truth[k + ahead], axis=1))
    gated = sum(t.rejected[Rejection.OUTLIER] for t in est.tracks.values())
    return (float(np.sqrt(np.mean(np.square(err_f)))),
            float(np.sqrt(np.mean(np.square(err_r)))), gated, injected)


def rms_table() -> None:
    full = TelemetryFaults(position_sigma_m=0.01, dropout_probability=0.1, latency_s=0.06,
                           latency_jitter_s=0.01, outlier_probability=0.01,
                           outlier_magnitude_m=0.5, duplicate_probability=0.02)
    links = {
        "full (test)": full,
        "noise only": TelemetryFaults(position_sigma_m=0.01),
        "noise+latency": TelemetryFaults(position_sigma_m=0.01, latency_s=0.06,
                                         latency_jitter_s=0.01),
        "full, 5% outl": full.model_copy(update={"outlier_probability": 0.05}),
    }
    cv = LOCAL
    ca = replace(LOCAL, model="ca", backend="filterpy", accel_spectral_density=1.0)
    rows = [
        ("curves", "full (test)", "cv q=0.1", cv, 0.0),
        ("curves", "full (test)", "cv q=0.1", cv, LOCAL.dead_time_s),
        ("curves", "full (test)", "ca q=1", ca, 0.0),
        ("curves", "full (test)", "cv q=0.01", replace(cv, accel_spectral_density=0.01), 0.0),
        ("curves", "noise only", "cv q=0.1", cv, 0.0),
        ("curves", "noise+latency", "cv q=0.1", cv, 0.0),
        ("curves", "full, 5% outl", "cv q=0.1", cv, 0.0),
        ("steps", "full (test)", "cv q=0.1", cv, 0.0),
        ("steps", "full (test)", "ca q=1", ca, 0.0),
        ("steps", "full (test)", "cv q=0.03", replace(cv, accel_spectral_density=0.03), 0.0),
        ("steps", "full (test)", "cv q=0.01", replace(cv, accel_spectral_density=0.01), 0.0),
    ]
    cmds = {"curves": lambda n, steps, rng: curving_commands(n, steps, rng, DT),
            "steps": step_commands}
    print("\nRMS position error at the planner's step times, 4 vehicles, 30 s, seeds 1-3 (cm)")
    print(f"{'flight':<7} {'link':<14} {'filter':<10} {'horizon':>8} {'filtered':>9} "
          f"{'raw':>7} {'raw/filt':>9} {'gated/injected outliers':>24}")
    for flight, link, name, s, h in rows:
        res = [fly(s, links[link], cmds[flight], h, seed=seed) for seed in (1, 2, 3)]
        f = float(np.sqrt(np.mean([r[0] ** 2 for r in res])))
        r = float(np.sqrt(np.mean([r[1] ** 2 for r in res])))
        gated, injected = sum(x[2] for x in res), sum(x[3] for x in res)
        print(f"{flight:<7} {link:<14} {name:<10} {h * 1000:>6.0f}ms {f * 100:>9.2f} "
              f"{r * 100:>7.2f} {r / f:>9.1f} {gated:>15} / {injected}")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", default="50,1000")
    ap.add_argument("--seconds", type=float, default=2.0, help="simulated s per batch run")
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--rms", action="store_true", help="also print the accuracy table")
    args = ap.parse_args()
    sizes = [int(s) for s in args.sizes.split(",")]

    print(f"Per sample update, µs (CPU time, best of {args.repeat})")
    costs = per_update(max(sizes), args.repeat)
    ref = costs["filterpy VehicleTrack.update"]
    print(f"{'':<34} {'µs/sample':>10} {'vs filterpy':>12}")
    for name, us in costs.items():
        print(f"{name:<34} {us:>10.2f} {ref / us:>11.1f}x")

    print(f"\nWhole swarm, {TELEMETRY_HZ} Hz telemetry, {PLANNER_HZ} Hz planner: "
          "share of one core (CPU s per simulated s)")
    print(f"{'N':>5} {'filterpy':>10} {'batch':>10} {'batch maths':>12} {'filterpy/batch':>15}")
    for n in sizes:
        # filterpy at N = 1000 costs more than a core: simulate less so the bench stays short
        fp_seconds = args.seconds if n <= 100 else min(args.seconds, 0.2)
        fp = swarm_share(n, "filterpy", fp_seconds, args.repeat)
        bt = swarm_share(n, "batch", args.seconds, args.repeat)
        bm = math_share(n, args.seconds, args.repeat)
        print(f"{n:>5} {fp * 100:>9.1f}% {bt * 100:>9.1f}% {bm * 100:>11.1f}% {fp / bt:>14.1f}x")
    if args.rms:
        rms_table()


if __name__ == "__main__":
    main()
