"""Where the bus listens: `gcs start` on loopback by default, the other commands connect there,
other interfaces only when asked, and a taken port is one line (and not a failed mission when
nobody asked for that port)."""

from __future__ import annotations

import contextlib
import json
import signal
import socket
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path

import pytest

from gcs.app.service import ServiceOptions, open_bus
from gcs.bus.session import LOCAL_ENDPOINT, EndpointInUse, SessionOptions, listen_locators
from gcs.cli import service_commands
from gcs.cli.commands.live import session_options
from gcs.cli.common import UserError
from gcs.cli.main import _parser, main
from tests.support.aio import run
from tests.support.bus import ADMIN

pytestmark = pytest.mark.timeout(120)

ROOT = Path(__file__).resolve().parents[2]
SHORT = ROOT / "missions" / "short.yaml"


def _opts(*argv: str, default: str = "connect") -> SessionOptions:
    return session_options(_parser().parse_args(list(argv)), 5.0, default=default)


@pytest.fixture
def taken_port() -> Iterator[int]:
    """A loopback TCP port someone else listens on."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        s.listen()
        yield int(s.getsockname()[1])


def test_start_listens_on_loopback_and_the_tools_connect_there() -> None:
    assert LOCAL_ENDPOINT == service_commands.LOCAL_ENDPOINT == "tcp/127.0.0.1:7447"
    start = _opts("start", "--mission", "m.yaml", default="listen")
    assert (start.listen, start.connect, start.mode) == ((LOCAL_ENDPOINT,), (), None)
    for argv in (
        ["status"],
        ["watch"],
        ["land"],
        ["goal", "1", "2", "1"],
        ["link", "--mission", "m.yaml"],
    ):
        tool = _opts(*argv)
        assert (tool.connect, tool.listen, tool.mode) == ((LOCAL_ENDPOINT,), (), "client"), argv


def test_other_interfaces_only_when_asked() -> None:
    start = _opts("start", "--mission", "m", "--listen", "tcp/0.0.0.0:7447", default="listen")
    assert start.listen == ("tcp/0.0.0.0:7447",)
    remote = _opts("status", "--connect", "tcp/10.0.0.2:7447")
    assert remote.connect == ("tcp/10.0.0.2:7447",)
    # A configuration file is used as written: no endpoint is added to it.
    f = _opts("start", "--mission", "m", "--zenoh-config", "z.json5", default="listen")
    assert (f.listen, f.connect) == ((), ())
    inside = _opts("start", "--mission", "m", "--no-listen", default="listen")
    assert inside.embedded
    with pytest.raises(UserError, match="--no-listen"):
        _opts(
            "start",
            "--mission",
            "m",
            "--no-listen",
            "--listen",
            "tcp/127.0.0.1:1",
            default="listen",
        )


def test_a_taken_default_port_does_not_stop_the_mission(taken_port: int) -> None:
    endpoint = f"tcp/127.0.0.1:{taken_port}"
    said: list[str] = []

    async def main_() -> None:
        bus = SessionOptions(listen=(endpoint,), overrides=ADMIN)
        session = await open_bus(
            ServiceOptions(bus=bus, listen_optional=True, on_notice=said.append)
        )
        try:
            assert listen_locators(session) == []  # the bus stayed inside the process
        finally:
            session.close()
        with pytest.raises(EndpointInUse) as exc:  # asked for: an error
            await open_bus(ServiceOptions(bus=bus))
        assert exc.value.endpoint == endpoint

    run(main_())
    assert len(said) == 1 and "\n" not in said[0]
    assert endpoint in said[0] and "--listen tcp/127.0.0.1:PORT" in said[0]


@pytest.mark.parametrize("extra", [[], ["--planner-only"]])
def test_a_taken_port_asked_for_is_one_line(
    taken_port: int, extra: list[str], capsys: pytest.CaptureFixture[str]
) -> None:
    rc = main(
        ["start", "--mission", str(SHORT), "-q", "--listen", f"tcp/127.0.0.1:{taken_port}", *extra]
    )
    err = capsys.readouterr().err
    assert rc == 2 and err.count("\n") == 1 and "Traceback" not in err
    assert err.startswith(f"gcs: tcp/127.0.0.1:{taken_port} is already in use")
    assert "--listen tcp/127.0.0.1:PORT" in err


def test_a_tool_with_nobody_listening_is_one_line(capsys: pytest.CaptureFixture[str]) -> None:
    with socket.socket() as s:  # a port nobody listens on (bound, never listening)
        s.bind(("127.0.0.1", 0))
        ep = f"tcp/127.0.0.1:{s.getsockname()[1]}"
        rc = main(["status", "--connect", ep])
    err = capsys.readouterr().err
    assert rc == 2 and err == (
        f"gcs: cannot reach {ep}: nothing answers there (is gcs start "
        "running and listening on it?)\n"
    )


def _port_free(port: int) -> bool:
    with socket.socket() as s:
        try:
            s.bind(("127.0.0.1", port))
        except OSError:
            return False
    return True


GCS = [sys.executable, "-m", "gcs.cli.main"]


@contextlib.contextmanager
def _plain_gcs_start() -> Iterator[subprocess.Popen[str]]:
    """A plain `gcs start` of missions/short.yaml on the real default port, stopped (SIGINT,
    then kill) at the end; the test is skipped when port 7447 is taken before or meanwhile."""
    if not _port_free(7447):
        pytest.skip("port 7447 is taken on this host")
    planner = subprocess.Popen(
        [*GCS, "start", "--mission", str(SHORT), "--planner-only", "--no-web", "-q"],
        cwd=ROOT,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        yield planner
    finally:
        planner.send_signal(signal.SIGINT)
        try:
            planner.wait(timeout=30)
        except subprocess.TimeoutExpired:
            planner.kill()
            planner.wait()


def _skip_if_port_taken_meanwhile(planner: subprocess.Popen[str]) -> None:
    if planner.poll() is not None and "already in use" in (planner.stderr.read() or ""):
        pytest.skip("port 7447 was taken meanwhile")


def test_gcs_status_reaches_gcs_start_with_no_flags() -> None:
    """`gcs status` with no flag at all finds a plain `gcs start` of any mission (here
    "short", not "default") on the real default port (skipped when something else holds it,
    e.g. a concurrent run)."""
    with _plain_gcs_start() as planner:
        status = None
        for _ in range(20):  # the planner needs a moment to start listening
            p = subprocess.run([*GCS, "status"], cwd=ROOT, capture_output=True, text=True,
                               timeout=60)
            if p.returncode == 0:
                status = json.loads(p.stdout)
                break
            if planner.poll() is not None:
                break
        _skip_if_port_taken_meanwhile(planner)
        assert status is not None, p.stderr
        assert status["mission"] == "short" and status["phase"] == "connect"


def test_gcs_watch_sees_gcs_start_with_no_flags() -> None:
    """The watch counterpart of the test above: `gcs watch` with no bus flag shows a plain
    `gcs start`'s status (skipped when port 7447 is taken, e.g. by a concurrent run)."""
    with _plain_gcs_start() as planner:
        seen = None
        for _ in range(10):  # the planner needs a moment to start listening
            p = subprocess.run([*GCS, "watch", "--duration", "2", "--plain"], cwd=ROOT,
                               capture_output=True, text=True, timeout=60)
            if "status mission=short" in p.stdout:
                seen = p.stdout
                break
            if planner.poll() is not None:
                break
        _skip_if_port_taken_meanwhile(planner)
        assert seen is not None, (p.returncode, p.stdout[-2000:], p.stderr[-2000:])
        assert p.returncode == 0 and "status mission=short phase=connect" in seen
