"""One BLAS thread per process, before numpy is first imported.

numpy's OpenBLAS starts one worker thread per core, and after each BLAS call those workers
spin-wait for the next one. The control step makes small BLAS calls at 10-20 Hz, so the workers
never sleep: measured on 2 cores with 250 vehicles, the planner process used 99 % of one core,
of which 16 % was its own work and the rest one spinning OpenBLAS thread (23 % in all with one
thread, the step period unchanged). Our matrices (N x 3, at most 1000 x 1000) gain nothing from
threads, and every process of a swarm (planner, links, simulators) shares the same cores.
"""

from __future__ import annotations

import os
from collections.abc import MutableMapping

__all__ = ["BLAS_THREAD_VARIABLES", "single_threaded_blas"]

BLAS_THREAD_VARIABLES = ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS")


def single_threaded_blas(environ: MutableMapping[str, str] | None = None) -> None:
    """Ask for one BLAS thread unless the user set a count (their value is kept). Only takes
    effect if numpy is not imported yet; the processes this one starts inherit it."""
    env = os.environ if environ is None else environ
    for name in BLAS_THREAD_VARIABLES:
        env.setdefault(name, "1")
