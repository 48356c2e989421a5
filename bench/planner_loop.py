"""The live planner's whole control step at large N, in CPU ms per step (``bench_planner --loop``).

What ``gcs start --planner-only`` does every control period once the swarm flies its goals:
:meth:`~gcs.flight.supervisor.Supervisor.fly_goals` with the live defaults (a
:class:`~gcs.flight.sensing.HandleFeed` over the handles, the batch Kalman estimator, the
:class:`~gcs.flight.sensing.BeliefObserver`, the mission's safety filter, allocation off the
loop above ``control.offloop_allocation_above``, the status published every step as the bus
sends it: :meth:`~gcs.bus.schema.SwarmStatus.from_status` and its JSON encoding), with the step
log written to a temporary file.

The vehicles are stand-ins for the bus's handles: each step every vehicle has a fresh telemetry
snapshot (stamp and arrival time of the step, position, velocity), and its set point moves it
(a bare integrator, saturated at ``v_max``). Building those snapshots and moving the vehicles is
the links' work, not the planner's: it is timed apart (main-thread CPU) and left out. What is
reported is the process CPU per step (``time.process_time``, so the allocation's worker thread
counts) without it, mean and median over the steps after the first five (warm-up), and the
share of one core at the mission's rate.

The mission is ``missions/tools/make_swarm.py``'s (the one ``missions/swarm1000.yaml`` is made
of) with N vehicles, started at its formation altitude. The "min sep" column is the tracker's
minimum over the steps flown: a check that both trees flew the same thing, not a safety figure
(bare integrators, a few seconds of flight from a grid).

``--baseline REV`` runs the same loop on git revision REV's tree (``git archive REV``, extracted
to a temporary folder, this bench copied in), in a subprocess, before the current tree's.
"""

from __future__ import annotations

import asyncio
import cProfile
import gc
import itertools
import json
import os
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

from links.base import LandedState, VehicleHandle, VehicleTelemetry

REPO = Path(__file__).resolve().parents[1]
WARMUP_STEPS = 5


class _Stop(Exception):
    pass


class _World:
    """N point vehicles following their set points; telemetry for every one each step."""

    def __init__(self, ids: list[str], starts: np.ndarray, v_max: float, loss_s: float) -> None:
        self.ids = ids
        self.q = np.array(starts, dtype=float)
        self.v = np.zeros_like(self.q)
        self.setpoint = np.zeros_like(self.q)
        self.v_max = v_max
        self.loss_s = loss_s
        self.t = 0.0
        self.handles = {vid: _Vehicle(self, k, vid) for k, vid in enumerate(ids)}
        self.tel: list[VehicleTelemetry | None] = [None] * len(ids)
        self._publish()

    def advance(self, t: float) -> None:
        dt = t - self.t
        u = np.nan_to_num(self.setpoint)  # a non-finite set point is not flown
        speed = np.linalg.norm(u, axis=1, keepdims=True)
        u = np.where(speed > self.v_max, u * (self.v_max / np.maximum(speed, 1e-12)), u)
        self.v = u.copy()
        self.q = self.q + dt * u
        self.t = t
        self._publish()

    def _publish(self) -> None:
        t = self.t
        for k, vid in enumerate(self.ids):
            self.tel[k] = VehicleTelemetry(vid, t, t, self.q[k].copy(), self.v[k].copy(),
                                           armed=True, mode="OFFBOARD",
                                           landed=LandedState.IN_AIR, autopilot="px4")


class _Vehicle(VehicleHandle):
    """A bus handle's cost profile: telemetry is a stored snapshot, connected() an age check."""

    def __init__(self, world: _World, k: int, vid: str) -> None:
        self.world, self.k, self.vehicle_id = world, k, vid

    def telemetry(self) -> VehicleTelemetry | None:
        return self.world.tel[self.k]

    def connected(self) -> bool:
        t = self.world.tel[self.k]
        return t is not None and self.world.t - t.received_s <= self.world.loss_s

    def set_velocity(self, velocity_enu: np.ndarray) -> None:
        self.world.setpoint[self.k] = velocity_enu  # the bus handle's buffering: not timed here

    async def arm(self) -> None: ...
    async def disarm(self) -> None: ...
    async def takeoff(self, altitude_m: float) -> None: ...
    async def start_velocity_control(self) -> None: ...
    async def hold(self) -> None: ...
    async def land(self) -> None: ...
    async def emergency_stop(self) -> None: ...


