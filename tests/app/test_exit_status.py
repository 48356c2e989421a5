"""The exit status of ``gcs start`` tells success, refusal, abort, an operator's land and Ctrl-C
apart, through real runs on simulated vehicles (``missions/short.yaml`` cut to one goal):

- a completed run exits 0, and its plain display (stderr is not a terminal) counts nobody "in
  formation" before take-off and never prints ``None``;
- a vehicle that falls silent mid-flight and is never heard again ends "lost in the air, armed":
  not "completed", exit 1, and the summary names it;
- ``gcs land`` from another process before the last goal: exit 5, "landed before the last goal";
- a preflight refusal (a `gcs sim` vehicle 1.5 m from its mission start): exit 4, nothing armed;
- Ctrl-C (SIGINT to the process): the summary is printed, exit 130;
- a missing mission file: exit 2.
(An unsafe run exits 3: tests/app/test_safety_missions.py, in fast time.)
"""

from __future__ import annotations

import asyncio
import json
import os
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable
from pathlib import Path

import pytest
import yaml

from gcs.app.service import ServiceOptions, run_service
from gcs.cli.common import ExitCode, mission_exit
from gcs.cli.display import print_summary
from gcs.cli.main import main
from gcs.mission import parse_mission
from gcs.mission.status import Phase
from tests.support.net import free_tcp_port, free_udp_range

pytestmark = pytest.mark.timeout(180)

ROOT = Path(__file__).resolve().parents[2]
SHORT = ROOT / "missions" / "short.yaml"


def _one_goal(tmp: Path, **changes: object) -> Path:
    """missions/short.yaml with its first goal only (about 15 s of flight)."""
    spec = yaml.safe_load(SHORT.read_text())
    spec["goals"]["points"] = spec["goals"]["points"][:1]
    spec.update(changes)
    path = tmp / "one_goal.yaml"
    path.write_text(yaml.safe_dump(spec))
    return path


def _default_sigint() -> None:
    # A background job may have SIGINT ignored, and exec keeps it so: hear it as a terminal would.
    signal.signal(signal.SIGINT, signal.SIG_DFL)


class _Process:
    """A ``gcs`` subprocess whose stderr lines are collected as they come."""

    def __init__(self, *args: str) -> None:
        self.lines: list[str] = []
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "gcs.cli.main", *args], cwd=ROOT, text=True,
            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, preexec_fn=_default_sigint,
            env={**os.environ, "PYTHONUNBUFFERED": "1"})
        self._reader = threading.Thread(target=self._read, daemon=True)
        self._reader.start()

    def _read(self) -> None:
        assert self.proc.stderr is not None
        for line in self.proc.stderr:
            self.lines.append(line.rstrip("\n"))

    @property
    def text(self) -> str:
        return "\n".join(self.lines)

    def wait_for(self, what: str, check: Callable[[], bool], timeout_s: float) -> None:
        deadline = time.monotonic() + timeout_s
        while not check():
            if self.proc.poll() is not None or time.monotonic() > deadline:
                raise AssertionError(f"no {what} (exit {self.proc.poll()}):\n{self.text[-3000:]}")
            time.sleep(0.05)

    def saw(self, words: str) -> Callable[[], bool]:
        return lambda: any(words in line for line in self.lines)

    def finish(self, timeout_s: float) -> int:
        try:
            code = self.proc.wait(timeout=timeout_s)
        finally:
            if self.proc.poll() is None:
                self.proc.kill()
                self.proc.wait()
        self._reader.join(timeout=10)
        return code


