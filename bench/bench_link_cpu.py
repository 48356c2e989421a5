"""The MAVLink link's CPU per 250 vehicles against ``gcs sim``, before and after, in one run.

One ``gcs sim`` process flies a ``missions/tools/make_swarm.py`` shard of ``--vehicles`` PX4-like
vehicles (telemetry at ``--telemetry-hz``, physics at 50 Hz, the deployment's settings). Against
it, one child process at a time runs a :class:`~links.mavlink.link.MavlinkLink` serving every
vehicle as ``gcs link`` does (LOCAL_POSITION_NED asked at ``--position-hz``, a state callback
taking every snapshot) and sends every vehicle a velocity set point at ``--setpoint-hz`` (as the
planner does through the bus; zero: none). The bus side of ``gcs link`` is left out: this
measures the link's own work.

Three variants alternate, ``--repeat`` times each, each run against a fresh ``gcs sim``:

- ``fast``: the link of this tree;
- ``fast+trim``: the same with the ``trim_streams`` option (the vehicles are asked to stop
  the streams the link drops unread; ``--no-trim`` skips it);
- ``baseline``: the link as it was at ``--baseline-rev`` (``git archive`` of its ``links``
  package into a temporary folder, put first on the child's ``PYTHONPATH``; ``none`` skips it).

Each child waits until every vehicle is heard and its streams run (``--warmup`` s), then counts
its own CPU time (``time.process_time``) over ``--seconds`` s; the simulator's CPU over the same
window is read from ``/proc``. Printed: CPU % of one core per 250 vehicles for each variant
(median of the repeats), the simulator's, messages and datagrams per vehicle per second, and
the baseline / fast ratio. Run:

    .venv/bin/python -m bench.bench_link_cpu [--vehicles 250] [--seconds 15] [--repeat 2]
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import json
import os
import socket
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
# The link before issue 13's fast paths (the commit this bench was written against).
BASELINE_REV = "2d5694646abc72b06b71bf42a9eb9e6590ed32fe"
CLOCK_TICKS = os.sysconf("SC_CLK_TCK")


def _free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _cpu_s(pid: int) -> float:
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / CLOCK_TICKS


# ---- the child: one link, measured from inside ----------------------------------------------


async def _child(args: argparse.Namespace) -> dict:
    import numpy as np

    import links
    from links.base import LinkTarget
    from links.mavlink.link import MavlinkLink
    from links.mavlink.options import MavlinkOptions

    targets = [LinkTarget(f"uav{i}", i) for i in range(1, args.vehicles + 1)]
    extra = {"trim_streams": True} if args.trim else {}
    opts = MavlinkOptions(position_rate_hz=args.position_hz, **extra)
    link = MavlinkLink(f"udpin://127.0.0.1:{args.port}", targets, opts)
    newest: dict[str, object] = {}
    snapshots = 0

    def on_state(snap) -> None:
        nonlocal snapshots
        snapshots += 1
        newest[snap.vehicle_id] = snap

    link.on_state(on_state)
    datagrams = 0
    receive = link.core.receive_datagram

    def counted(data: bytes, addr: object, now: float) -> None:
        nonlocal datagrams
        datagrams += 1
        receive(data, addr, now)

    link.core.receive_datagram = counted  # type: ignore[method-assign]
    await link.start()
    handles = list(link.vehicles().values())
    loop = asyncio.get_running_loop()
    t_end_warm = loop.time() + args.warmup
    deadline = loop.time() + args.warmup + 60.0
    while loop.time() < t_end_warm or (
        len(newest) < len(handles) and loop.time() < deadline
    ):
        await asyncio.sleep(0.1)
    c0 = link.counters()
    n0, d0 = c0.messages_in, datagrams
    snaps0 = snapshots
    print(json.dumps({"measuring": True}), flush=True)  # the parent reads the sim's CPU now
    cpu0, t0 = time.process_time(), loop.time()
    period = 1.0 / args.setpoint_hz if args.setpoint_hz > 0 else None
    batched = getattr(link, "batched", contextlib.nullcontext)
    k = 0
    while loop.time() - t0 < args.seconds:
        if period is None:
            await asyncio.sleep(0.1)
            continue
        k += 1
        # One control step's set points in one block, as the bridge applies a set-point batch
        # (a baseline link without ``batched`` sends each at once).
        with batched():
            for i, h in enumerate(handles):
                h.set_velocity(np.array((0.1 * ((i + k) % 3 - 1), 0.05, 0.0)))
        await asyncio.sleep(max(0.0, t0 + k * period - loop.time()))
    cpu, wall = time.process_time() - cpu0, loop.time() - t0
    c1 = link.counters()
    await link.close()
    return {
        "cpu_s": cpu,
        "wall_s": wall,
        "heard": len(newest),
        "messages": c1.messages_in - n0,
        "datagrams": datagrams - d0,
        "snapshots": snapshots - snaps0,
        "setpoints_out": c1.messages_out - c0.messages_out,
        "links_from": str(Path(links.__file__).parent),
    }


# ---- the parent: the simulator and the alternating children --------------------------------


def _baseline_tree(rev: str, into: Path) -> Path:
    into.mkdir(parents=True, exist_ok=True)
    archive = subprocess.run(["git", "archive", rev, "links"], cwd=ROOT, check=True,
                             capture_output=True).stdout
    subprocess.run(["tar", "-x", "-C", str(into)], input=archive, check=True)
    return into


def _run_child(args: argparse.Namespace, pythonpath: str | None, sim_pid: int,
               trim: bool = False) -> dict:
    env = dict(os.environ)
    if pythonpath:
        env["PYTHONPATH"] = pythonpath + os.pathsep + env.get("PYTHONPATH", "")
    # Run as a script from outside the tree: ``-m`` would put the tree first on sys.path, ahead
    # of the baseline's PYTHONPATH (the fast variant imports the installed, editable tree).
    cmd = [sys.executable, str(Path(__file__).resolve()), "--child", "--port", str(args.port),
           "--vehicles", str(args.vehicles), "--seconds", str(args.seconds),
           "--warmup", str(args.warmup), "--position-hz", str(args.position_hz),
           "--setpoint-hz", str(args.setpoint_hz), *(["--trim"] if trim else [])]
    p = subprocess.Popen(cmd, cwd=pythonpath or tempfile.gettempdir(), env=env,
                         stdout=subprocess.PIPE, text=True)
    assert p.stdout is not None
    sim0 = t0 = None
    result: dict = {}
    for line in p.stdout:
        msg = json.loads(line)
        if msg.get("measuring"):
            sim0, t0 = _cpu_s(sim_pid), time.monotonic()
        else:
            result = msg
    p.wait(timeout=60)
    if sim0 is not None and t0 is not None:
        result["sim_cpu_s"] = _cpu_s(sim_pid) - sim0
        result["sim_wall_s"] = time.monotonic() - t0
    return result


def _with_sim(args: argparse.Namespace, mission: Path, tmp: Path, run) -> dict:
    with (tmp / "sim.log").open("a") as sim_log:
        sim = subprocess.Popen(
            [sys.executable, "-m", "gcs.cli.main", "sim", "--mission", str(mission),
             "--telemetry-hz", f"{args.telemetry_hz:g}", "--physics-hz", "50",
             "--param", "COM_DISARM_PRFLT=60", "--local-port", "0"],
            cwd=ROOT, stdout=sim_log, stderr=subprocess.STDOUT)
        try:
            time.sleep(2.0)
            return run(sim.pid)
        finally:
            sim.terminate()
            try:
                sim.wait(timeout=15)
            except subprocess.TimeoutExpired:
                sim.kill()
                sim.wait(timeout=10)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--vehicles", type=int, default=250)
    ap.add_argument("--seconds", type=float, default=15.0, help="measured window per run, s")
    ap.add_argument("--warmup", type=float, default=8.0, help="before measuring, s")
    ap.add_argument("--repeat", type=int, default=2, help="runs per variant")
    ap.add_argument("--telemetry-hz", type=float, default=10.0)
    ap.add_argument("--position-hz", type=float, default=10.0)
    ap.add_argument("--setpoint-hz", type=float, default=10.0)
    ap.add_argument("--baseline-rev", default=BASELINE_REV,
                    help="git revision of the baseline link ('none': fast only)")
    ap.add_argument("--no-trim", action="store_true",
                    help="skip the third variant (fast with the trim_streams option)")
    ap.add_argument("--child", action="store_true", help=argparse.SUPPRESS)
    ap.add_argument("--trim", action="store_true", help=argparse.SUPPRESS)
    ap.add_argument("--port", type=int, default=0, help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.child:
        print(json.dumps(asyncio.run(_child(args))), flush=True)
        return

    with tempfile.TemporaryDirectory(prefix="bench_link_cpu_") as tmp_s:
        tmp = Path(tmp_s)
        args.port = _free_udp_port()
        mission = tmp / "mission.yaml"
        subprocess.run([sys.executable, str(ROOT / "missions" / "tools" / "make_swarm.py"),
                        "--vehicles", str(args.vehicles), "--groups", "1",
                        "--base-port", str(args.port), "--name", "benchcpu"],
                       check=True, stdout=mission.open("w"))
        variants: list[tuple[str, str | None]] = [("fast", None)]
        if not args.no_trim:
            variants.append(("fast+trim", None))
        if args.baseline_rev != "none":
            base = _baseline_tree(args.baseline_rev, tmp / "baseline")
            variants.insert(0, ("baseline", str(base)))
        results: dict[str, list[dict]] = {name: [] for name, _ in variants}
        for _ in range(args.repeat):
            for name, path in variants:
                # A fresh simulator per run: a trimmed stream stays off in the vehicle.
                r = _with_sim(args, mission, tmp, lambda pid, n=name, p=path: _run_child(
                    args, p, pid, trim=n == "fast+trim"))
                results[name].append(r)
                print(f"  {name}: {json.dumps(r)}", flush=True)
    scale = 250.0 / args.vehicles
    print(f"\nlink CPU, % of one core per 250 vehicles ({args.vehicles} vehicles, telemetry "
          f"{args.telemetry_hz:g} Hz, position {args.position_hz:g} Hz, set points "
          f"{args.setpoint_hz:g} Hz; median of {args.repeat}):")
    medians: dict[str, float] = {}
    per_unit: dict[str, float] = {}
    for name, runs in results.items():
        ok = [r for r in runs if r.get("wall_s")]
        if not ok:
            print(f"  {name}: no result")
            continue
        pct = statistics.median(100 * r["cpu_s"] / r["wall_s"] * scale for r in ok)
        sim = statistics.median(100 * r["sim_cpu_s"] / r["sim_wall_s"] * scale for r in ok)
        msgs = statistics.median(r["messages"] / r["wall_s"] / args.vehicles for r in ok)
        dgrams = statistics.median(r["datagrams"] / r["wall_s"] / args.vehicles for r in ok)
        # A starved simulator sends less: CPU per unit of work (a message in or a set point
        # out) compares variants that got different traffic.
        per = statistics.median(1e6 * r["cpu_s"] / max(1, r["messages"] + r["setpoints_out"])
                                for r in ok)
        per_unit[name] = per
        medians[name] = pct
        print(f"  {name:10s} link {pct:6.1f} %  ({per:5.1f} us per message in or set point "
              f"out)   gcs sim {sim:6.1f} %   "
              f"{msgs:5.1f} messages, {dgrams:5.1f} datagrams /s per vehicle   "
              f"heard {ok[-1]['heard']}/{args.vehicles}"
              f"   (links from {ok[-1]['links_from']})")
    for name in ("fast", "fast+trim"):
        if "baseline" in medians and medians.get(name):
            print(f"  baseline / {name}: {medians['baseline'] / medians[name]:.2f}x CPU, "
                  f"{per_unit['baseline'] / per_unit[name]:.2f}x CPU per message or set point")


if __name__ == "__main__":
    main()
