"""Bench: set points accepted and telemetry rate per simulated Crazyflie, through cflib.

The simulator runs in its own process (``python -m sim.crazyflie``, OS-assigned ports); this
process runs N unmodified cflib ``Crazyflie`` clients over cflib's UDP driver, each with one log
block (position + the simulator's ``sim.setpoints`` counter) at ``--log-period-ms``. For each
set point rate (per vehicle) it streams ``send_velocity_world_setpoint`` from one thread for
``--phase-s`` seconds and reports, per vehicle:

- sent/s: set points cflib sent; accepted/s: set points the simulated firmware counted (its own
  counter); log/s: log packets delivered to cflib's callback per second of the simulator's clock
  (counted by their timestamps, so late delivery does not shift packets between phases);
- CPU of the simulator and of the cflib process (share of one core).

N = 1 is the baseline measured in the same run; "saturates" names the first rate at which more
than 5 % of the set points sent are lost, cflib sends less than 90 % of the rate asked for, or a
vehicle gets less than 90 % of its requested log rate. The simulator reports how late its physics
tick ran at worst: on a shared machine the process is descheduled for 50-250 ms now and then.

    .venv/bin/python -m bench.bench_crazyflie                  # N = 1, 7, 20
    .venv/bin/python -m bench.bench_crazyflie --counts 7 --rates 50,200 --phase-s 2
"""

from __future__ import annotations

import argparse
import collections
import json
import logging
import os
import subprocess
import sys
import threading
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path

import cflib.crtp
from cflib.crazyflie import Crazyflie
from cflib.crazyflie.log import LogConfig

from links.crazyflie.drivers import close_link_quickly

ROOT = Path(__file__).resolve().parents[1]


@dataclass
class Probe:
    """One cflib client and what its log callback saw."""

    uri: str
    cf: Crazyflie = field(default_factory=Crazyflie)
    lock: threading.Lock = field(default_factory=threading.Lock)
    stamps: collections.deque[int] = field(default_factory=lambda: collections.deque(maxlen=20000))
    last: tuple[int, int] = (0, 0)  # (sim ms, sim.setpoints) of the newest log packet
    ready: threading.Event = field(default_factory=threading.Event)

    def on_log(self, ts: int, data: dict, _conf: LogConfig) -> None:
        with self.lock:
            self.stamps.append(ts)
            self.last = (ts, int(data["sim.setpoints"]))

    def snapshot(self) -> tuple[int, int]:
        with self.lock:
            return self.last

    def log_rate(self, ts_a: int, ts_b: int) -> float:
        """Log packets per second of the simulator's clock, stamped in (ts_a, ts_b] ms: what
        was sent in that interval and arrived, however late cflib delivered it."""
        if ts_b <= ts_a:
            return 0.0
        with self.lock:
            count = sum(1 for t in self.stamps if ts_a < t <= ts_b)
        return count / ((ts_b - ts_a) / 1000.0)


def connect(probe: Probe, log_period_ms: int, timeout: float = 20.0) -> None:
    probe.cf.fully_connected.add_callback(lambda uri: probe.ready.set())
    probe.cf.open_link(probe.uri)
    if not probe.ready.wait(timeout):
        raise RuntimeError(f"{probe.uri}: no full connection within {timeout} s")
    lc = LogConfig("bench", log_period_ms)
    for name in ("stateEstimate.x", "stateEstimate.y", "stateEstimate.z"):
        lc.add_variable(name, "float")
    lc.add_variable("sim.setpoints", "uint32_t")
    lc.data_received_cb.add_callback(probe.on_log)
    probe.cf.log.add_config(lc)
    lc.start()


def cpu_seconds(pid: int) -> float:
    with open(f"/proc/{pid}/stat") as f:
        fields_ = f.read().rsplit(")", 1)[1].split()
    return (int(fields_[11]) + int(fields_[12])) / os.sysconf("SC_CLK_TCK")


def stream(probes: list[Probe], rate_hz: float, seconds: float) -> int:
    """Send zero-velocity set points to every vehicle at ``rate_hz`` each; returns sends."""
    sent = 0
    if rate_hz <= 0:
        threading.Event().wait(seconds)
        return 0
    wait = threading.Event()
    period = 1.0 / rate_hz
    start = time.perf_counter()
    k = 0
    while True:
        now = time.perf_counter()
        if now - start >= seconds:
            return sent
        for p in probes:
            p.cf.commander.send_velocity_world_setpoint(0.0, 0.0, 0.0, 0.0)
            sent += 1
        k += 1
        delay = start + k * period - time.perf_counter()
        if delay > 0:
            wait.wait(delay)


