"""hopper: simulator and control toolkit for the pneumatic one-legged hopping robot."""

from __future__ import annotations

from . import control, errors
from ._core import Params, Simulator, __version__, param_fields, preset_names
from .batch import BatchRun, simulate_many
from .errors import (
    ChatteringError,
    HopperError,
    InterruptedRun,
    ParameterError,
    SolverError,
    StepSizeTooSmallError,
    UsageError,
)
from .simulate import HOP_COLUMNS, TIMINGS, SimulationResult, simulate

__all__ = [
    "HOP_COLUMNS",
    "TIMINGS",
    "BatchRun",
    "ChatteringError",
    "HopperError",
    "InterruptedRun",
    "ParameterError",
    "Params",
    "SimulationResult",
    "Simulator",
    "SolverError",
    "StepSizeTooSmallError",
    "UsageError",
    "__version__",
    "control",
    "errors",
    "param_fields",
    "preset_names",
    "simulate",
    "simulate_many",
]
