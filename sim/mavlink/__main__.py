"""``python -m sim.mavlink``: the ``gcs sim`` command standalone."""

import os
import sys

# One BLAS thread, set before numpy loads (gcs/cli/blas.py says why: spinning OpenBLAS workers).
for _name in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_name, "1")

from .cli import main  # noqa: E402

sys.exit(main())
