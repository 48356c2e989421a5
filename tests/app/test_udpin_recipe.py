"""The README's three-terminal recipe, as three kinds of process: ``gcs sim --mission`` (the
vehicles), ``gcs start --mission`` on ``udpin://`` links (the service) and the bus tools
(``gcs status``, ``gcs watch``) beside them.

The shipped ``missions/udpin.yaml`` uses PX4 SITL's fixed ports (14540 + i), which other tests
and other runs on a shared machine may hold; the flight here uses a copy of it whose ports are
OS-chosen free ones (``gcs sim --gcs-port``), and the zenoh bus listens on a free port as well.
That the shipped file's ports are the ones ``gcs sim --mission`` serves is checked on its own.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from pathlib import Path

import yaml

from gcs.mission import load_mission
from sim.mavlink.swarm import port_plan
from tests.support.net import free_tcp_port, free_udp_range

ROOT = Path(__file__).resolve().parents[2]
MISSION = ROOT / "missions" / "udpin.yaml"


def _gcs(*args: str, log: Path) -> subprocess.Popen:
    return subprocess.Popen(
        [sys.executable, "-m", "gcs.cli.main", *args], cwd=ROOT,
        stdout=log.open("w"), stderr=subprocess.STDOUT,
        env={**os.environ, "PYTHONUNBUFFERED": "1"},
    )


def _run(*args: str, timeout: float = 30.0) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "gcs.cli.main", *args], cwd=ROOT,
                          capture_output=True, text=True, timeout=timeout)


def test_shipped_mission_matches_the_ports_gcs_sim_serves() -> None:
    """`gcs sim --mission missions/udpin.yaml` (default --gcs-port 14540) sends vehicle i to
    14540 + i with system id first + i: exactly the mission's links."""
    mission = load_mission(MISSION)
    vehicles = mission.vehicle_list()
    gcs_ports, _ = port_plan(len(vehicles), 14540, 14580, False)
    assert [v.link for v in vehicles] == [f"udpin://127.0.0.1:{p}" for p in gcs_ports]
    assert [v.system_id for v in vehicles] == list(range(1, len(vehicles) + 1))


def test_three_processes_fly_the_udpin_mission(tmp_path: Path) -> None:
    ports = free_udp_range(4)
    data = yaml.safe_load(MISSION.read_text())
    for v, port in zip(data["vehicles"], ports, strict=True):
        v["link"] = f"udpin://127.0.0.1:{port}"
    mission = tmp_path / "udpin.yaml"
    mission.write_text(yaml.safe_dump(data))
    endpoint = f"tcp/127.0.0.1:{free_tcp_port()}"
    summary = tmp_path / "summary.json"
    procs: dict[str, subprocess.Popen] = {}
    try:
        procs["sim"] = _gcs("sim", "--mission", str(mission), "--gcs-port", str(ports[0]),
                            "--local-port", "0", log=tmp_path / "sim.log")
        procs["start"] = _gcs("start", "--mission", str(mission), "--listen", endpoint,
                              "--summary", str(summary), "--quiet", log=tmp_path / "start.log")
        bus = ("--connect", endpoint)  # no --mission: the tools find the planner themselves
        # Terminal 3: the planner answers on the bus once it is up (bounded by the loop).
        status = None
        deadline = time.monotonic() + 45.0
        while time.monotonic() < deadline and procs["start"].poll() is None:
            status = _run("status", *bus)
            if status.returncode == 0:
                break
            time.sleep(0.5)
        assert status is not None and status.returncode == 0, (
            status and status.stderr, (tmp_path / "start.log").read_text()[-2000:])
        answer = json.loads(status.stdout)
        assert answer["type"] == "swarm_status" and answer["mission"] == "udpin"
        watch = _run("watch", *bus, "--duration", "3", "--plain")
        assert watch.returncode == 0, watch.stderr
        for vid in ("px1", "px2", "px3", "px4"):
            assert vid in watch.stdout, watch.stdout[-2000:]
        rc = procs["start"].wait(timeout=90)
        log = (tmp_path / "start.log").read_text()
        assert rc == 0, log[-3000:]
        result = json.loads(summary.read_text())
        assert result["completed"] is True and result["safe"] is True, result
        assert result["goals_reached"] == 2
    finally:
        for p in procs.values():
            if p.poll() is None:
                p.terminate()
                try:
                    p.wait(timeout=10)
                except subprocess.TimeoutExpired:
                    p.kill()
                    p.wait(timeout=10)
