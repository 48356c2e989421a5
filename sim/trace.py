"""The simulator's own record of where its vehicles really are (the ground truth of a test).

:class:`TruthTrace` samples the simulated vehicles' true positions at a fixed rate and writes
one CSV line per sample, ``t_s,x0,y0,z0,x1,y1,z1,...`` (t: the simulator's monotonic clock, s;
positions world ENU, m, in the order of the header line ``t_s,<sysid>.x,...``). Fault tests read
it to measure the true closest approach, whatever the service believed.
"""

from __future__ import annotations

import asyncio
import contextlib
import math
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import TextIO

import numpy as np

__all__ = ["TruthTrace", "closest_approach", "read_trace"]


class TruthTrace:
    """Write ``positions()`` ((N, 3) m ENU) to ``path`` every ``1 / rate_hz`` s until closed."""

    def __init__(self, path: Path, ids: Sequence[int], positions: Callable[[], np.ndarray],
                 rate_hz: float = 50.0) -> None:
        if not (math.isfinite(rate_hz) and rate_hz > 0):
            raise ValueError(f"trace rate must be > 0 Hz, got {rate_hz}")
        self._path = path
        self._ids = list(ids)
        self._positions = positions
        self._period = 1.0 / rate_hz
        self._file: TextIO | None = None
        self._task: asyncio.Task[None] | None = None

    def start(self) -> None:
        self._file = self._path.open("w", encoding="utf-8", buffering=1)
        cols = [f"{i}.{a}" for i in self._ids for a in "xyz"]
        self._file.write("t_s," + ",".join(cols) + "\n")
        self._task = asyncio.get_running_loop().create_task(self._run())

    async def _run(self) -> None:
        loop = asyncio.get_running_loop()
        while self._file is not None:
            p = np.asarray(self._positions(), dtype=float).reshape(-1)
            self._file.write(f"{loop.time():.4f}," + ",".join(f"{x:.4f}" for x in p) + "\n")
            await asyncio.sleep(self._period)

    async def close(self) -> None:
        if self._task is not None:
            self._task.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await self._task
        if self._file is not None:
            self._file.close()
            self._file = None


def read_trace(path: Path) -> tuple[np.ndarray, np.ndarray]:
    """(times (T,) s, positions (T, N, 3) m) of a trace file; a torn last line is skipped."""
    lines = path.read_text(encoding="utf-8").splitlines()
    n_cols = len(lines[0].split(","))
    rows = [r for r in (ln.split(",") for ln in lines[1:]) if len(r) == n_cols]
    data = np.array(rows, dtype=float).reshape(-1, n_cols)
    return data[:, 0], data[:, 1:].reshape(len(data), -1, 3)


def closest_approach(positions: np.ndarray) -> np.ndarray:
    """Per sample, the smallest distance between two vehicles, m ((T,) from (T, N, 3))."""
    d = np.linalg.norm(positions[:, :, None, :] - positions[:, None, :, :], axis=-1)
    n = positions.shape[1]
    d[:, np.arange(n), np.arange(n)] = np.inf
    return d.min(axis=(1, 2))
