"""Telemetry logs (``.tlog``): every MAVLink frame in and out, as QGroundControl and MAVProxy
write them and pymavlink's ``mavlogdump.py`` reads them.

Format: for each frame, an 8-byte big-endian unsigned timestamp (microseconds since the Unix
epoch, wall clock) followed by the raw frame bytes, nothing else. Only whole, CRC-valid frames
are written (garbage that arrived on the link is counted by the link, not logged).
"""

from __future__ import annotations

import os
import struct
import time
from collections.abc import Callable
from typing import BinaryIO, Protocol

__all__ = ["FrameSink", "TlogWriter"]

_STAMP = struct.Struct(">Q")


class FrameSink(Protocol):
    """Anything that takes raw MAVLink frames (the link's ``tlog`` option)."""

    def write(self, frame: bytes) -> None: ...


class TlogWriter:
    """Appends timestamped frames to a ``.tlog`` file.

    Args:
        target: a path (opened for writing, truncated) or a binary file object (not closed by
            :meth:`close` unless ``owns`` is true).
        wall_clock: seconds since the Unix epoch (injected so tests and replays control it).
    """

    def __init__(
        self,
        target: str | os.PathLike[str] | BinaryIO,
        wall_clock: Callable[[], float] = time.time,
        owns: bool | None = None,
    ) -> None:
        if isinstance(target, (str, os.PathLike)):
            self._file: BinaryIO = open(target, "wb")  # noqa: SIM115 - closed in close()
            self._owns = True if owns is None else owns
        else:
            self._file = target
            self._owns = bool(owns)
        self._clock = wall_clock
        self.frames = 0

    def write(self, frame: bytes) -> None:
        """Log one raw frame, stamped now."""
        self._file.write(_STAMP.pack(int(self._clock() * 1e6)) + frame)
        self.frames += 1

    def flush(self) -> None:
        self._file.flush()

    def close(self) -> None:
        self._file.flush()
        if self._owns:
            self._file.close()

    def __enter__(self) -> TlogWriter:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
