"""What feeds the web view: a :class:`Source` writes into a :class:`~gcs.web.model.ViewModel`
and carries out the operator's actions (or refuses them).

Two sources exist: :class:`gcs.web.bus_source.BusSource` (live, from the bus) and
:class:`gcs.web.replay.ReplaySource` (a step log). The server (:mod:`gcs.web.server`) calls
:meth:`Source.tick` before each update it sends (~10 Hz), on its loop.
"""

from __future__ import annotations

from typing import Any

from gcs.web.model import ViewModel

__all__ = ["ActionRefused", "Source"]


class ActionRefused(Exception):
    """The view does not carry out this action (read-only, replay); the message says why."""


class Source:
    """Base of the sources: no actions, no playback controls."""

    def __init__(self, model: ViewModel) -> None:
        self.model = model

    async def start(self) -> None:
        """Begin feeding the model (on the server's loop)."""

    async def close(self) -> None:
        """Stop feeding the model; release what :meth:`start` took."""

    def tick(self) -> None:
        """Bring the model up to date; called before each update sent."""

    async def goal(self, x: float, y: float, z: float) -> dict[str, Any]:
        """Ask for a live goal (x, y, z m world ENU); returns ``{"accepted": bool, "reason":
        str, "position": [x, y, z]}``. Raises :class:`ActionRefused`."""
        raise ActionRefused("this view sends no goals")

    async def land(self) -> dict[str, Any]:
        """Ask every vehicle to land; returns ``{"ok": bool, "detail": str}``. Raises
        :class:`ActionRefused`."""
        raise ActionRefused("this view sends no land requests")

    def control(self, message: dict[str, Any]) -> bool:
        """A playback control (``play``, ``pause``, ``speed``, ``seek``); True when the model
        was rebuilt and every page needs a new snapshot. Raises :class:`ActionRefused`."""
        raise ActionRefused(f"{message.get('type')!r}: no playback in this view")