class _Clock:
    """The supervisor's clock: waiting moves the world (timed apart) and counts the steps."""

    def __init__(self, world: _World, steps: int) -> None:
        self.world = world
        self.control: Any = None  # the supervisor's ControlStep, once there is one
        self.steps = steps
        self.marks: list[tuple[float, float]] = []  # (process CPU, world CPU so far) per step
        self.world_cpu = 0.0

    def now(self) -> float:
        return self.world.t

    async def sleep_until(self, t: float) -> None:
        self.marks.append((time.process_time(), self.world_cpu))
        if len(self.marks) > self.steps:
            raise _Stop
        c0 = time.thread_time()
        if t > self.world.t:
            self.world.advance(t)
        self.world_cpu += time.thread_time() - c0
        # Live, a control period of wall time passes here, in which the allocation solved off
        # the loop (one at a time, resubmitted every step) lands: wait for it likewise.
        job = None if self.control is None else self.control._alloc_job
        if job is not None and not job.done():
            await asyncio.wait([job], timeout=1.0)


def measure(n: int, steps: int, profile: str | None = None,
            settle: bool = False) -> dict[str, Any]:
    """CPU ms per control step of the live planner flying N vehicles (see the module doc).
    ``settle``: freeze the start-up heap before the flight, as ``gcs start`` does once its
    vehicles are connected (:func:`gcs.bus.tuning.settle_heap`). ``gc2_pauses_ms`` in the
    result: every full (generation 2) garbage collection during the flight, ms."""
    sys.path.insert(0, str(REPO / "missions" / "tools"))
    from make_swarm import swarm_mission

    from gcs.bus.schema import SwarmStatus, encode
    from gcs.bus.tuning import settle_heap
    from gcs.flight.steplog import StepLogWriter, mission_header
    from gcs.flight.supervisor import FlightRules, Supervisor
    from gcs.mission.loading import load_mission

    groups = next(g for g in range(1, 64) if n % g == 0 and n // g <= 254)
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "swarm.yaml"
        path.write_text(swarm_mission(n, groups, name=f"swarm{n}"), encoding="utf-8")
        mission = load_mission(path)
        starts = np.array(mission.start_positions(), dtype=float)
        starts[:, 2] = mission.formation.altitude
        ids = [v.id for v in mission.vehicle_list()]
        world = _World(ids, starts, mission.planner_config().gains.v_max,
                       mission.timeouts.vehicle_lost_s)
        clock = _Clock(world, steps + WARMUP_STEPS)
        writer = StepLogWriter(Path(tmp) / "steps.jsonl", mission_header(mission))
        sent = [0]

        def on_status(st: Any) -> None:
            sent[0] += len(encode(SwarmStatus.from_status(st, time.time())))

        sup = Supervisor(mission, world.handles, clock, log_writer=writer, on_status=on_status,
                         rules=FlightRules(judge_final_states=True))
        clock.control = sup.control

        async def fly() -> None:
            try:
                await sup.fly_goals()
            except _Stop:
                pass
            finally:
                sup.control.cancel()

        if settle:
            settle_heap()
        pauses: list[float] = []
        started: list[float] = []

        def on_gc(phase: str, info: dict[str, Any]) -> None:
            if info["generation"] == 2:
                if phase == "start":
                    started[:] = [time.perf_counter()]
                elif started:
                    pauses.append((time.perf_counter() - started[0]) * 1e3)

        prof = cProfile.Profile() if profile else None
        if prof:
            prof.enable()
        gc.callbacks.append(on_gc)
        try:
            asyncio.run(fly())
        finally:
            gc.callbacks.remove(on_gc)
        if prof:
            prof.disable()
            prof.dump_stats(profile)
        writer.close()
        log_bytes = (Path(tmp) / "steps.jsonl").stat().st_size
    marks = clock.marks[WARMUP_STEPS:]
    per = [((c1 - c0) - (w1 - w0)) * 1e3
           for (c0, w0), (c1, w1) in itertools.pairwise(marks)]
    rate = mission.control.rate_hz
    mean = statistics.fmean(per)
    return {"n": n, "steps": len(per), "mean_ms": mean, "median_ms": statistics.median(per),
            "p90_ms": float(np.percentile(per, 90)), "core_pct": mean * rate / 10.0,
            "rate_hz": rate, "log_kb_per_step": log_bytes / 1e3 / max(1, len(clock.marks)),
            "status_kb_per_step": sent[0] / 1e3 / max(1, len(clock.marks)),
            "min_separation_m": sup.tracker.min_separation, "gc2_pauses_ms": pauses}


def _baseline(rev: str, sizes: list[int], steps: int,
              files: list[str] | None = None) -> list[dict[str, Any]]:
    """:func:`measure` on git revision ``rev``'s tree, in a subprocess; with ``files``, on the
    working tree with only those files (repository paths) as they are at ``rev``."""
    with tempfile.TemporaryDirectory() as tmp:
        if files:
            shutil.copytree(REPO, tmp, dirs_exist_ok=True, ignore=shutil.ignore_patterns(
                ".git", ".venv", "__pycache__", "*.egg-info", "node_modules"))
            for f in files:
                old = subprocess.run(["git", "-C", str(REPO), "show", f"{rev}:{f}"],
                                     capture_output=True)
                if old.returncode == 0:
                    (Path(tmp) / f).write_bytes(old.stdout)
                else:  # new since rev
                    (Path(tmp) / f).unlink(missing_ok=True)
        else:
            archive = subprocess.run(["git", "-C", str(REPO), "archive", rev], check=True,
                                     capture_output=True).stdout
            subprocess.run(["tar", "-x", "-C", tmp], input=archive, check=True)
        shutil.copy(Path(__file__), Path(tmp) / "bench" / "planner_loop.py")
        code = ("import json, sys; from bench.planner_loop import measure; "
                f"print(json.dumps([measure(n, {steps}) for n in {sizes!r}]))")
        env = {**os.environ, "PYTHONPATH": tmp}
        out = subprocess.run([sys.executable, "-c", code], cwd=tmp, env=env, check=True,
                             capture_output=True, text=True).stdout
    return json.loads(out.strip().splitlines()[-1])


def _line(label: str, r: dict[str, Any]) -> str:
    return (f"{label:>9} {r['n']:5d} {r['mean_ms']:9.2f} {r['median_ms']:9.2f} "
            f"{r['p90_ms']:8.2f} {r['core_pct']:8.1f}% {r['log_kb_per_step']:8.1f} "
            f"{r['status_kb_per_step']:8.1f}  {r['min_separation_m']:.4f}")


def main_loop(sizes: list[int], steps: int, baseline: str | None,
              profile: str | None = None, files: list[str] | None = None) -> None:
    print(f"{'tree':>9} {'N':>5} {'mean ms':>9} {'median':>9} {'p90':>8} {'core@rate':>9} "
          f"{'log kB':>8} {'stat kB':>8}  min sep m   (CPU per control step)", flush=True)
    base = _baseline(baseline, sizes, steps, files) if baseline else []
    label = f"{baseline}*" if files else (baseline or "")
    for r in base:
        print(_line(label, r), flush=True)
    now = [measure(n, steps, profile if n == max(sizes) else None) for n in sizes]
    for r in now:
        print(_line("current", r), flush=True)
    for b, r in zip(base, now, strict=False):
        print(f"N = {r['n']}: {b['mean_ms']:.2f} -> {r['mean_ms']:.2f} ms per step "
              f"({b['mean_ms'] / r['mean_ms']:.1f}x)", flush=True)
