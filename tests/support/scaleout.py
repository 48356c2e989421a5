"""A sharded deployment as separate processes on loopback, for tests and benches: one
``gcs router``, one ``gcs sim`` and one ``gcs link`` per shard, one ``gcs start
--planner-only`` and a ``gcs watch`` beside them, every one connecting to the router.

:func:`fly` starts them, waits for the planner to end, samples each process's CPU time from
``/proc`` while it runs, and stops the rest (SIGINT, then SIGKILL). The mission file is
written by ``missions/tools/make_swarm.py`` (:func:`swarm_mission`) on free UDP ports.
"""

from __future__ import annotations

import importlib.util
import itertools
import json
import os
import re
import signal
import subprocess
import sys
import threading
import time
import urllib.request
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from types import ModuleType

__all__ = ["LARGE_SWARM_PARAMS", "ROOT", "SIM_NICE", "Flight", "fly", "make_swarm", "shard_slices",
           "step_periods", "wait_for"]

ROOT = Path(__file__).resolve().parents[2]
# Arming hundreds of vehicles takes longer than PX4's 10 s disarm-if-no-takeoff
# (COM_DISARM_PRFLT): the first ones armed would disarm before their take-off command.
LARGE_SWARM_PARAMS = ("--param", "COM_DISARM_PRFLT=60")
# The simulated vehicles stand in for autopilots with processors of their own: on one machine
# they run at a lower CPU priority (nice 10), so that they use what the planner and the links
# leave rather than take their turns. At equal priority on 2 cores the scheduler shares the
# cores among ten busy processes and a 45 ms control step takes 200-400 ms of wall time
# (docs/scaleout.md, "What one 2-core machine sustains").
SIM_NICE = 10
CLOCK_TICKS = os.sysconf("SC_CLK_TCK")
_VEHICLE_LINE = re.compile(r"^vehicle (\S+) ", re.M)


def make_swarm() -> ModuleType:
    """``missions/tools/make_swarm.py`` as a module (the missions folder is no package)."""
    path = ROOT / "missions" / "tools" / "make_swarm.py"
    spec = importlib.util.spec_from_file_location("make_swarm", path)
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def shard_slices(n: int, shards: int, prefix: str = "uav") -> list[str]:
    """``uav1..uav250``-style slices of ``n`` vehicles in ``shards`` equal parts."""
    per = n // shards
    return [f"{prefix}{k * per + 1}..{prefix}{(k + 1) * per}" for k in range(shards)]


def _gcs(args: Sequence[str], log: Path, nice: int = 0) -> subprocess.Popen:
    p = subprocess.Popen(
        [sys.executable, "-m", "gcs.cli.main", *args], cwd=ROOT,
        stdout=log.open("w"), stderr=subprocess.STDOUT,
        env={**os.environ, "PYTHONUNBUFFERED": "1"},
    )
    if nice:  # (not preexec_fn: unsafe in a process with threads, and this one has a sampler)
        os.setpriority(os.PRIO_PROCESS, p.pid, os.getpriority(os.PRIO_PROCESS, 0) + nice)
    return p


def wait_for(what: Callable[[], bool], timeout_s: float, poll_s: float = 0.2) -> bool:
    """Poll ``what`` until it holds or ``timeout_s`` passes."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if what():
            return True
        time.sleep(poll_s)
    return what()


def _cpu_s(pid: int) -> float | None:
    """User + system CPU time of ``pid`` so far, s (None once it is gone)."""
    try:
        fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    except (OSError, IndexError):
        return None
    return (int(fields[11]) + int(fields[12])) / CLOCK_TICKS


@dataclass
class Flight:
    """What a run left: the planner's exit status and summary, the step log, what ``gcs
    watch`` printed, each process's CPU time (s) and wall time alive (s), the logs."""

    returncode: int | None
    summary: dict
    log: Path
    watch: str
    cpu_s: dict[str, float] = field(default_factory=dict)
    alive_s: dict[str, float] = field(default_factory=dict)
    logs: dict[str, Path] = field(default_factory=dict)
    wall_s: float = 0.0
    web_vehicles: set[str] = field(default_factory=set)

    def watched_vehicles(self) -> set[str]:
        """The vehicles ``gcs watch --plain`` printed a line for."""
        return set(_VEHICLE_LINE.findall(self.watch))

    def tail(self, name: str, chars: int = 1500) -> str:
        path = self.logs.get(name)
        return path.read_text()[-chars:] if path and path.exists() else ""

    def tails(self) -> str:
        return "\n".join(f"--- {k}\n{self.tail(k)}" for k in self.logs)


