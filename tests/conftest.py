"""Fixtures shared by every test folder (helpers that are not fixtures: :mod:`tests.support`)."""

from __future__ import annotations

from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="session")
def repo_root() -> Path:
    return ROOT


@pytest.fixture(scope="session")
def missions_dir() -> Path:
    return ROOT / "missions"
