"""Scale-out through a router, as separate processes on loopback (docs/scaleout.md).

- ``gcs router`` on TLS (the shipped router-tls-scaleout.json5 with mutual TLS on, test
  certificates), two ``gcs sim`` and two ``gcs link`` shards of one mission file and ``gcs start
  --planner-only``, every one a TLS client of the router (client-mtls-scaleout.json5): the
  mission flies to completion and ``gcs watch`` and ``gcs web`` through the router show every
  vehicle.
- heavy: missions/swarm1000.yaml (on free ports), 1000 vehicles in 4 sim + 4 link shards and
  one planner through a plain-TCP ``gcs router``, at 10 Hz, to completion, safe, all 1000
  watched and shown by ``gcs web``; and 500 vehicles in 2 shards the same way. The
  simulators run at a lower CPU priority (:data:`tests.support.scaleout.SIM_NICE`): they stand
  in for the autopilots' own processors.
- the shard syntax and the router's one-line errors (no flight).
"""

from __future__ import annotations

import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from gcs.cli.main import main
from gcs.mission import load_mission
from tests.support.net import free_tcp_port, free_udp_range
from tests.support.scaleout import (
    LARGE_SWARM_PARAMS,
    ROOT,
    fly,
    make_swarm,
    shard_slices,
    step_periods,
)
from tests.support.zenoh_security import EXAMPLES, make_pki

SWARM1000 = ROOT / "missions" / "swarm1000.yaml"


def _tls_files(tmp: Path, port: int) -> tuple[Path, Path]:
    """The shipped scale-out router and mTLS client files on loopback, certificates in
    ``tmp/pki`` (the only edits: paths, endpoints, mTLS on)."""
    pki = tmp / "pki"
    pki.mkdir()
    make_pki(pki, ("router", "link-1"))
    router = (EXAMPLES / "router-tls-scaleout.json5").read_text()
    router = (router.replace("/etc/swarm/pki/", f"{pki}/")
              .replace('"tls/0.0.0.0:7447", "tcp/127.0.0.1:7448"', f'"tls/127.0.0.1:{port}"')
              .replace("enable_mtls: false", "enable_mtls: true"))
    client = (EXAMPLES / "client-mtls-scaleout.json5").read_text()
    client = (client.replace("/etc/swarm/pki/", f"{pki}/")
              .replace("tls/planner.example:7447", f"tls/localhost:{port}"))
    assert f"{pki}/router.key" in router and f"tls/localhost:{port}" in client
    (tmp / "router.json5").write_text(router)
    (tmp / "client.json5").write_text(client)
    return tmp / "router.json5", tmp / "client.json5"


@pytest.mark.skipif(shutil.which("openssl") is None, reason="needs openssl for certificates")
def test_two_shards_fly_through_a_tls_router(tmp_path: Path) -> None:
    ports = free_udp_range(2)
    text = make_swarm().swarm_mission(8, 2, ports[0], columns=4, name="scale8")
    mission = tmp_path / "scale8.yaml"
    mission.write_text(text)
    router, client = _tls_files(tmp_path, free_tcp_port())
    bus = ("--zenoh-config", str(client))
    f = fly(tmp_path, mission, shard_slices(8, 2), router=("--zenoh-config", str(router)),
            bus=bus, timeout_s=150, watch_s=6, web_port=free_tcp_port())
    assert f.returncode == 0, (f.summary, f.tails())
    assert f.summary["completed"] and f.summary["safe"], f.summary
    assert f.watched_vehicles() == {f"uav{k}" for k in range(1, 9)}, f.watch[-2000:]
    assert f.web_vehicles == {f"uav{k}" for k in range(1, 9)}, f.tail("web")
    assert step_periods(f.log, "goals")
    # Each link process served its own shard, and nothing else.
    assert "serving uav1, uav2, uav3, uav4 " in f.tail("link0")
    assert "serving uav5, uav6, uav7, uav8 " in f.tail("link1")


@pytest.mark.heavy
@pytest.mark.timeout(1200)  # above fly()'s own 900 s (the suite's 600 s stopped it mid-landing)
def test_a_thousand_vehicles_in_four_shards_through_a_router(tmp_path: Path) -> None:
    """Issue 13's swarm on this 2-core machine: 1000 vehicles in 4 sim + 4 link shards, one
    planner, a router and ``gcs web`` beside them, flown at 10 Hz to completion, safe (the
    rate sustained is bench_scaleout's to measure: printed here, not asserted)."""
    ms = make_swarm()
    assert SWARM1000.read_text() == ms.swarm_mission(), "regenerate missions/swarm1000.yaml"
    ports = free_udp_range(4)
    mission = tmp_path / "swarm1000.yaml"
    mission.write_text(ms.swarm_mission(base_port=ports[0]))
    endpoint = f"tcp/127.0.0.1:{free_tcp_port()}"
    f = fly(tmp_path, mission, shard_slices(1000, 4), router=("--listen", endpoint),
            bus=("--connect", endpoint), timeout_s=900, watch_s=20,
            sim_args=("--physics-hz", "50", *LARGE_SWARM_PARAMS), web_port=free_tcp_port())
    periods = sorted(step_periods(f.log, "goals"))
    if periods:
        print(f"\ngoal phase step period p50 {periods[len(periods) // 2] * 1e3:.0f} ms, "
              f"p99 {periods[int(0.99 * (len(periods) - 1))] * 1e3:.0f} ms; CPU s {f.cpu_s}")
    assert f.returncode == 0, (f.summary, f.tails())
    assert f.summary["completed"] and f.summary["safe"], f.summary
    # swarm1000.yaml lets lost vehicles rejoin: a shard that stalls for 2 s on the loaded
    # machine is lost and comes back (one bench run in three); printed, not asserted.
    print(f"vehicles lost (and back): {len(f.summary['vehicles_lost'])}")
    assert len(f.watched_vehicles()) == 1000, sorted(f.watched_vehicles())[:5]
    assert len(f.web_vehicles) == 1000, (len(f.web_vehicles), f.tail("web"))


