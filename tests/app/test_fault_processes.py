"""Faults of whole processes mid-flight, with the real processes on loopback.

A `gcs sim` process (PX4-like vehicles writing their true positions with ``--trace``), a
`gcs link` process and a `gcs start --planner-only` process, as a user deploys them. Mid-flight
one of them is frozen (SIGSTOP) or killed (SIGKILL). Whatever happens, the true closest approach
(the simulator's own positions, not the service's belief) stays at or above the safety distance
and no stale set point is flown: after a frozen link resumes, nobody flies off blind.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import yaml
import zenoh

from gcs.bus.session import SessionOptions, open_session
from sim.trace import closest_approach, read_trace
from tests.support.net import free_tcp_port, free_udp_range

ROOT = Path(__file__).resolve().parents[2]
IDS = ["a", "b", "c", "d"]
SAFETY_M = 0.2  # the mission's safety.min_separation_m (the default)


def _mission(ports: list[int]) -> dict:
    return {
        "name": "faults",
        "vehicles": [
            {"id": vid, "link": f"udpin://127.0.0.1:{port}", "system_id": k + 1,
             "start": [0.8 + 0.7 * (k % 2), 0.8 + 0.7 * (k // 2), 0.0]}
            for k, (vid, port) in enumerate(zip(IDS, ports, strict=True))
        ],
        "formation": {"shape": "arrow", "spacing": 0.6, "altitude": 1.0},
        "arena": {"size": [7.0, 6.0, 2.0]},
        "goals": {"points": [[5.5, 4.0, 1.0]], "tolerance": 0.3, "timeout_s": 90},
        "timeouts": {"connect_s": 60, "vehicle_lost_s": 1.0, "takeoff_s": 30},
    }


class Deployment:
    """The three processes and a bus subscriber to the planner's status."""

    def __init__(self, tmp: Path) -> None:
        self.tmp = tmp
        ports = free_udp_range(len(IDS))
        self.mfile = tmp / "faults.yaml"
        self.mfile.write_text(yaml.safe_dump(_mission(ports)))
        self.trace = tmp / "truth.csv"
        self.summary = tmp / "summary.json"
        self.endpoint = f"tcp/127.0.0.1:{free_tcp_port()}"
        self.procs: dict[str, subprocess.Popen] = {}
        self.statuses: list[dict] = []
        self.events: list[dict] = []
        self._lock = threading.Lock()
        self._ports = ports
        self._session: zenoh.Session | None = None
        self._subs: list = []

    def _gcs(self, name: str, *args: str) -> None:
        self.procs[name] = subprocess.Popen(
            [sys.executable, "-m", "gcs.cli.main", *args], cwd=ROOT,
            stdout=(self.tmp / f"{name}.log").open("w"), stderr=subprocess.STDOUT,
            env={**os.environ, "PYTHONUNBUFFERED": "1"})

    def log(self, name: str) -> str:
        return (self.tmp / f"{name}.log").read_text()

    def start(self) -> None:
        m = str(self.mfile)
        self._gcs("planner", "start", "--mission", m, "--planner-only", "-q", "--listen",
                  self.endpoint, "--summary", str(self.summary))
        self._session = open_session(SessionOptions(
            connect=(self.endpoint,), mode="client",
            overrides=(("connect/timeout_ms", "60000"),)))
        self._subs = [
            self._session.declare_subscriber("swarm/faults/status", self._on("statuses")),
            self._session.declare_subscriber("swarm/faults/events", self._on("events")),
        ]
        self._gcs("sim", "sim", "--mission", m, "--gcs-port", str(self._ports[0]),
                  "--local-port", "0", "--trace", str(self.trace))
        self._gcs("link", "link", "--mission", m, "--name", "link1", "--connect", self.endpoint)

    def _on(self, what: str):
        def cb(sample: zenoh.Sample) -> None:
            with self._lock:
                getattr(self, what).append(json.loads(sample.payload.to_bytes()))
        return cb

    def wait_for(self, cond, timeout_s: float, what: str) -> None:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            with self._lock:
                if cond():
                    return
            time.sleep(0.05)
        logs = {n: self.log(n)[-1500:] for n in self.procs}
        raise AssertionError(f"timed out waiting for {what}; logs: {logs}")

    def flying_goals(self) -> None:
        self.wait_for(lambda: self.statuses and self.statuses[-1]["phase"] == "goals", 120,
                      "the goals phase")
        time.sleep(1.5)  # well into the flight: moving at speed, in formation

    def truth(self) -> tuple[np.ndarray, np.ndarray]:
        return read_trace(self.trace)

    def wait_landed(self, timeout_s: float) -> tuple[np.ndarray, np.ndarray]:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            t, p = self.truth()
            if len(t) and np.all(p[-1, :, 2] < 0.05) and np.any(p[:, :, 2] > 0.5):
                return t, p
            time.sleep(0.5)
        raise AssertionError(f"the vehicles did not land: z={p[-1, :, 2]}; "
                             f"{ {n: self.log(n)[-1500:] for n in self.procs} }")

    def close(self) -> None:
        for sub in self._subs:
            sub.undeclare()
        if self._session is not None:
            self._session.close()
        for p in self.procs.values():
            if p.poll() is None:
                p.send_signal(signal.SIGCONT)
                p.send_signal(signal.SIGINT)
        for p in self.procs.values():
            try:
                p.wait(20)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait(10)


