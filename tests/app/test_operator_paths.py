"""The operator's paths with real processes: ``gcs goal`` against a running ``gcs start``, and
Ctrl-C (SIGINT) during ``gcs start`` and ``gcs simulate``.

One ``gcs start`` (``missions/short.yaml`` with four goals, on simulated PX4-like vehicles, the
bus listening on a free loopback port) takes a good goal from ``gcs goal`` while the swarm takes
off, which replaces the mission's first goal; then five goals the mission's load checks would
refuse (one from ``gcs goal``, four by the same query from the test), and ``gcs goal`` asks a
key no planner serves. Once the swarm has reached the good goal, SIGINT: everyone lands, the
summary is written with ``interrupted: true`` and lists the six live goals the planner heard, and
the exit status is 130.
"""

from __future__ import annotations

import asyncio
import json
import signal
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path

import pytest
import yaml

from gcs.bus.clients import StatusUnavailable, query_status, submit_goal
from gcs.bus.keys import KeySpace
from gcs.bus.schema import SwarmStatus
from gcs.bus.session import SessionOptions
from tests.support.bus import connecting_session
from tests.support.net import free_tcp_port

pytestmark = pytest.mark.timeout(240)

ROOT = Path(__file__).resolve().parents[2]
SHORT = ROOT / "missions" / "short.yaml"
ARROW = ROOT / "missions" / "arrow.yaml"
KEYS = KeySpace.for_mission("short")

# Goals of the operator, in the order the planner must have decided them, and what it says.
REFUSED = [
    (("3", "1.6", "1"), "goal [3, 1.6, 1] is inside obstacles.0"),  # the CLI's full line
    (("2", "2", "0"), "goal [2, 2, 0] is 0 m above the floor"),
    (("0", "2.5", "1"), "goal [0, 2.5, 1] is 0 m from the wall x = 0"),
    (("100", "100", "100"), "goal [100, 100, 100] is outside the arena [0, 0, 0]..[6, 5, 2]"),
    (("5.85", "2.5", "1"), "crosses the wall x = 6"),
]
GOOD = ("2", "3", "1")


def _default_sigint() -> None:
    # A shell's background job may have SIGINT ignored, and exec keeps it ignored: the child
    # must hear Ctrl-C as a terminal would deliver it.
    signal.signal(signal.SIGINT, signal.SIG_DFL)


def _gcs(*args: str, **kw: object) -> subprocess.Popen[str]:
    return subprocess.Popen(
        [sys.executable, "-m", "gcs.cli.main", *args],
        cwd=ROOT,
        text=True,
        preexec_fn=_default_sigint,
        **kw,
    )  # type: ignore[call-overload]


def _status(session: object) -> SwarmStatus | None:
    try:
        return asyncio.run(query_status(SessionOptions(), KEYS, timeout_s=1.0, session=session))  # type: ignore[arg-type]
    except StatusUnavailable:
        return None


def _poll(
    what: str,
    check: Callable[[], bool],
    timeout_s: float,
    detail: Callable[[], object] = lambda: "",
) -> None:
    deadline = time.monotonic() + timeout_s
    while not check():
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out waiting for {what} {detail()}")
        time.sleep(0.05)


