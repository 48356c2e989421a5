"""``python -m sim.mavlink``: the ``gcs sim`` command standalone."""

import sys

from .cli import main

sys.exit(main())
