"""Every gcs process asks for one BLAS thread before numpy loads (gcs/cli/blas.py: OpenBLAS
workers spin between the control step's small BLAS calls and take a core)."""

from __future__ import annotations

import os
import subprocess
import sys

from gcs.cli.blas import BLAS_THREAD_VARIABLES, single_threaded_blas


def test_the_users_own_count_is_kept() -> None:
    env = {"OPENBLAS_NUM_THREADS": "4"}
    single_threaded_blas(env)
    assert env == {"OPENBLAS_NUM_THREADS": "4", "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}
    assert set(env) == set(BLAS_THREAD_VARIABLES)


def test_gcs_runs_numpy_with_one_openblas_thread() -> None:
    # A subcommand that imports numpy, run as the console script runs it; the loaded OpenBLAS
    # reports how many threads it has.
    code = (
        "import sys\n"
        "from gcs.cli.main import main\n"
        "assert 'numpy' not in sys.modules, 'numpy imported before main()'\n"
        "main(['formation', '-n', '3'])\n"
        "import ctypes\n"
        "import numpy  # noqa: F401\n"
        "libs = [p for p in open('/proc/self/maps').read().split() if 'openblas' in p]\n"
        "lib = ctypes.CDLL(libs[0])\n"
        "get = getattr(lib, 'scipy_openblas_get_num_threads64_', None) or "
        "getattr(lib, 'openblas_get_num_threads64_', None) or lib.openblas_get_num_threads\n"
        "print('threads', get())\n"
    )
    env = {k: v for k, v in os.environ.items() if k not in BLAS_THREAD_VARIABLES}
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env,
                         timeout=60)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip().splitlines()[-1] == "threads 1", out.stdout