def test_live_goals_are_checked_acknowledged_and_ctrl_c_writes_the_summary(tmp_path: Path) -> None:
    # missions/short.yaml with two more goals, so that the swarm is still flying the mission's
    # goals when the operator's goals have all been answered, however slow they were to start.
    mission = yaml.safe_load(SHORT.read_text())
    mission["goals"]["points"] += [[1.2, 3.6, 1.0], [4.6, 3.6, 1.0]]
    mission_path = tmp_path / "short4.yaml"
    mission_path.write_text(yaml.safe_dump(mission))
    endpoint = f"tcp/127.0.0.1:{free_tcp_port()}"
    summary_path, log_path = tmp_path / "s.json", tmp_path / "run.jsonl"
    err = (tmp_path / "start.err").open("w")
    start = _gcs(
        "start",
        "--mission",
        str(mission_path),
        "--listen",
        endpoint,
        "--summary",
        str(summary_path),
        "--log",
        str(log_path),
        stdout=err,
        stderr=err,
    )
    client = None
    try:
        client = connecting_session(endpoint)
        _poll("the planner's status", lambda: _status(client) is not None, 90)
        bus = ("--connect", endpoint, "--mission", str(mission_path))

        # The good goal first, while the swarm takes off: it replaces the first mission goal.
        good = _gcs(
            "goal",
            *GOOD,
            *bus,
            "--sender",
            "alice@ops",
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
        )
        out, stderr = good.communicate(timeout=60)
        assert good.returncode == 0, stderr
        assert out == (
            "goal [2, 3, 1] accepted by the planner on swarm/short/goal (sender alice@ops)\n"
        )

        # One refusal through the command (its sender is the default one), the others through
        # the same query in this process: a burst of Python processes on 2 cores can starve the
        # planner, and the link then rightly drops its late set points.
        (xyz, words), *others = REFUSED
        one = _gcs("goal", *xyz, *bus, stdout=subprocess.PIPE, stderr=subprocess.PIPE)
        out, stderr = one.communicate(timeout=60)
        assert one.returncode == 2 and out == "", stderr
        assert stderr == f"gcs: refused by the planner: {words}\n"
        for xyz, words in others:
            x, y, z = (float(v) for v in xyz)
            answer = asyncio.run(
                submit_goal(SessionOptions(), KEYS, x, y, z, sender="mallory", session=client)
            )
            assert not answer.accepted and words in answer.reason, answer
        nobody = _gcs(
            "goal",
            *GOOD,
            "--connect",
            endpoint,
            "--prefix",
            "swarm/nobody",
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
        )
        out, stderr = nobody.communicate(timeout=60)
        assert nobody.returncode == 2 and out == "", stderr
        assert stderr == (
            f"gcs: goal [2, 3, 1] not sent: no planner answers on "
            f"swarm/nobody/goal after 5 s (is gcs start running for this mission?"
            f" --mission or --prefix choose the key) (tried {endpoint})\n"
        )

        # Once the live goal is reached (the mission's goals again, one of them passed), Ctrl-C.
        seen: list[tuple[str, str, int | None]] = []

        def live_goal_reached() -> bool:
            st = _status(client)
            if st is not None:
                seen.append((st.phase, st.goal_source, st.goal_index))
            # A mission goal flown, one passed already: the one the live goal replaced.
            return bool(seen) and seen[-1][:2] == ("goals", "") and (seen[-1][2] or 0) >= 1

        _poll(
            "the live goal to be reached",
            live_goal_reached,
            90,
            lambda: (seen[-20:], (tmp_path / "start.err").read_text()[-2000:]),
        )
        start.send_signal(signal.SIGINT)
        assert start.wait(90) == 130
    finally:
        if client is not None:
            client.close()
        if start.poll() is None:
            start.kill()
            start.wait()
        err.close()
    stderr = (tmp_path / "start.err").read_text()
    assert "Traceback" not in stderr
    assert "mission summary" in stderr and "alice@ops" in stderr
    assert f"gcs: interrupted; every vehicle was told to land; summary in {summary_path}" in stderr

    s = json.loads(summary_path.read_text())
    assert s["interrupted"] is True and s["outcome"] == "interrupted" and not s["completed"]
    assert s["failure"] == "interrupted"
    # The first mission goal was replaced, and at most one other reached before Ctrl-C.
    assert (s["goals_total"], s["mission_goals_skipped"]) == (4, 1) and s["goals_reached"] <= 1
    yes, *no = s["live_goals"]
    assert [g["number"] for g in s["live_goals"]] == [1, 2, 3, 4, 5, 6]
    for g, (_, words) in zip(no, REFUSED, strict=True):
        assert not g["accepted"] and g["outcome"] == "refused" and words in g["reason"]
        assert g["flown_from_s"] is None
    assert "@" in no[0]["sender"] and no[0]["sender"] != "mallory"  # user@host by default
    assert {g["sender"] for g in no[1:]} == {"mallory"}
    assert yes["sender"] == "alice@ops" and yes["position"] == [2.0, 3.0, 1.0]
    assert yes["accepted"] and yes["reached"] and yes["replaced"] == "mission goal 1"
    assert yes["reached_s"] > yes["flown_from_s"] > 0
    assert s["safe"] and s["min_obstacle_distance_m"] >= 0.1
    for vid, final in s["vehicles_final"].items():
        assert final == {"armed": False, "landed": "on_ground"}, vid
    # Only the accepted goal was flown.
    events = [json.loads(line) for line in log_path.read_text().splitlines()]
    flown = [e["detail"] for e in events if e.get("type") == "event" and e.get("event") == "goal"]
    assert len(flown) == 1 and "from alice@ops" in flown[0]


def test_ctrl_c_during_gcs_simulate_writes_the_summary(tmp_path: Path) -> None:
    summary_path, log_path = tmp_path / "s.json", tmp_path / "run.jsonl"
    sim = _gcs(
        "simulate",
        "--mission",
        str(ARROW),
        "--summary",
        str(summary_path),
        "--log",
        str(log_path),
        "-q",
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
    )
    try:
        # Flying: the step log grows as it goes (the whole run writes several MB).
        _poll(
            "the simulation to fly",
            lambda: log_path.exists() and log_path.stat().st_size > 200_000,
            120,
        )
        sim.send_signal(signal.SIGINT)
        _, stderr = sim.communicate(timeout=120)
    finally:
        if sim.poll() is None:
            sim.kill()
            sim.wait()
    assert sim.returncode == 130, stderr
    assert stderr == f"gcs: interrupted; every vehicle was landed; summary in {summary_path}\n"
    s = json.loads(summary_path.read_text())
    assert s["interrupted"] is True and s["outcome"] == "interrupted" and not s["completed"]
    assert s["goals_reached"] < s["goals_total"] == 3
    assert s["safe"] and s["duration_s"] > 0
