"""`gcs simulate` speed: simulated seconds per wall-clock second on a mission.

    .venv/bin/python -m bench.bench_simulate [--mission missions/arrow.yaml] [--repeat 5]

The baseline is real time itself (a speedup of 1 = as slow as flying it); the planner runs at the
mission's rate and the dynamics at 200 Hz, as in `gcs simulate`.
"""

from __future__ import annotations

import argparse
import statistics
import time

from gcs.app.fastsim import simulate
from gcs.mission import load_mission


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--mission", default="missions/arrow.yaml")
    ap.add_argument("--repeat", type=int, default=5)
    args = ap.parse_args()
    mission = load_mission(args.mission)
    speedups = []
    for _ in range(args.repeat):
        t0 = time.perf_counter()
        s = simulate(mission).summary.as_dict()
        wall = time.perf_counter() - t0
        speedups.append(s["duration_s"] / wall)
        print(f"simulated {s['duration_s']:.1f} s in {wall:.3f} s wall: {speedups[-1]:.0f}x "
              f"real time (completed={s['completed']})", flush=True)
    print(f"median speedup {statistics.median(speedups):.0f}x real time over {args.repeat} runs")


if __name__ == "__main__":
    main()