def test_the_shipped_swarm1000_has_four_shards_of_250_on_their_own_ports() -> None:
    m = load_mission(SWARM1000)
    vehicles = m.vehicle_list()
    assert len(vehicles) == 1000
    for k, part in enumerate(shard_slices(1000, 4)):
        lo, hi = (int(x.removeprefix("uav")) for x in part.split(".."))
        shard = vehicles[lo - 1:hi]
        assert {v.link for v in shard} == {f"udpin://127.0.0.1:{14600 + k}"}
        assert [v.system_id for v in shard] == list(range(1, 251))
    assert m.control.rate_hz == 10


def test_shard_mistakes_are_one_line(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["link", "--mission", str(SWARM1000), "--vehicles", "uav990..uav1200,uav0,x"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "uav0, x not in the mission" in err, err
    assert main(["sim", "--mission", str(SWARM1000), "--vehicles", "uav2000..uav2100"]) == 2
    err = capsys.readouterr().err.strip()
    assert "uav2000..uav2100 names no vehicle" in err and "swarm1000.yaml" in err, err
    assert main(["sim", "--vehicles", "uav1..uav3"]) == 2
    assert "needs --mission" in capsys.readouterr().err


def test_router_errors_are_one_line() -> None:
    port = free_tcp_port()

    def router(*args: str, timeout: float = 20) -> subprocess.CompletedProcess[str]:
        return subprocess.run([sys.executable, "-m", "gcs.cli.main", "router", *args], cwd=ROOT,
                              capture_output=True, text=True, timeout=timeout)

    held = subprocess.Popen([sys.executable, "-m", "gcs.cli.main", "router", "--listen",
                             f"tcp/127.0.0.1:{port}"], cwd=ROOT, stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, text=True)
    try:
        assert held.stdout is not None
        first = held.stdout.readline()
        assert f"listening on tcp/127.0.0.1:{port}" in first, first
        taken = router("--listen", f"tcp/127.0.0.1:{port}")
        assert taken.returncode == 2
        assert taken.stderr.strip() == (f"gcs: tcp/127.0.0.1:{port} is already in use (another "
                                        "gcs router, gcs start or zenohd?): choose another "
                                        "port with --listen")
    finally:
        held.terminate()
        held.wait(timeout=15)
    bad = router("--listen", "foo/127.0.0.1:1")
    assert bad.returncode == 2 and bad.stderr.count("\n") == 1
    assert "bad --listen endpoint" in bad.stderr and "tcp/HOST:PORT" in bad.stderr


@pytest.mark.heavy
@pytest.mark.timeout(900)  # above fly()'s own 600 s
def test_five_hundred_vehicles_in_two_shards_through_a_router(tmp_path: Path) -> None:
    """What this 2-core machine sustains (README, scale-out): 500 vehicles in 2 sim + 2 link
    shards through a router complete safely, none lost (the rate they fly at is
    bench_scaleout's to measure: it is printed here, not asserted)."""
    ms = make_swarm()
    ports = free_udp_range(2)
    mission = tmp_path / "swarm500.yaml"
    mission.write_text(ms.swarm_mission(500, 2, ports[0], name="scale500"))
    endpoint = f"tcp/127.0.0.1:{free_tcp_port()}"
    f = fly(tmp_path, mission, shard_slices(500, 2), router=("--listen", endpoint),
            bus=("--connect", endpoint), timeout_s=600, watch_s=20,
            sim_args=("--physics-hz", "50", *LARGE_SWARM_PARAMS))
    assert f.returncode == 0, (f.summary, f.tails())
    assert f.summary["completed"] and f.summary["safe"], f.summary
    assert not f.summary["vehicles_lost"], f.summary["vehicles_lost"][:10]
    periods = sorted(step_periods(f.log, "goals"))
    assert periods, "no goal-phase step in the log"
    print(f"\n500 vehicles: goal phase step period p50 "
          f"{periods[len(periods) // 2] * 1e3:.0f} ms; CPU s {f.cpu_s}")
    assert len(f.watched_vehicles()) == 500, sorted(f.watched_vehicles())[:5]
