"""Fast-time simulation of a whole mission (``gcs simulate``): :func:`simulate`."""

from gcs.app.fastsim.run import SimOptions, SimResult, simulate

__all__ = ["SimOptions", "SimResult", "simulate"]
