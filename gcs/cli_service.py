"""Subcommands of the live service (start, sim, link, watch, goal, land), registered on the
``gcs`` parser. Kept apart from :mod:`gcs.cli` so the core commands load without the network
stack."""

from __future__ import annotations

import argparse
from collections.abc import Callable

COMMANDS: list[tuple[str, Callable[[argparse._SubParsersAction, str], None]]] = []
