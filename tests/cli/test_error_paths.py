"""Every error path of issue 12's "Errors" list: one line ``gcs: <what>; <what to do>`` on
stderr, the exit status, never a traceback. In-process (``main([...])`` with capsys) where only
the message matters, a subprocess where the process does (logging, a real pipe)."""

from __future__ import annotations

import argparse
import logging
import socket
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path

import pytest

from gcs.cli.main import BROKEN_PIPE, SHAPE_NAMES, _parser, main, version
from tests.support.net import free_udp_port

ROOT = Path(__file__).resolve().parents[2]
SHORT = ROOT / "missions" / "short.yaml"
UNWRITABLE = "/proc/gcs-no-such-folder"  # no process, not even root, can create this folder


def _gcs(*argv: str, timeout: float = 90) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "gcs.cli.main", *argv], capture_output=True,
                          text=True, timeout=timeout, cwd=ROOT)


def _one_line(err: str) -> str:
    """The single stderr line (asserting there is exactly one and no traceback)."""
    assert "Traceback" not in err, err
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert len(lines) == 1, err
    assert lines[0].startswith("gcs: "), err
    return lines[0]


def _in_process(capsys: pytest.CaptureFixture[str], *argv: str) -> tuple[int, str]:
    rc = main(list(argv))
    return rc, _one_line(capsys.readouterr().err)


# --- 1, 2: Crazyflie links that cannot connect; cflib's noise ----------------------------------

def _crazyflie_mission(tmp_path: Path, link: str) -> Path:
    path = tmp_path / "cf.yaml"
    path.write_text(f'vehicles: [{{id: cf1, link: "{link}", start: [1, 1, 0]}}]\n'
                    "goals: {points: [[3, 3, 1]]}\n")
    return path


def test_crazyflie_without_a_crazyradio(tmp_path: Path) -> None:
    mission = _crazyflie_mission(tmp_path, "radio://0/80/2M/E7E7E7E701")
    proc = _gcs("start", "--mission", str(mission), "--no-listen", "-q")
    line = _one_line(proc.stderr)
    assert proc.returncode == 2
    assert "no Crazyradio found for radio://0/80/2M/E7E7E7E701" in line
    assert "plug one in" in line and "--sim" in line


def test_crazyflie_udp_with_nothing_listening(tmp_path: Path) -> None:
    port = free_udp_port()
    mission = _crazyflie_mission(tmp_path, f"udp://127.0.0.1:{port}")
    proc = _gcs("start", "--mission", str(mission), "--no-listen", "-q")
    line = _one_line(proc.stderr)
    assert proc.returncode == 2
    assert f"nothing listens at udp://127.0.0.1:{port}" in line
    assert "check the address" in line and "--sim" in line


def test_crazyflie_udp_that_never_answers_times_out_as_a_connection_error(
        udp_taken: int) -> None:
    from links.base import CommandTimeout, LinkTarget
    from links.crazyflie import open_crazyflie
    from tests.support.aio import run

    uri = f"udp://127.0.0.1:{udp_taken}"  # bound by the fixture, never answers
    link = open_crazyflie(uri, [LinkTarget("cf1", None)], connect_timeout_s=0.3)
    with pytest.raises(ConnectionError) as info:  # what `gcs start` answers with one line
        run(link.start())
    assert isinstance(info.value, CommandTimeout)
    text = str(info.value)
    assert f"no full connection to {uri} within 0.3 s" in text and "--sim" in text
    assert "\n" not in text


def test_cflib_does_not_warn_about_its_toc_cache(caplog: pytest.LogCaptureFixture) -> None:
    from cflib.crazyflie.toccache import TocCache

    from links.crazyflie.drivers import ensure_drivers

    ensure_drivers()
    with caplog.at_level(logging.DEBUG, logger="cflib"):
        TocCache(rw_cache=None).insert(0x1234, {})
        logging.getLogger("cflib.crazyflie").error("Couldn't load link driver: x\n\nTraceback")
        logging.getLogger("cflib.crazyflie.toccache").warning("Error while parsing cache file")
    assert [r.getMessage() for r in caplog.records] == ["Error while parsing cache file"]


# --- 3: a port that is taken ------------------------------------------------------------------

@pytest.fixture
def udp_taken() -> Iterator[int]:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    try:
        yield s.getsockname()[1]
    finally:
        s.close()


@pytest.fixture
def tcp_taken() -> Iterator[int]:
    s = socket.socket()
    s.bind(("127.0.0.1", 0))
    s.listen()
    try:
        yield s.getsockname()[1]
    finally:
        s.close()


def test_sim_port_in_use_names_it_and_its_process(udp_taken: int,
                                                  capsys: pytest.CaptureFixture[str]) -> None:
    rc, line = _in_process(capsys, "sim", "-n", "2", "--local-port", str(udp_taken - 1))
    assert rc == 2
    assert f"UDP port 127.0.0.1:{udp_taken} (the simulated vehicles') is already in use" in line
    assert "pid " in line  # this test's own process holds it
    assert "--local-port" in line