def fly(tmp: Path, mission: Path, slices: Sequence[str], *, router: Sequence[str],
        bus: Sequence[str], telemetry_hz: float = 10.0, position_hz: float = 10.0,
        timeout_s: float = 300.0, watch_s: float = 8.0,
        planner_args: Sequence[str] = (), sim_args: Sequence[str] = (),
        link_args: Sequence[str] = (), settle_s: float = 0.0,
        web_port: int | None = None, sim_nice: int = SIM_NICE) -> Flight:
    """Fly ``mission`` with one ``gcs sim`` + ``gcs link`` pair per slice through a ``gcs
    router`` started with ``router`` (its options), every other process joining with ``bus``
    (``--connect EP`` or ``--zenoh-config FILE``). ``gcs watch`` runs for ``watch_s`` s once
    every link serves its shard. ``settle_s`` > 0: the planner starts that long after every
    link serves (a large shard's stream requests are done by then). ``web_port``: a ``gcs web``
    joins the same way, serving on that loopback port; the vehicles its ``/api/snapshot``
    showed with a position, at once during the flight, are :attr:`Flight.web_vehicles`.
    ``sim_nice``: the ``gcs sim`` processes run at that much lower CPU priority
    (:data:`SIM_NICE`; 0: the same as the others)."""
    procs: dict[str, subprocess.Popen] = {}
    logs: dict[str, Path] = {}
    cpu: dict[str, float] = {}
    born: dict[str, float] = {}
    alive: dict[str, float] = {}
    stop = threading.Event()

    def start(name: str, args: Sequence[str], nice: int = 0) -> subprocess.Popen:
        logs[name] = tmp / f"{name}.log"
        procs[name] = _gcs(args, logs[name], nice)
        born[name] = time.monotonic()
        return procs[name]

    def sample() -> None:
        while not stop.wait(0.5):
            for name, p in list(procs.items()):
                used = _cpu_s(p.pid) if p.poll() is None else None
                if used is not None:
                    cpu[name] = used
                    alive[name] = time.monotonic() - born[name]

    summary_path, log_path = tmp / "summary.json", tmp / "steps.jsonl"
    sampler = threading.Thread(target=sample, daemon=True)
    sampler.start()
    t0 = time.monotonic()
    watch = ""
    returncode: int | None = None
    web_seen: set[str] = set()
    try:
        start("router", ["router", *router])
        if not wait_for(lambda: "listening on" in logs["router"].read_text()
                        or procs["router"].poll() is not None, 30):
            raise RuntimeError("gcs router did not start")
        if procs["router"].poll() is not None:
            raise RuntimeError(f"gcs router ended: {logs['router'].read_text()[-800:]}")
        for k, part in enumerate(slices):
            start(f"sim{k}", ["sim", "--mission", str(mission), "--vehicles", part,
                              "--local-port", "0", "--telemetry-hz", f"{telemetry_hz:g}",
                              *sim_args], sim_nice)
            start(f"link{k}", ["link", "--mission", str(mission), "--vehicles", part,
                               "--name", f"shard-{k}", "--position-hz", f"{position_hz:g}",
                               *bus, *link_args])
        links = [f"link{k}" for k in range(len(slices))]
        if settle_s > 0:  # let every link's stream handshake finish before the planner starts
            wait_for(lambda: all("serving" in logs[n].read_text() for n in links), 120)
            time.sleep(settle_s)
        start("planner", ["start", "--mission", str(mission), "--planner-only", *bus,
                          "--summary", str(summary_path), "--log", str(log_path), "--quiet",
                          "--no-web", *planner_args])
        wait_for(lambda: all("serving" in logs[n].read_text() for n in links)
                 or procs["planner"].poll() is not None, 120)
        if web_port is not None:
            start("web", ["web", "--mission", str(mission), *bus, "--read-only",
                          "--listen-http", f"127.0.0.1:{web_port}"])
        w = subprocess.run(
            [sys.executable, "-m", "gcs.cli.main", "watch", "--mission", str(mission), *bus,
             "--plain", "--duration", f"{watch_s:g}"],
            cwd=ROOT, capture_output=True, text=True, timeout=watch_s + 60)
        watch = w.stdout + (f"\n[watch exit {w.returncode}] {w.stderr[-500:]}"
                            if w.returncode else "")
        if web_port is not None:
            web_seen = _web_vehicles(web_port, procs["planner"], 60.0)
        try:
            left = timeout_s - (time.monotonic() - t0)
            returncode = procs["planner"].wait(timeout=max(1.0, left))
        except subprocess.TimeoutExpired:
            returncode = None
    finally:
        stop.set()
        sampler.join(timeout=5)
        order = [n for n in procs if n != "router"] + (["router"] if "router" in procs else [])
        for name in order:
            p = procs[name]
            if p.poll() is None:
                p.send_signal(signal.SIGINT)
        for name in order:
            p = procs[name]
            try:
                p.wait(timeout=15)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait(timeout=10)
    summary = json.loads(summary_path.read_text()) if summary_path.exists() else {}
    return Flight(returncode, summary, log_path, watch, cpu, alive, logs,
                  time.monotonic() - t0, web_seen)


def _web_vehicles(port: int, planner: subprocess.Popen, timeout_s: float) -> set[str]:
    """The most vehicles with a position that one ``/api/snapshot`` of the ``gcs web`` on
    ``port`` showed, polled until the largest count stops growing for 3 s, the planner ends or
    ``timeout_s`` passes."""
    best: set[str] = set()
    deadline, steady = time.monotonic() + timeout_s, time.monotonic()
    while time.monotonic() < deadline and planner.poll() is None:
        try:
            with urllib.request.urlopen(f"http://127.0.0.1:{port}/api/snapshot", timeout=5) as r:
                snap = json.loads(r.read())
            seen = {str(v["id"]) for v in snap.get("vehicles", [])
                    if v.get("position") is not None}
        except (OSError, ValueError, KeyError, TypeError):
            seen = set()
        if len(seen) > len(best):
            best, steady = seen, time.monotonic()
        elif best and time.monotonic() - steady > 3.0:
            break
        time.sleep(0.5)
    return best


def step_periods(log: Path, phase: str | None = None) -> list[float]:
    """Differences of consecutive step times in a step log (s), of one phase if given."""
    times = []
    for line in log.read_text().splitlines() if log.exists() else ():
        try:
            row = json.loads(line)
        except ValueError:
            continue
        t = row.get("t") if isinstance(row, dict) else None
        if (isinstance(t, (int, float)) and row.get("type") == "step"
                and (phase is None or row.get("phase") == phase)):
            times.append(float(t))
    return [b - a for a, b in itertools.pairwise(times) if b > a]
