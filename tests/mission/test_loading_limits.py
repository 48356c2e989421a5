"""Mission files that would take the process down are refused with one line, before they do.

A 50 MB file grew the process to 3.7 GB and died with a MemoryError traceback (issue 11); a YAML
"billion laughs" is a few hundred bytes that stand for 10^9 values. Memory is measured with
tracemalloc (what Python allocates while loading), not with time.
"""

from __future__ import annotations

import os
import subprocess
import sys
import threading
import tracemalloc
from pathlib import Path

import pytest

from gcs.mission import MissionError, load_mission
from gcs.mission.loading import MAX_MISSION_BYTES

ROOT = Path(__file__).resolve().parents[2]
SHORT = ROOT / "missions" / "short.yaml"


def _refusal(path: Path) -> tuple[str, int]:
    """The one-line refusal of ``path`` and the peak of what loading it allocated, bytes."""
    tracemalloc.start()
    try:
        with pytest.raises(MissionError) as err:
            load_mission(path)
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    message = str(err.value)
    assert "\n" not in message and message.startswith(f"{path}: "), message
    return message, peak


def _big(path: Path, size: int) -> Path:
    """A valid mission, then a comment that makes the file ``size`` bytes."""
    head = SHORT.read_bytes()
    with path.open("wb") as f:
        f.write(head + b"# ")
        chunk = b"x" * 1_000_000
        left = size - len(head) - 3
        while left > 0:
            f.write(chunk[:left])
            left -= len(chunk)
        f.write(b"\n")
    return path


def test_a_50_mb_file_is_refused_by_its_size_without_being_read(tmp_path: Path) -> None:
    path = _big(tmp_path / "big.yaml", 50_000_000)
    assert path.stat().st_size == 50_000_000
    message, peak = _refusal(path)
    assert message == f"{path}: the mission file is 50 MB, over the 1 MB limit for mission files"
    assert peak < 1_000_000  # reading it would have taken 50 MB


def test_the_limit_is_one_megabyte(tmp_path: Path) -> None:
    assert MAX_MISSION_BYTES == 1_000_000
    ok = _big(tmp_path / "ok.yaml", MAX_MISSION_BYTES)
    assert load_mission(ok).name == "short"  # at the limit: a comment, and a valid mission
    message, _ = _refusal(_big(tmp_path / "over.yaml", MAX_MISSION_BYTES + 1))
    assert "over the 1 MB limit" in message


@pytest.mark.skipif(not hasattr(os, "mkfifo"), reason="needs a named pipe")
def test_a_pipe_is_read_up_to_the_limit_only(tmp_path: Path) -> None:
    fifo = tmp_path / "pipe.yaml"
    os.mkfifo(fifo)
    written: list[int] = []

    def writer() -> None:  # writes until the reader goes away
        try:
            with fifo.open("wb") as f:
                while sum(written) < 20_000_000:
                    f.write(b"#" * 65536)
                    written.append(65536)
        except BrokenPipeError:
            pass

    t = threading.Thread(target=writer, daemon=True)
    t.start()
    message, peak = _refusal(fifo)
    t.join(10)
    assert message == f"{fifo}: the mission file is over the 1 MB limit for mission files"
    assert peak < 3 * MAX_MISSION_BYTES
    assert sum(written) < 20_000_000  # the reader stopped; the writer was told so


BOMB = """\
name: bomb
vehicles: [{id: a, link: "sim://"}]
goals: {points: [[1, 1, 1]]}
a: &a ["lol", "lol", "lol", "lol", "lol", "lol", "lol", "lol", "lol"]
""" + "".join(
    f"{c}: &{c} [{', '.join(['*' + p] * 9)}]\n" for p, c in zip("abcdefgh", "bcdefghi", strict=True)
)


@pytest.mark.parametrize(
    "name, text, words",
    [
        ("billion laughs", BOMB, "expands to more than 1,000,000 values"),
        (
            "alias cycle",
            "vehicles: &v [*v]\ngoals: {points: [[1, 1, 1]]}\n",
            "expands to more than 1,000,000 values",
        ),
        ("deep nesting", "vehicles: " + "[" * 5000 + "]" * 5000 + "\n", "nested more than 64 deep"),
        (
            "deep block nesting",
            "".join(" " * k + "a:\n" for k in range(1200)),
            "nested more than 64 deep",
        ),
        ("5000-digit integer", "vehicles: {count: " + "1" * 5000 + "}\n", "cannot be read"),
        ("impossible date", "vehicles: 2001-13-45\n", "cannot be read: month must be in 1..12"),
    ],
)
def test_yaml_that_blows_up_is_refused_in_one_line(
    tmp_path: Path, name: str, text: str, words: str
) -> None:
    path = tmp_path / "m.yaml"
    path.write_text(text, encoding="utf-8")
    message, peak = _refusal(path)
    assert words in message, message
    assert peak < 20_000_000  # the bomb stands for 10^9 strings: it was never expanded


def test_aliases_within_the_limit_still_load(tmp_path: Path) -> None:
    path = tmp_path / "aliases.yaml"
    path.write_text(SHORT.read_text() + "estimator: &e {}\n", encoding="utf-8")
    assert load_mission(path).name == "short"


def test_the_cli_says_one_line_and_no_traceback(tmp_path: Path) -> None:
    big = _big(tmp_path / "big.yaml", 50_000_000)
    bomb = tmp_path / "bomb.yaml"
    bomb.write_text(BOMB, encoding="utf-8")
    for path in (big, bomb):
        proc = subprocess.run(
            [sys.executable, "-m", "gcs.cli.main", "simulate", "--mission", str(path), "-q"],
            capture_output=True,
            text=True,
            timeout=120,
            cwd=ROOT,
        )
        assert proc.returncode == 2, proc.stderr
        assert proc.stderr.startswith(f"gcs: {path}: ") and proc.stderr.count("\n") == 1
        assert "Traceback" not in proc.stderr