def test_a_completed_run_exits_0_with_counts_that_mean_what_they_say(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    summary = tmp_path / "s.json"
    rc = main(["start", "--mission", str(_one_goal(tmp_path)), "--sim", "--no-listen",
               "--no-web", "--summary", str(summary)])
    err = capsys.readouterr().err
    assert rc == ExitCode.OK, err[-3000:]
    s = json.loads(summary.read_text())
    assert s["completed"] and s["outcome"] == "completed"
    lines = err.splitlines()
    assert lines[0] == "gcs start: short, 4 vehicles"
    connect = next(line for line in lines if "phase connect;" in line)
    assert "vehicles 0/4 connected;" in connect and "in formation" not in connect
    arming = next(line for line in lines if "phase arm;" in line)
    assert "in formation" not in arming
    flying = [line for line in lines if "phase goals;" in line]
    assert any("4/4 connected, 4 in formation" in line for line in flying)
    assert any("separation 0." in line and "(limit 0.2 m)" in line for line in flying)
    assert any("obstacle 0." in line and "(margin 0.1 m)" in line for line in flying)
    done = next(line for line in lines if "phase done;" in line)
    assert "4/4 landed and disarmed" in done and "mission complete" in done
    assert "4/4 landed and disarmed" in err.split("mission summary", 1)[1]
    assert "None" not in err


def test_a_vehicle_lost_in_the_air_is_not_a_completed_run(tmp_path: Path) -> None:
    spec = yaml.safe_load(_one_goal(tmp_path).read_text())
    box: dict = {}

    def on_status(st) -> None:
        host = box.get("host")
        if (st.phase == Phase.GOALS and host is not None and "silenced" not in box
                and st.formation_error_m is not None):
            box["silenced"] = True
            host.silence("c")  # for good: killed, as far as the service can tell

    s = asyncio.run(asyncio.wait_for(run_service(parse_mission(spec), ServiceOptions(
        on_status=on_status, on_simhost=lambda h: box.setdefault("host", h))), 150))
    assert box.get("silenced")
    assert s.goals_reached == s.goals_total == 1  # the others flew on...
    assert not s.completed and s.outcome == "not all landed"  # ...but c was left in the air
    assert mission_exit(s.completed, s.safe, s.outcome) == ExitCode.ABORTED
    c = s.vehicles_final["c"] if s.vehicles_final else None
    assert c is not None and c.lost and c.armed and c.landed == "in_air"
    assert c.silent_s is not None and c.silent_s > 1.0
    assert all(s.vehicles_final[v].down for v in ("a", "b", "d"))
    from io import StringIO

    from rich.console import Console

    console = Console(record=True, width=300, file=StringIO())
    print_summary(s, console=console)
    text = console.export_text()
    assert "3/4 landed and disarmed; c (lost in the air, armed, last heard " in text
    assert "None" not in text


def test_an_operators_land_exits_5(tmp_path: Path) -> None:
    mission = _one_goal(tmp_path)
    endpoint = f"tcp/127.0.0.1:{free_tcp_port()}"
    summary = tmp_path / "s.json"
    start = _Process("start", "--mission", str(mission), "--sim", "--no-web", "--listen",
                     endpoint, "--summary", str(summary))
    try:
        start.wait_for("goals phase", start.saw("phase goals;"), 120)
        land = subprocess.run([sys.executable, "-m", "gcs.cli.main", "land", "--mission",
                               str(mission), "--connect", endpoint], cwd=ROOT,
                              capture_output=True, text=True, timeout=60)
        assert land.returncode == 0, land.stderr
        code = start.finish(120)
    finally:
        if start.proc.poll() is None:
            start.proc.kill()
    assert code == ExitCode.ON_REQUEST == 5, start.text[-3000:]
    s = json.loads(summary.read_text())
    assert s["outcome"] == "landed before the last goal" and not s["completed"]
    assert all(v["armed"] is False for v in s["vehicles_final"].values())
    assert "land_requested: landing before the last goal" in start.text, start.text[-4000:]
    assert "an operator asked" in start.text
    assert "None" not in start.text


def test_a_preflight_refusal_exits_4_and_nothing_arms(tmp_path: Path) -> None:
    ports = free_udp_range(4)
    spec = yaml.safe_load(_one_goal(tmp_path).read_text())
    spec["name"] = "refused"
    for k, (v, port) in enumerate(zip(spec["vehicles"], ports, strict=True)):
        v["link"] = f"udpin://127.0.0.1:{port}"
        v["system_id"] = k + 1
    spec["timeouts"]["connect_s"] = 30
    mission = tmp_path / "refused.yaml"
    mission.write_text(yaml.safe_dump(spec))
    spec["vehicles"][2]["start"][0] += 1.5  # where the simulator really puts c
    truth = tmp_path / "truth.yaml"
    truth.write_text(yaml.safe_dump(spec))
    sim = subprocess.Popen([sys.executable, "-m", "gcs.cli.main", "sim", "--mission", str(truth),
                            "--gcs-port", str(ports[0]), "--local-port", "0"], cwd=ROOT,
                           stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    summary = tmp_path / "s.json"
    try:
        start = _Process("start", "--mission", str(mission), "--no-listen", "--no-web",
                         "--summary", str(summary))
        code = start.finish(120)
    finally:
        sim.terminate()
        try:
            sim.wait(timeout=20)
        except subprocess.TimeoutExpired:
            sim.kill()
            sim.wait()
    assert code == ExitCode.REFUSED == 4, start.text[-3000:]
    s = json.loads(summary.read_text())
    assert s["outcome"] == "refused" and s["failure"].startswith("preflight: ")
    assert "c is believed at" in s["failure"] and "1.50 m from its start" in s["failure"]
    assert all(v["armed"] is False for v in s["vehicles_final"].values())
    assert "phase arm;" not in start.text and "phase takeoff;" not in start.text
    assert "None" not in start.text


def test_ctrl_c_prints_the_summary_and_exits_130(tmp_path: Path) -> None:
    summary = tmp_path / "s.json"
    start = _Process("start", "--mission", str(_one_goal(tmp_path)), "--sim", "--no-listen",
                     "--no-web", "--summary", str(summary))
    try:
        start.wait_for("take-off", start.saw("phase takeoff;"), 120)
        start.proc.send_signal(signal.SIGINT)
        code = start.finish(90)
    finally:
        if start.proc.poll() is None:
            start.proc.kill()
    assert code == ExitCode.INTERRUPTED == 130, start.text[-3000:]
    after = start.text.split("mission summary", 1)
    assert len(after) == 2, start.text[-3000:]
    assert "yes: Ctrl-C; every vehicle was told to land" in after[1]
    assert "interrupted: Ctrl-C or SIGTERM" in after[1]
    assert f"gcs: interrupted; every vehicle was told to land; summary in {summary}" in after[1]
    assert "Traceback" not in start.text and "None" not in start.text
    s = json.loads(summary.read_text())
    assert s["interrupted"] is True and s["outcome"] == "interrupted"


def test_a_missing_mission_file_exits_2(tmp_path: Path,
                                        capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["start", "--mission", str(tmp_path / "nope.yaml")]) == ExitCode.USER_ERROR
    err = capsys.readouterr().err
    assert err.startswith("gcs: ") and err.count("\n") == 1 and "nope.yaml" in err
