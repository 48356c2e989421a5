"""Fast-time simulation of a whole mission (``gcs simulate``): :func:`simulate`."""

from gcs.app.fastsim.run import SimOptions, SimResult, SimulationInterrupted, simulate

__all__ = ["SimOptions", "SimResult", "SimulationInterrupted", "simulate"]