def test_sim_ardupilot_tcp_port_in_use(tcp_taken: int,
                                       capsys: pytest.CaptureFixture[str]) -> None:
    rc, line = _in_process(capsys, "sim", "--autopilot", "ardupilot", "--tcp-port",
                           str(tcp_taken))
    assert rc == 2
    assert f"TCP port 127.0.0.1:{tcp_taken}" in line and "--tcp-port" in line


def test_impair_listen_port_in_use(udp_taken: int, capsys: pytest.CaptureFixture[str]) -> None:
    rc, line = _in_process(capsys, "impair", "--listen", f"127.0.0.1:{udp_taken}",
                           "--forward", f"127.0.0.1:{free_udp_port()}", "--duration", "1")
    assert rc == 2
    assert f"UDP port 127.0.0.1:{udp_taken} (gcs impair --listen) is already in use" in line
    assert "--listen HOST:PORT" in line


def test_mavlink_udpin_port_in_use(udp_taken: int, tmp_path: Path,
                                   capsys: pytest.CaptureFixture[str]) -> None:
    mission = tmp_path / "busy.yaml"
    mission.write_text(f'vehicles: [{{id: a, link: "udpin://127.0.0.1:{udp_taken}", '
                       "system_id: 1, start: [1, 1, 0]}]\ngoals: {points: [[3, 3, 1]]}\n")
    rc, line = _in_process(capsys, "start", "--mission", str(mission), "--no-listen", "-q")
    assert rc == 2
    assert f"UDP port 127.0.0.1:{udp_taken} of the link udpin://127.0.0.1:{udp_taken}" in line
    assert "already in use" in line and "another port" in line


def test_bus_endpoint_in_use(tcp_taken: int, capsys: pytest.CaptureFixture[str]) -> None:
    rc, line = _in_process(capsys, "start", "--mission", str(SHORT), "-q",
                           "--listen", f"tcp/127.0.0.1:{tcp_taken}")
    assert rc == 2
    assert f"tcp/127.0.0.1:{tcp_taken} is already in use" in line
    assert "--listen tcp/127.0.0.1:PORT" in line


# --- 4: zenoh errors without Rust source paths --------------------------------------------------

@pytest.mark.parametrize(("argv", "parts"), [
    (["--connect", "nonsense"], ["bad connect endpoint", "PROTOCOL/HOST:PORT"]),
    (["--listen", "tcp/192.0.2.1:7447"], ["Cannot assign requested address",
                                         "listen on an address of this host"]),
])
def test_zenoh_endpoint_errors_are_one_line(argv: list[str], parts: list[str],
                                            capsys: pytest.CaptureFixture[str]) -> None:
    rc, line = _in_process(capsys, "status", *argv)
    assert rc == 2
    assert ".rs:" not in line and "Message {" not in line
    for part in parts:
        assert part in line, line


@pytest.mark.parametrize(("text", "parts"), [
    ('{ mode: "pear" }', ["unknown variant `pear`", "(line 1, column 9)"]),
    ("{ mode: ", ["expected array", "(line 1, column 9)"]),
    (None, ["no such zenoh configuration file", "--zenoh-config"]),
])
def test_zenoh_config_errors_are_one_line(text: str | None, parts: list[str], tmp_path: Path,
                                          capsys: pytest.CaptureFixture[str]) -> None:
    path = tmp_path / "z.json5"
    if text is not None:
        path.write_text(text)
    rc, line = _in_process(capsys, "status", "--zenoh-config", str(path))
    assert rc == 2
    assert line.startswith(f"gcs: {path}: ")
    assert ".rs:" not in line and "Message {" not in line
    for part in parts:
        assert part in line, line


# --- 5: link URIs and system ids are checked at load: by every command -------------------------

BROKEN = ROOT / "tests" / "mission" / "missions_broken"


@pytest.mark.parametrize("argv", [
    ["simulate", "-q", "--mission"], ["sim", "--mission"], ["link", "--mission"],
    ["start", "-q", "--no-listen", "--mission"], ["status", "--mission"],
])
@pytest.mark.parametrize(("name", "part"), [
    ("50_missing_system_id.yaml", "needs the system id"),
    ("51_link_port_not_number.yaml", "expected udpin://HOST:PORT"),
])
def test_every_command_refuses_a_bad_link_at_load(argv: list[str], name: str, part: str,
                                                  capsys: pytest.CaptureFixture[str]) -> None:
    rc, line = _in_process(capsys, *argv, str(BROKEN / name))
    assert rc == 2
    assert f"{BROKEN / name}: vehicles.0" in line and part in line


# --- 6: gcs formation -----------------------------------------------------------------------

@pytest.mark.parametrize(("argv", "part"), [
    (["-n", "0"], "-n 0: a formation needs at least 1 slot"),
    (["-n", "-3"], "-n -3: a formation needs at least 1 slot"),
    (["--spacing", "0"], "--spacing 0: the closest pair's distance must be a positive"),
    (["--spacing", "nan"], "--spacing nan"),
    (["--alpha", "inf"], "--alpha inf: the heading must be a finite number"),
])
def test_formation_refuses_what_it_cannot_draw(argv: list[str], part: str,
                                               capsys: pytest.CaptureFixture[str]) -> None:
    rc, line = _in_process(capsys, "formation", *argv)
    assert rc == 2 and part in line
    assert capsys.readouterr().out == ""


