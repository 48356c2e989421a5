"""A sharded swarm flown through a router, as separate processes on loopback: what the planner
sustains.

One ``gcs router`` (plain TCP on loopback), ``--shards`` pairs of ``gcs sim`` + ``gcs link``
(each a slice of one mission file written by missions/tools/make_swarm.py on free ports), one
``gcs start --planner-only`` with a step log, and ``gcs watch`` for a while, all connected to the
router (tests/support/scaleout.py runs them). Printed: the bus path in the tree (per-vehicle
JSON, or per-link batches when gcs/bus/batch.py exists), completion and safety from the summary,
the control step period actually sustained (p50/p99 of the step log's time differences, per
phase), the telemetry age per vehicle when the step log carries one, each process's CPU (% of
one core over its life) and how many vehicles ``gcs watch`` saw. The ``gcs sim`` processes
run at a lower CPU priority (``--sim-nice``, default 10): they stand in for the autopilots'
own processors, and at equal priority they take the planner's turns on a busy machine.

    .venv/bin/python -m bench.bench_scaleout                          # 1000 vehicles, 4 shards
    .venv/bin/python -m bench.bench_scaleout --vehicles 100 --shards 2 --control-hz 20
    .venv/bin/python -m bench.bench_scaleout --sim-nice 0             # sims at equal priority
    .venv/bin/python -m bench.bench_scaleout --web                    # and a gcs web beside
"""

from __future__ import annotations

import argparse
import json
import signal
import statistics
import sys
import tempfile
from pathlib import Path

from tests.support.net import free_tcp_port, free_udp_range
from tests.support.scaleout import (
    LARGE_SWARM_PARAMS,
    ROOT,
    SIM_NICE,
    Flight,
    fly,
    make_swarm,
    shard_slices,
    step_periods,
)

PHASES = ("takeoff", "goals", "land")


def _pct(values: list[float], q: float) -> float:
    s = sorted(values)
    return s[min(len(s) - 1, int(q * (len(s) - 1) + 0.5))]


def _ages(log: Path) -> list[float]:
    """Every per-vehicle telemetry age (s) the step log carries (a ``telemetry_age_s`` list or
    mapping per step, if the planner writes one), goal phase."""
    out: list[float] = []
    for line in log.read_text().splitlines() if log.exists() else ():
        try:
            row = json.loads(line)
        except ValueError:
            continue
        if not isinstance(row, dict) or row.get("type") != "step" or row.get("phase") != "goals":
            continue
        ages = row.get("telemetry_age_s", row.get("telemetry_age"))
        if isinstance(ages, dict):
            ages = list(ages.values())
        if isinstance(ages, list):
            out.extend(float(a) for a in ages if isinstance(a, (int, float)))
    return out


def report(f: Flight, n: int, control_hz: float) -> None:
    s = f.summary
    print(f"exit {f.returncode}; completed {s.get('completed')}; safe {s.get('safe')}; "
          f"outcome {s.get('outcome')}; min separation {s.get('min_separation_m')} m; "
          f"mission {s.get('duration_s')} s; wall {f.wall_s:.0f} s; vehicles lost "
          f"{len(s.get('vehicles_lost') or [])}; failure {s.get('failure')}")
    print(f"control step period (target {1e3 / control_hz:.0f} ms), from the step log:")
    for phase in (None, *PHASES):
        p = step_periods(f.log, phase)
        if len(p) > 2:
            print(f"  {phase or 'all':8s} steps {len(p) + 1:5d}  p50 {_pct(p, 0.5) * 1e3:6.1f} ms  "
                  f"p99 {_pct(p, 0.99) * 1e3:6.1f} ms  max {max(p) * 1e3:6.1f} ms  "
                  f"sustained {1 / statistics.mean(p):5.1f} Hz")
    ages = _ages(f.log)
    if ages:
        print(f"telemetry age (goal phase, per vehicle and step): p50 {_pct(ages, 0.5) * 1e3:.1f} "
              f"ms, p99 {_pct(ages, 0.99) * 1e3:.1f} ms")
    else:
        print("telemetry age: not in this tree's step log (no telemetry_age_s field)")
    print("CPU, % of one core over each process's life (cpu s / alive s):")
    total = 0.0
    for name in sorted(f.cpu_s):
        cpu, alive = f.cpu_s[name], max(f.alive_s.get(name, 0.0), 1e-9)
        total += cpu
        print(f"  {name:8s} {100 * cpu / alive:6.1f} %   ({cpu:.1f} s over {alive:.0f} s)")
    print(f"  all      {total:.0f} cpu s over {f.wall_s:.0f} s wall")
    print(f"gcs watch saw {len(f.watched_vehicles())} of {n} vehicles")
    if "web" in f.logs:
        print(f"gcs web showed {len(f.web_vehicles)} of {n} vehicles with a position")