def run_count(
    n: int, rates: list[float], phase_s: float, log_period_ms: int
) -> tuple[list[dict], dict]:
    sim = subprocess.Popen(
        [sys.executable, "-m", "sim.crazyflie", "-n", str(n), "--base-port", "0"],
        cwd=ROOT, stdout=subprocess.PIPE, text=True,
    )
    try:
        assert sim.stdout is not None
        uris = json.loads(sim.stdout.readline())["uris"]
        probes = [Probe(u) for u in uris]
        with ThreadPoolExecutor(max_workers=min(n, 8)) as pool:
            list(pool.map(lambda p: connect(p, log_period_ms), probes))
        threading.Event().wait(1.0)  # log blocks started, first packets in
        rows = []
        for rate in rates:
            before = [p.snapshot() for p in probes]
            cpu_sim0, cpu_me0, t0 = cpu_seconds(sim.pid), time.process_time(), time.monotonic()
            sent = stream(probes, rate, phase_s)
            wall = time.monotonic() - t0
            cpu_sim, cpu_me = cpu_seconds(sim.pid) - cpu_sim0, time.process_time() - cpu_me0
            end = [p.snapshot() for p in probes]
            threading.Event().wait(0.5)  # let late packets and the last counter values arrive
            after = [p.snapshot() for p in probes]
            accepted, logs = [], []
            for p, b, e, a in zip(probes, before, end, after, strict=True):
                logs.append(p.log_rate(b[0], e[0]))
                # the firmware's own count of accepted set points, over the phase
                accepted.append((a[1] - b[1]) / phase_s)
            rows.append({
                "n": n, "rate": rate, "sent": sent / n / phase_s,
                "accepted_min": min(accepted), "accepted_mean": sum(accepted) / n,
                "lost": 1.0 - sum(accepted) * phase_s / sent if sent else 0.0,
                "log_min": min(logs), "log_mean": sum(logs) / n,
                "cpu_sim": cpu_sim / wall, "cpu_cflib": cpu_me / wall,
            })
        with ThreadPoolExecutor(max_workers=n) as pool:
            list(pool.map(lambda p: close_link_quickly(p.cf), probes))
        sim.terminate()
        out, _ = sim.communicate(timeout=10)
        final = json.loads(out.strip().splitlines()[-1]) if out.strip() else {}
        return rows, final
    finally:
        if sim.poll() is None:
            sim.kill()


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--counts", default="1,7,20")
    ap.add_argument("--rates", default="0,20,50,100,200,400,800,1600",
                    help="set point rates per vehicle, Hz")
    ap.add_argument("--phase-s", type=float, default=2.0)
    ap.add_argument("--log-period-ms", type=int, default=10)
    args = ap.parse_args(argv)
    logging.basicConfig(level=logging.ERROR)
    if not cflib.crtp.CLASSES:
        cflib.crtp.init_drivers()
    counts = [int(x) for x in args.counts.split(",")]
    rates = [float(x) for x in args.rates.split(",")]
    log_hz = 1000.0 / args.log_period_ms
    print(f"log block requested at {log_hz:.0f} Hz per vehicle; phases of {args.phase_s} s")
    print(f"{'N':>3} {'sp Hz':>6} {'sent/s':>8} {'acc/s min':>10} {'acc/s mean':>10} "
          f"{'lost':>6} {'log/s min':>9} {'log/s mean':>10} {'cpu sim':>8} {'cpu cflib':>9}")
    baseline: dict[float, dict] = {}
    for n in counts:
        rows, final = run_count(n, rates, args.phase_s, args.log_period_ms)
        saturated = None
        for r in rows:
            print(f"{r['n']:>3} {r['rate']:>6.0f} {r['sent']:>8.1f} {r['accepted_min']:>10.1f} "
                  f"{r['accepted_mean']:>10.1f} {100 * r['lost']:>5.1f}% "
                  f"{r['log_min']:>9.1f} {r['log_mean']:>10.1f} "
                  f"{r['cpu_sim']:>8.2f} {r['cpu_cflib']:>9.2f}")
            short_sp = r["rate"] > 0 and (r["lost"] > 0.05 or r["sent"] < 0.9 * r["rate"])
            short_log = r["log_min"] < 0.9 * log_hz
            if saturated is None and (short_sp or short_log):
                saturated = r["rate"]
        if n == counts[0]:
            baseline = {r["rate"]: r for r in rows}
        else:
            ratios = []
            for r in rows:
                if r["rate"] in baseline:
                    base = baseline[r["rate"]]
                    ratios.append(f"{r['rate']:.0f} Hz: log x{r['log_mean'] / base['log_mean']:.2f}"
                                  f" cpu sim x{r['cpu_sim'] / max(base['cpu_sim'], 1e-3):.1f}")
            print(f"    vs N={counts[0]}: " + ", ".join(ratios))
        print(f"    simulator: worst tick lateness {1000 * final.get('max_lag_s', 0):.0f} ms, "
              f"physics time skipped after stalls {1000 * final.get('skipped_s', 0):.0f} ms")
        print(f"    N={n}: " + ("no saturation up to the highest rate" if saturated is None
                                else f"saturates at {saturated:.0f} Hz per vehicle "
                                     f"({saturated * n:.0f} set points/s in total)"))
    return 0


if __name__ == "__main__":
    sys.exit(main())