def _sim_time_now(d: Deployment) -> float:
    t, _ = d.truth()
    return float(t[-1])


def test_frozen_link_resumes_without_flying_stale_setpoints(tmp_path: Path) -> None:
    d = Deployment(tmp_path)
    try:
        d.start()
        d.flying_goals()
        link = d.procs["link"]
        link.send_signal(signal.SIGSTOP)
        time.sleep(3.0)
        resumed = _sim_time_now(d)
        link.send_signal(signal.SIGCONT)
        t, p = d.wait_landed(60)
        closest = closest_approach(p)
        assert closest.min() >= SAFETY_M, f"true closest approach {closest.min():.3f} m"
        # After the link resumed, nobody flew off: horizontal travel of each vehicle from then
        # on stays within what braking from the speed it had takes.
        after = p[t >= resumed]
        travel = np.linalg.norm(after[:, :, :2] - after[:1, :, :2], axis=-1).max()
        assert travel < 0.3, f"a vehicle travelled {travel:.2f} m after the link resumed"
        # The queued set points were refused as stale (or the watchdog held first).
        link_log = d.log("link")
        assert "after its telemetry" in link_log or "no fresh set point" in link_log, link_log
        d.wait_for(lambda: d.procs["planner"].poll() is not None, 60, "the planner to exit")
        s = json.loads(d.summary.read_text())
        assert not s["completed"] and s["failure"]
        print(f"frozen link: true closest approach {closest.min():.3f} m, travel after resume "
              f"{travel:.3f} m")
    finally:
        d.close()


def test_planner_killed_link_holds_and_lands(tmp_path: Path) -> None:
    d = Deployment(tmp_path)
    try:
        d.start()
        d.flying_goals()
        killed_at = _sim_time_now(d)
        d.procs["planner"].send_signal(signal.SIGKILL)
        t, p = d.wait_landed(60)
        closest = closest_approach(p)
        assert closest.min() >= SAFETY_M, f"true closest approach {closest.min():.3f} m"
        after = p[t >= killed_at]
        travel = np.linalg.norm(after[:, :, :2] - after[:1, :, :2], axis=-1).max()
        assert travel < 0.5, f"a vehicle travelled {travel:.2f} m after the planner died"
        assert "no fresh set point" in d.log("link"), d.log("link")[-2000:]
        assert d.procs["link"].poll() is None  # the link keeps serving
        print(f"planner killed: true closest approach {closest.min():.3f} m, travel "
              f"{travel:.3f} m")
    finally:
        d.close()


def test_simulator_killed_planner_and_link_stay_up_and_say_so(tmp_path: Path) -> None:
    d = Deployment(tmp_path)
    try:
        d.start()
        d.flying_goals()
        _, p = d.truth()
        d.procs["sim"].send_signal(signal.SIGKILL)
        closest = closest_approach(p)
        assert closest.min() >= SAFETY_M, f"true closest approach {closest.min():.3f} m"
        d.wait_for(lambda: d.procs["planner"].poll() is not None, 90, "the planner to exit")
        assert d.procs["planner"].returncode == 1, d.log("planner")[-2000:]
        s = json.loads(d.summary.read_text())
        assert not s["completed"] and "lost" in s["failure"]
        assert d.procs["link"].poll() is None, d.log("link")[-2000:]
        for name in ("planner", "link"):
            assert "Traceback" not in d.log(name), d.log(name)[-3000:]
        print(f"simulator killed: true closest approach before {closest.min():.3f} m")
    finally:
        d.close()
