"""Planner step cost (allocation + forces, Algorithm 1) against the paper's per-step ILP.

    .venv/bin/python -m bench.bench_planner            # N = 7 ... 1000, ILP up to N = 200
    .venv/bin/python -m bench.bench_planner --ilp-max 500 --steps 200
    .venv/bin/python -m bench.bench_planner --sizes 500,1000 --offloop   # gcs start above N=200
    .venv/bin/python -m bench.bench_planner --loop --sizes 250,1000 --baseline HEAD

With ``--loop`` the whole control step of ``gcs start --planner-only`` is measured instead (see
:mod:`bench.planner_loop`): telemetry in, estimator, losses, plan, safety filter, observer, step
log and the status publication, in CPU ms per step; ``--baseline REV`` measures the same loop
on the tree of git revision REV (extracted with ``git archive`` to a temporary folder) in the
same run; ``--files A,B`` instead takes the working tree with only files A and B at REV (one
change measured alone while others edit the rest of the tree).

For each N, a swarm flies an arrow towards a goal that jumps 90 degrees every 40 steps (so the
allocation really changes); the planner is stepped on the positions of a simple integrator of its
own commands. Two planners see the same positions in the same run:
- "lap": ours (linear assignment with hysteresis; bounded neighbourhoods above 64 vehicles);
- "ilp": the paper's step: Eq. (3) solved as an ILP by HiGHS, all pairs in the formation term.
Reported: median and p90 step time in ms, the median over the first 40 steps alone (steady
flight, before any turn), and the ILP/LAP ratio of medians. With ``--offloop`` the allocation
runs in a worker thread as ``gcs start`` does above ``control.offloop_allocation_above``
vehicles (the loop steps every 20 ms and adopts each allocation when it lands); reported then:
the loop's step times and the allocation latency (solve started -> adopted), median and max.
"""

from __future__ import annotations

import argparse
import statistics
import time

import numpy as np

from gcs.formation.controller import Gains
from gcs.formation.planner import Planner, PlannerConfig
from gcs.formation.shapes import formation


def scenario(n: int, seed: int = 0) -> tuple[np.ndarray, list[np.ndarray]]:
    d = 0.6
    rng = np.random.default_rng(seed)
    start = formation("arrow", n, 0.0, d) + rng.normal(0, 0.05, (n, 3))
    start[:, 2] = 1.0
    scale = max(5.0, 0.6 * np.sqrt(n) * 3)
    goals = [np.array([scale * np.cos(a), scale * np.sin(a), 1.0]) for a in
             np.deg2rad([0, 90, 180, 270, 0, 90])]
    return start, goals


def run(planner: Planner, start: np.ndarray, goals: list[np.ndarray], steps: int,
        dt: float = 0.05) -> list[float]:
    q = start.copy()
    times = []
    for k in range(steps):
        goal = goals[(k // 40) % len(goals)]
        t0 = time.perf_counter()
        plan = planner.step(q, goal)
        times.append(time.perf_counter() - t0)
        q = q + dt * plan.velocity
    return times


def run_offloop(planner: Planner, start: np.ndarray, goals: list[np.ndarray], steps: int,
                dt: float = 0.02) -> tuple[list[float], list[float]]:
    """A 50 Hz loop whose allocation is solved in a worker thread (scipy releases the GIL)."""
    from concurrent.futures import ThreadPoolExecutor

    q = start.copy()
    times, latencies = [], []
    job, submitted = None, 0.0
    with ThreadPoolExecutor(1) as pool:
        for k in range(steps):
            goal = goals[(k // 100) % len(goals)]
            tick = time.perf_counter()
            t0 = time.perf_counter()
            if job is not None and job.done():
                planner.adopt(*job.result())
                latencies.append(time.perf_counter() - submitted)
                job = None
            if job is None:
                job, submitted = pool.submit(planner.allocate, q.copy(), goal, None), t0
            plan = planner.step(q, goal, allocate=False)
            times.append(time.perf_counter() - t0)
            q = q + dt * plan.velocity
            time.sleep(max(0.0, dt - (time.perf_counter() - tick)))
    return times, latencies


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", default="7,20,50,100,200,500,1000")
    ap.add_argument("--steps", type=int, default=120)
    ap.add_argument("--ilp-max", type=int, default=200, help="largest N for the ILP baseline")
    ap.add_argument("--offloop", action="store_true",
                    help="allocation in a worker thread, as gcs start above N = 200")
    ap.add_argument("--loop", action="store_true",
                    help="the whole live control step (step log and status included), CPU ms")
    ap.add_argument("--baseline", default=None, metavar="REV",
                    help="with --loop: also measure git revision REV's tree in the same run")
    ap.add_argument("--files", default=None, metavar="PATHS",
                    help="with --baseline: the working tree with only these files (comma-"
                         "separated repository paths) at REV, shown as REV*")
    ap.add_argument("--profile", default=None, metavar="FILE",
                    help="with --loop: cProfile the loop of the largest N to FILE")
    args = ap.parse_args()
    if args.loop:
        from bench.planner_loop import main_loop
        main_loop([int(s) for s in args.sizes.split(",")], args.steps, args.baseline,
                  args.profile, args.files.split(",") if args.files else None)
        return
    if args.offloop:
        print(f"{'N':>5} {'step median':>12} {'step p90':>9} {'step max':>9} "
              f"{'alloc latency median':>21} {'max':>8}")
        for n in (int(s) for s in args.sizes.split(",")):
            start, goals = scenario(n)
            planner = Planner(PlannerConfig(gains=Gains()))
            run(planner, start, goals, 2)
            t, lat = run_offloop(planner, start, goals, max(args.steps, 300))
            print(f"{n:5d} {statistics.median(t) * 1e3:10.2f}ms "
                  f"{np.percentile(t, 90) * 1e3:7.2f}ms {max(t) * 1e3:7.2f}ms "
                  f"{statistics.median(lat) * 1e3:19.0f}ms {max(lat) * 1e3:6.0f}ms", flush=True)
        return
    print(f"{'N':>5} {'lap median':>11} {'lap p90':>9} {'steady':>9} {'ilp median':>11} "
          f"{'ratio':>7}")
    for n in (int(s) for s in args.sizes.split(",")):
        start, goals = scenario(n)
        fast = Planner(PlannerConfig(gains=Gains()))
        steps = args.steps
        run(fast, start, goals, 5)  # warm caches (templates)
        t_fast = run(fast, start, goals, steps)
        med = statistics.median(t_fast) * 1e3
        p90 = float(np.percentile(t_fast, 90)) * 1e3
        steady = statistics.median(t_fast[:40]) * 1e3
        line = f"{n:5d} {med:9.3f}ms {p90:7.3f}ms {steady:7.3f}ms"
        if n <= args.ilp_max:
            ilp = Planner(PlannerConfig(gains=Gains(), method="ilp", dense_limit=10**9))
            ilp_steps = steps if n <= 100 else max(10, steps // 6)
            t_ilp = run(ilp, start, goals, ilp_steps)
            imed = statistics.median(t_ilp) * 1e3
            line += f" {imed:9.3f}ms {imed / med:6.1f}x"
        else:
            line += f" {'(skipped)':>11} {'':>7}"
        print(line, flush=True)


if __name__ == "__main__":
    main()