def test_formation_prints_a_header_with_units(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["formation", "-n", "2"]) == 0
    out = capsys.readouterr().out.splitlines()
    assert out[0].startswith("# slot") and "x_m" in out[0] and "ENU" in out[0]
    assert len(out) == 3


def test_formation_shapes_in_the_help_are_the_shapes() -> None:
    from gcs.formation.shapes import SHAPES

    assert sorted(SHAPE_NAMES) == sorted(SHAPES)


def test_a_closed_pipe_ends_quietly() -> None:
    # 5000 slots are ~180 kB, more than a pipe holds: gcs is still writing when head exits.
    proc = subprocess.run(f"{sys.executable} -m gcs.cli.main formation -n 5000 | head -1; "
                          "echo status ${PIPESTATUS[0]} >&2", shell=True, executable="/bin/bash",
                          capture_output=True, text=True, timeout=60, cwd=ROOT)
    assert proc.stdout.startswith("# slot")
    assert "Traceback" not in proc.stderr and "BrokenPipe" not in proc.stderr
    assert proc.stderr.strip() == f"status {BROKEN_PIPE}"


# --- 7: outputs that cannot be written --------------------------------------------------------

@pytest.mark.parametrize(("argv", "part"), [
    (["simulate", "-q", "--mission", str(SHORT), "--summary", f"{UNWRITABLE}/s.json"],
     f"--summary {UNWRITABLE}/s.json: cannot create its folder {UNWRITABLE}"),
    (["simulate", "-q", "--mission", str(SHORT), "--log", f"{UNWRITABLE}/l.jsonl"],
     f"--log {UNWRITABLE}/l.jsonl: cannot create its folder"),
    (["simulate", "-q", "--batch", "2", "--out", f"{UNWRITABLE}/worst"],
     f"--out {UNWRITABLE}/worst: cannot create the folder"),
    (["simulate", "-q", "--batch", "2", "--summary", f"{UNWRITABLE}/b.json"],
     f"--summary {UNWRITABLE}/b.json"),
    (["start", "-q", "--no-listen", "--mission", str(SHORT), "--tlog", f"{UNWRITABLE}/t.tlog"],
     f"--tlog {UNWRITABLE}/t.tlog: cannot create its folder"),
    (["sim", "--trace", f"{UNWRITABLE}/t.csv"], f"--trace {UNWRITABLE}/t.csv"),
    (["formation", "--plot", f"{UNWRITABLE}/f.png"], f"--plot {UNWRITABLE}/f.png"),
])
def test_unwritable_outputs_are_named(argv: list[str], part: str,
                                      capsys: pytest.CaptureFixture[str]) -> None:
    rc, line = _in_process(capsys, *argv)
    assert rc == 2
    assert part in line and "choose another path" in line


def test_an_output_that_is_a_folder(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    rc, line = _in_process(capsys, "simulate", "-q", "--mission", str(SHORT),
                           "--summary", str(tmp_path))
    assert rc == 2 and f"--summary {tmp_path}: is a folder; give a file name" in line


def test_missing_folders_of_plots_and_batches_are_created(tmp_path: Path) -> None:
    png = tmp_path / "new" / "deeper" / "arrow.png"
    assert main(["formation", "-n", "3", "--plot", str(png)]) == 0
    assert png.stat().st_size > 0


# --- 8: help for every argument; --version ----------------------------------------------------

def _parsers(p: argparse.ArgumentParser, name: str = "gcs"
             ) -> Iterator[tuple[str, argparse.ArgumentParser]]:
    p.format_help()  # adds a SubcommandParser's late arguments
    yield name, p
    for action in p._actions:
        if isinstance(action, argparse._SubParsersAction):
            for sub_name, sub in action.choices.items():
                yield from _parsers(sub, f"{name} {sub_name}")


def test_every_argument_of_every_subcommand_has_help() -> None:
    missing = []
    count = 0
    for name, parser in _parsers(_parser()):
        for action in parser._actions:
            if isinstance(action, (argparse._HelpAction, argparse._SubParsersAction)):
                continue
            count += 1
            if not action.help or not action.help.strip():
                missing.append(f"{name} {'/'.join(action.option_strings) or action.dest}")
    assert count > 100  # the walk reached the late-added arguments too
    assert not missing, f"arguments without help: {', '.join(missing)}"


def test_version(capsys: pytest.CaptureFixture[str]) -> None:
    from importlib import metadata

    with pytest.raises(SystemExit) as info:
        main(["--version"])
    assert info.value.code == 0
    assert capsys.readouterr().out == f"gcs (swarm-gcs) {metadata.version('swarm-gcs')}\n"
    assert version() == metadata.version("swarm-gcs")

