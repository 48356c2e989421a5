"""The planner and the vehicle links as separate processes over zenoh on loopback.

A `gcs sim` process (six PX4-like vehicles), two `gcs link` processes each owning part of the
swarm, a `gcs start --planner-only` process, and a plain zenoh subscriber in this test. Multicast
scouting is off everywhere; every endpoint is explicit on 127.0.0.1. A goal published mid-flight
(`gcs goal`) is flown with reallocation; killing one link process marks its vehicles lost on the
bus and the others re-form and finish.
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

import yaml
import zenoh

from gcs.bus.session import SessionOptions, open_session
from tests.support.net import free_tcp_port, free_udp_range

ROOT = Path(__file__).resolve().parents[2]
IDS = ["a", "b", "c", "d", "e", "f"]


def _gcs(*args: str, log: Path) -> subprocess.Popen:
    return subprocess.Popen(
        [sys.executable, "-m", "gcs.cli.main", *args], cwd=ROOT,
        stdout=log.open("w"), stderr=subprocess.STDOUT,
        env={**os.environ, "PYTHONUNBUFFERED": "1"},
    )


def test_planner_links_and_sim_in_separate_processes(tmp_path: Path) -> None:
    ports = free_udp_range(len(IDS))
    mission = {
        "name": "mp",
        "vehicles": [
            {"id": vid, "link": f"udpin://127.0.0.1:{port}", "system_id": k + 1,
             "start": [0.8 + 0.6 * (k % 3), 0.8 + 0.6 * (k // 3), 0.0]}
            for k, (vid, port) in enumerate(zip(IDS, ports, strict=True))
        ],
        "formation": {"shape": "arrow", "spacing": 0.6, "altitude": 1.0},
        "gains": {"delta": 0.004, "safety_priority": True},
        # link2 serves e, f without a (the anchor): they are placed from their GPS_GLOBAL_ORIGIN
        # relative to the datum (gcs sim --mission uses it as its simulated world's origin).
        "arena": {"size": [7.0, 6.0, 2.0], "wall_influence": 0.4,
                  "datum": {"lat": 47.397742, "lon": 8.545594, "alt": 488.0}},
        "goals": {"points": [[5.5, 1.5, 1.0]], "tolerance": 0.3, "timeout_s": 90},
        "timeouts": {"connect_s": 60, "vehicle_lost_s": 1.0, "takeoff_s": 30},
    }
    mfile = tmp_path / "mp.yaml"
    mfile.write_text(yaml.safe_dump(mission))
    zport = free_tcp_port()
    endpoint = f"tcp/127.0.0.1:{zport}"
    summary = tmp_path / "summary.json"
    procs: dict[str, subprocess.Popen] = {}
    seen_states: set[str] = set()
    events: list[dict] = []
    statuses: list[dict] = []
    lock = threading.Lock()
    killed: list[str] = []

    def on_state(sample: zenoh.Sample) -> None:
        with lock:
            seen_states.add(str(sample.key_expr).split("/")[-2])

    def on_event(sample: zenoh.Sample) -> None:
        with lock:
            events.append(json.loads(sample.payload.to_bytes()))

    def on_status(sample: zenoh.Sample) -> None:
        with lock:
            statuses.append(json.loads(sample.payload.to_bytes()))

    def wait_for(cond, timeout_s: float, what: str) -> None:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            with lock:
                if cond():
                    return
            for name, p in procs.items():
                assert p.poll() is None or name in ("planner", *killed), (
                    f"{name} exited: {(tmp_path / (name + '.log')).read_text()[-2000:]}")
            time.sleep(0.1)
        logs = {n: (tmp_path / (n + ".log")).read_text()[-1500:] for n in procs}
        raise AssertionError(f"timed out waiting for {what}; logs: {logs}")

    session = None
    try:
        procs["planner"] = _gcs("start", "--mission", str(mfile), "--planner-only", "-q",
                                "--listen", endpoint, "--summary", str(summary),
                                log=tmp_path / "planner.log")
        session = open_session(SessionOptions(connect=(endpoint,), mode="client",
                                              overrides=(("connect/timeout_ms", "60000"),)))
        subs = [session.declare_subscriber("swarm/mp/vehicle/*/state", on_state),
                session.declare_subscriber("swarm/mp/events", on_event),
                session.declare_subscriber("swarm/mp/status", on_status)]
        procs["sim"] = _gcs("sim", "--mission", str(mfile), "--gcs-port", str(ports[0]),
                            "--local-port", "0", log=tmp_path / "sim.log")
        procs["link1"] = _gcs("link", "--mission", str(mfile), "--vehicles", "a,b,c,d",
                              "--name", "link1", "--connect", endpoint,
                              log=tmp_path / "link1.log")
        procs["link2"] = _gcs("link", "--mission", str(mfile), "--vehicles", "e,f",
                              "--name", "link2", "--connect", endpoint,
                              log=tmp_path / "link2.log")
        # A plain subscriber receives every vehicle's state.
        wait_for(lambda: seen_states >= set(IDS), 90, "state of every vehicle")
        wait_for(lambda: statuses and statuses[-1]["phase"] == "goals"
                 and statuses[-1]["allocation"], 90, "the goals phase")
        with lock:
            before = dict(statuses[-1]["allocation"])
        # The sudden target change: a goal behind the swarm, sent by the CLI.
        goal = subprocess.run(
            [sys.executable, "-m", "gcs.cli.main", "goal", "--mission", str(mfile),
             "--connect", endpoint, "1.5", "4.5", "1.0"],
            capture_output=True, text=True, timeout=60, cwd=ROOT)
        assert goal.returncode == 0, goal.stderr
        wait_for(lambda: statuses[-1]["goal"] == [1.5, 4.5, 1.0], 30, "the new goal")
        wait_for(lambda: statuses[-1]["allocation"] != before, 30, "a reallocation")
        # gcs watch shows the swarm as it flies.
        watch = subprocess.run(
            [sys.executable, "-m", "gcs.cli.main", "watch", "--mission", str(mfile), "--connect",
             endpoint, "--duration", "3", "--plain"],
            capture_output=True, text=True, timeout=60, cwd=ROOT)
        assert watch.returncode == 0, watch.stderr
        for vid in IDS:
            assert vid in watch.stdout
        assert "phase=goals" in watch.stdout
        # Kill one link process: its vehicles are lost on the bus, the rest re-form.
        killed.append("link2")
        procs["link2"].send_signal(signal.SIGKILL)
        wait_for(lambda: {e.get("vehicle_id") for e in events
                          if e.get("event") == "vehicle_lost"} >= {"e", "f"}, 30,
                 "vehicle_lost events for e and f")
        wait_for(lambda: procs["planner"].poll() is not None, 150, "the planner to finish")
        # The live goal replaced the mission's only goal and everything flown was reached, but
        # e and f were last heard in the air, armed (their link process is dead): not completed,
        # and the summary says who and how they ended (exit status 1: aborted).
        assert procs["planner"].returncode == 1, (tmp_path / "planner.log").read_text()[-3000:]
        s = json.loads(summary.read_text())
        assert not s["completed"] and s["outcome"] == "not all landed"
        assert {v for v, f in s["vehicles_final"].items() if f.get("lost")} == {"e", "f"}
        assert s["goals_reached"] == 0 and s["mission_goals_skipped"] == 1
        (live,) = s["live_goals"]
        assert live["accepted"] and live["reached"] and live["sender"]
        assert sorted(s["vehicles_lost"]) == ["e", "f"]
    finally:
        if session is not None:
            for sub in subs:
                sub.undeclare()
            session.close()
        for p in procs.values():
            if p.poll() is None:
                p.send_signal(signal.SIGINT)
        for p in procs.values():
            try:
                p.wait(20)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait(10)
