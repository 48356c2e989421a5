"""``gcs replay``, ``gcs web`` and ``gcs start --web``: user mistakes are one line, exit 2; the
default address, when taken, is one notice and the mission flies without the page."""

from __future__ import annotations

import socket
from pathlib import Path

import pytest

from gcs.bus.keys import KeySpace
from gcs.bus.session import SessionOptions, open_session_async
from gcs.cli.main import main
from gcs.web.embed import WebOptions, serve_live
from tests.support.aio import run
from tests.web.test_web_model import MISSIONS


def _one_line(capsys: pytest.CaptureFixture[str]) -> str:
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1, err
    assert err[0].startswith("gcs: ")
    return err[0]


def test_replay_of_a_missing_log(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["replay", str(tmp_path / "none.jsonl")]) == 2
    assert "no such log file" in _one_line(capsys)


def test_replay_of_a_file_that_is_no_log(tmp_path: Path,
                                         capsys: pytest.CaptureFixture[str]) -> None:
    bad = tmp_path / "flight.tlog"
    bad.write_bytes(bytes(range(256)) * 4)
    assert main(["replay", str(bad)]) == 2
    assert str(bad) in _one_line(capsys)


def test_replay_speed_out_of_range(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["replay", str(tmp_path / "x.jsonl"), "--speed", "20"]) == 2
    assert "--speed 20: expected 0.25 to 8" in _one_line(capsys)


def test_bad_http_addresses(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["replay", "x.jsonl", "--http", "nowhere"]) == 2
    assert "--http 'nowhere': expected HOST:PORT" in _one_line(capsys)
    assert main(["web", "--listen-http", "localhost:http"]) == 2
    assert "--listen-http 'localhost:http': expected HOST:PORT" in _one_line(capsys)
    assert main(["start", "--mission", str(MISSIONS / "short.yaml"), "--web", "8765"]) == 2
    assert "--web '8765': expected HOST:PORT" in _one_line(capsys)


def test_web_and_no_web_exclude_each_other(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as e:
        main(["start", "--mission", "m.yaml", "--web", "127.0.0.1:1", "--no-web"])
    assert e.value.code == 2
    assert "not allowed with argument" in capsys.readouterr().err


def test_replay_on_a_taken_address_is_one_line(tmp_path: Path,
                                                capsys: pytest.CaptureFixture[str]) -> None:
    from tests.web.test_web_model import write_log

    log = tmp_path / "log.jsonl"
    write_log(log)
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        s.listen()
        port = s.getsockname()[1]
        assert main(["replay", str(log), "--http", f"127.0.0.1:{port}"]) == 2
    line = _one_line(capsys)
    assert f"127.0.0.1:{port} is already in use" in line and "--http HOST:PORT" in line


def test_the_default_address_taken_is_a_notice_and_no_page() -> None:
    notices: list[str] = []

    async def main_() -> None:
        session = await open_session_async(SessionOptions())
        try:
            with socket.socket() as s:
                s.bind(("127.0.0.1", 0))
                s.listen()
                port = s.getsockname()[1]
                opts = WebOptions(port=port, optional=True)
                async with serve_live(opts, session, KeySpace("swarm/x"),
                                      on_notice=notices.append) as server:
                    assert server is None
                with pytest.raises(Exception, match="already in use"):
                    async with serve_live(WebOptions(port=port), session, KeySpace("swarm/x")):
                        pass
        finally:
            session.close()

    run(main_(), 20)
    assert len(notices) == 1
    assert "already in use: flying without the web view" in notices[0]
