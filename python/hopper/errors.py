"""The exception hierarchy: every error hopper raises is a `HopperError`; a Ctrl-C is an
`InterruptedRun`, a `KeyboardInterrupt` (not an `Exception`, so `except Exception` lets it through)."""

from __future__ import annotations


class HopperError(Exception):
    """Base class of every error raised by hopper."""


class ParameterError(HopperError, ValueError):
    """A parameter or option is NaN, infinite, out of its physical range, or unknown.

    `name` holds the offending field.
    """

    name: str = ""

    def __init__(self, message: str, name: str = "") -> None:
        super().__init__(message)
        self.name = name


class ModelFileError(HopperError, ValueError):
    """A network weights file is corrupt, of another format, or does not fit its use (wrong
    inputs, wrong control variable, a mismatched preset)."""


class SolverError(HopperError):
    """The integrator failed. `t` is the time (s) and `state` the state
    [foot height m, foot velocity m/s, body height m, body velocity m/s, pressure Pa] at failure."""

    t: float = float("nan")
    state: list[float] = []


class StepSizeTooSmallError(SolverError):
    """The step size fell below the smallest the solver accepts."""


class TooManyStepsError(SolverError):
    """A hop needed more integration steps than allowed."""


class ChatteringError(SolverError):
    """Events kept firing at one instant (Zeno behaviour or inconsistent modes)."""


class NonFiniteStateError(SolverError):
    """The state became NaN or infinite."""


class VolumeCollapsedError(SolverError):
    """The chamber volume reached zero."""


class UsageError(HopperError, RuntimeError):
    """A method was called in a state that does not allow it: a hop begun while one is in
    progress, advanced before one began, an environment stepped before its reset."""


class InterruptedRun(KeyboardInterrupt):  # noqa: N818 - it is a KeyboardInterrupt
    """The run was interrupted (Ctrl-C); `result` holds what was finished. A
    `KeyboardInterrupt`, not a `HopperError`: a loop's `except Exception` or
    `except HopperError` does not swallow the user's Ctrl-C."""

    result: object = None


__all__ = [
    "ChatteringError",
    "HopperError",
    "InterruptedRun",
    "ModelFileError",
    "NonFiniteStateError",
    "ParameterError",
    "SolverError",
    "StepSizeTooSmallError",
    "TooManyStepsError",
    "UsageError",
    "VolumeCollapsedError",
]