def _interrupt(signum: int, frame: object) -> None:
    raise KeyboardInterrupt


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="bench_scaleout", description=__doc__.split("\n\n")[0])
    p.add_argument("--vehicles", type=int, default=1000, help="vehicle count (default 1000)")
    p.add_argument("--shards", type=int, default=4, help="gcs sim + gcs link pairs (default 4)")
    p.add_argument("--control-hz", type=float, default=10.0, help="control rate, Hz (default 10)")
    p.add_argument("--telemetry-hz", type=float, default=10.0,
                   help="simulated vehicles' telemetry rate, Hz (default 10)")
    p.add_argument("--position-hz", type=float, default=10.0,
                   help="LOCAL_POSITION_NED rate the links ask for, Hz (default 10)")
    p.add_argument("--v-max", type=float, default=1.0, help="the mission's speed limit, m/s")
    p.add_argument("--physics-hz", type=float, default=50.0,
                   help="simulated vehicles' model integration rate, Hz (default 50)")
    p.add_argument("--settle-s", type=float, default=0.0,
                   help="start the planner this long after every link serves, s (default 0)")
    p.add_argument("--timeout", type=float, default=900.0, help="whole run's limit, s")
    p.add_argument("--watch-s", type=float, default=20.0, help="gcs watch's duration, s")
    p.add_argument("--sim-nice", type=int, default=SIM_NICE, metavar="N",
                   help=f"run the gcs sim processes at this much lower CPU priority (default "
                        f"{SIM_NICE}: they stand in for autopilots' own processors; 0: the same "
                        "priority as the planner and the links)")
    p.add_argument("--web", action="store_true",
                   help="run a gcs web beside them (read-only, on a free loopback port)")
    p.add_argument("--keep", metavar="DIR", help="keep the logs in DIR (default: a temp folder)")
    a = p.parse_args(argv)
    # SIGTERM (a timeout, a CI runner) ends the run as Ctrl-C does: the processes are stopped.
    signal.signal(signal.SIGTERM, _interrupt)
    batch = (ROOT / "gcs" / "bus" / "batch.py").exists()
    print(f"bus path: {'per-link batches (gcs/bus/batch.py)' if batch else 'per-vehicle JSON'}; "
          f"{a.vehicles} vehicles in {a.shards} shards; control {a.control_hz:g} Hz; telemetry "
          f"{a.telemetry_hz:g} Hz; positions asked at {a.position_hz:g} Hz; gcs sim at nice "
          f"{a.sim_nice}")
    tmp = Path(a.keep) if a.keep else Path(tempfile.mkdtemp(prefix="bench_scaleout_"))
    tmp.mkdir(parents=True, exist_ok=True)
    ports = free_udp_range(a.shards)
    mission = tmp / "mission.yaml"
    mission.write_text(make_swarm().swarm_mission(
        a.vehicles, a.shards, ports[0], columns=min(50, a.vehicles), control_hz=a.control_hz,
        v_max=a.v_max, name=f"scale{a.vehicles}"))
    endpoint = f"tcp/127.0.0.1:{free_tcp_port()}"
    f = fly(tmp, mission, shard_slices(a.vehicles, a.shards), router=("--listen", endpoint),
            bus=("--connect", endpoint), telemetry_hz=a.telemetry_hz,
            position_hz=a.position_hz, timeout_s=a.timeout, watch_s=a.watch_s,
            sim_args=("--physics-hz", f"{a.physics_hz:g}", *LARGE_SWARM_PARAMS),
            settle_s=a.settle_s, sim_nice=a.sim_nice,
            web_port=free_tcp_port() if a.web else None)
    report(f, a.vehicles, a.control_hz)
    print(f"logs: {tmp}")
    return 0 if f.returncode == 0 else 1


if __name__ == "__main__":
    sys.exit(main())
