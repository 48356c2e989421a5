"""The dense 250-vehicle arrow in fast time with the timing measured live (issue 13).

``python -m bench.bench_safety_timing [MISSION.yaml] [--no-timing] [--log F.jsonl]`` flies the
mission (default: ``missions/tools/make_swarm.py --vehicles 250 --groups 1``) in ``gcs simulate``
with :data:`gcs.app.fastsim.timing.MEASURED_250` and the measured telemetry ages, and prints
whether it was safe, its minimum true separation, the filter's fallback events and timing
events, the step periods and telemetry ages it flew with, and the CPU time.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import yaml

from gcs.app.fastsim.run import SimOptions, simulate
from gcs.app.fastsim.timing import MEASURED_250, MEASURED_250_TELEMETRY, LinkTiming
from gcs.mission import parse_mission


def swarm_mission(vehicles: int = 250) -> dict:
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "m.yaml"
        subprocess.run([sys.executable, "missions/tools/make_swarm.py", "--vehicles",
                        str(vehicles), "--groups", "1"], check=True,
                       stdout=out.open("w"))
        return yaml.safe_load(out.read_text())


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("mission", nargs="?")
    ap.add_argument("--no-timing", action="store_true", help="fly without the timing faults")
    ap.add_argument("--log", type=Path, help="step log")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--only", choices=("setpoint", "steps", "telemetry"),
                    help="one kind of timing fault alone")
    args = ap.parse_args()
    data = (yaml.safe_load(Path(args.mission).read_text()) if args.mission
            else swarm_mission())
    timing = None
    if not args.no_timing:
        data["telemetry_faults"] = {**MEASURED_250_TELEMETRY, "seed": args.seed}
        parts = dict(MEASURED_250.__dict__, seed=args.seed)
        keep = {"setpoint": ("setpoint_",), "steps": ("step_",), "telemetry": ("telemetry_",)}
        if args.only:
            parts = {k: (v if k == "seed" or k.startswith(keep[args.only]) else 0.0)
                     for k, v in parts.items()}
            if args.only != "telemetry":
                data.pop("telemetry_faults")
        timing = LinkTiming(**parts)
        # The set points' latency as the operator configures it for the link (docs/safety.md).
        data.setdefault("safety", {}).update(latency_s=timing.setpoint_latency_s,
                                             latency_jitter_s=timing.setpoint_jitter_s)
    mission = parse_mission(data)
    with tempfile.TemporaryDirectory() as tmp:
        log = args.log or Path(tmp) / "steps.jsonl"
        cpu0 = time.process_time()
        res = simulate(mission, SimOptions(timing=timing, log_path=log))
        cpu = time.process_time() - cpu0
        recs = [json.loads(line) for line in log.open()]
    steps = [r for r in recs if r.get("type") == "step"]
    events = [r for r in recs if r.get("type") == "event"]
    kinds: dict[str, int] = {}
    for e in events:
        kinds[e["event"]] = kinds.get(e["event"], 0) + 1
    goal_t = np.array([r["t"] for r in steps if r["phase"] == "goals"])
    ages = np.array([a for r in steps if r.get("telemetry_age") for a in r["telemetry_age"]
                     if a is not None], dtype=float)
    s = res.summary.as_dict() if hasattr(res.summary, "as_dict") else res.summary.__dict__
    out = {"safe": s.get("safe"), "completed": s.get("completed"),
           "min_separation_m": s.get("min_separation_m"), "duration_s": s.get("duration_s"),
           "first_violation": s.get("first_violation"), "events": kinds,
           "cpu_s": round(cpu, 1)}
    if len(goal_t) > 1:
        out["goal_step_period_ms_p50_p99_max"] = [round(1e3 * x, 1) for x in np.percentile(
            np.diff(goal_t), [50, 99, 100])]
    if len(ages):
        out["telemetry_age_ms_p50_p99_max"] = [round(1e3 * x, 1) for x in np.percentile(
            ages, [50, 99, 100])]
    timing_events = [e["detail"] for e in events if e["detail"].startswith("timing:")]
    if timing_events:
        out["timing_events_first"] = timing_events[:3]
    print(json.dumps(out, indent=1, default=str))
    return 0 if s.get("safe") and s.get("completed") else 3


if __name__ == "__main__":
    sys.exit(main())
