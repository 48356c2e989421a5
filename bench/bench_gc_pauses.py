"""Full garbage collections of the live planner in flight, without and with the start-up heap
frozen (:func:`gcs.bus.tuning.settle_heap`, what ``gcs start`` does once its vehicles are
connected).

    .venv/bin/python -m bench.bench_gc_pauses                 # N = 1000, 300 control steps
    .venv/bin/python -m bench.bench_gc_pauses --sizes 250,1000 --steps 600

Each case is :func:`bench.planner_loop.measure` (the whole control step of ``gcs start
--planner-only`` on stand-in vehicles) in a fresh process, so both start from the same heap.
Printed per N: how many full (generation 2) collections came during the flight, the longest
and their sum, ms, and the CPU per step, both cases side by side. A collection is a pause of
the control loop: the step that waits for it sends its set points that much later, and the
safety filter allows for the worst send delay of its last 100 steps (gcs.formation.timing).
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys

from bench.planner_loop import REPO


def _case(n: int, steps: int, settle: bool) -> dict:
    code = ("import json; from bench.planner_loop import measure; "
            f"print(json.dumps(measure({n}, {steps}, settle={settle})))")
    out = subprocess.run([sys.executable, "-c", code], cwd=REPO, check=True,
                         capture_output=True, text=True).stdout
    return json.loads(out.strip().splitlines()[-1])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", default="1000", help="vehicle counts, comma-separated")
    ap.add_argument("--steps", type=int, default=300, help="control steps flown per case")
    a = ap.parse_args()
    print(f"{'N':>5} {'heap':>8} {'full GCs':>9} {'longest ms':>11} {'sum ms':>8} "
          f"{'CPU ms/step':>12}", flush=True)
    for n in (int(x) for x in a.sizes.split(",")):
        rows = {settle: _case(n, a.steps, settle) for settle in (False, True)}
        for settle, r in rows.items():
            p = r["gc2_pauses_ms"]
            print(f"{n:5d} {'frozen' if settle else 'as is':>8} {len(p):9d} "
                  f"{max(p, default=0.0):11.1f} {sum(p):8.1f} {r['mean_ms']:12.2f}", flush=True)
        worst = [max(rows[s]["gc2_pauses_ms"], default=0.0) for s in (False, True)]
        if worst[1] > 0:
            print(f"N = {n}: longest full collection {worst[0]:.1f} -> {worst[1]:.1f} ms "
                  f"({worst[0] / worst[1]:.0f}x)", flush=True)


if __name__ == "__main__":
    main()
