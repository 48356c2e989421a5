"""Every ```python example of docs/python.md, run as written, in order, in one namespace (each
example may use what an earlier one defined), from a folder where ``missions/`` is the
repository's. The one fixed port the page names (``tcp/127.0.0.1:7449``, "any free port") is
replaced by an OS-chosen free one, so that parallel runs never clash."""

from __future__ import annotations

import contextlib
import io
import os
import re
from pathlib import Path

import pytest

from tests.support.net import free_tcp_port

ROOT = Path(__file__).resolve().parents[1]
PAGE = ROOT / "docs" / "python.md"
DOC_ENDPOINT = "tcp/127.0.0.1:7449"


def _examples() -> list[str]:
    return re.findall(r"^```python\n(.*?)^```$", PAGE.read_text(encoding="utf-8"),
                      flags=re.S | re.M)


def test_the_page_has_examples() -> None:
    blocks = _examples()
    assert len(blocks) >= 5
    text = "\n".join(blocks)
    for call in ("load_mission(", "simulate(", "run_service(", "declare_subscriber(",
                 "decode("):
        assert call in text, call
    assert sum(DOC_ENDPOINT in b for b in blocks) == 1


def test_every_example_runs(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    (tmp_path / "missions").symlink_to(ROOT / "missions")
    monkeypatch.chdir(tmp_path)
    endpoint = f"tcp/127.0.0.1:{free_tcp_port()}"
    namespace: dict[str, object] = {"__name__": "docs_python"}
    for k, block in enumerate(_examples(), 1):
        out = io.StringIO()
        with contextlib.redirect_stdout(out):
            exec(compile(block.replace(DOC_ENDPOINT, endpoint), f"docs/python.md example {k}",
                         "exec"), namespace)
        assert out.getvalue().strip(), f"example {k} printed nothing"
    # What the examples claim in their comments.
    assert namespace["summary"].completed is True  # type: ignore[attr-defined]
    assert namespace["summary"].outcome == "completed"  # type: ignore[attr-defined]
    states = namespace["states"]
    assert sorted(states) == ["a", "b"]  # type: ignore[arg-type]
    phases = list(namespace["seen_phases"])  # type: ignore[call-overload]
    assert phases and phases[-1] in ("done", "land"), phases
    assert os.path.samefile(Path.cwd(), tmp_path)
