"""`gcs` shortens the GIL switch interval before running a subcommand (gcs/cli/switching.py)."""

from __future__ import annotations

import sys
from collections.abc import Iterator

import pytest

from gcs.cli.main import main
from gcs.cli.switching import SWITCH_INTERVAL_S, prompt_thread_switches


@pytest.fixture
def default_interval() -> Iterator[None]:
    before = sys.getswitchinterval()
    sys.setswitchinterval(0.005)  # CPython's default
    try:
        yield
    finally:
        sys.setswitchinterval(before)


def test_gcs_main_sets_a_short_switch_interval(default_interval: None,
                                               capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit):
        main(["--version"])
    assert sys.getswitchinterval() == pytest.approx(SWITCH_INTERVAL_S)


def test_a_shorter_interval_of_the_user_is_kept(default_interval: None) -> None:
    sys.setswitchinterval(0.0001)
    prompt_thread_switches()
    assert sys.getswitchinterval() == pytest.approx(0.0001)
