"""Controllers by name for `hopper control`: P, PD, PID and Neuro-PD (the built-in laws, stepped
per hop); add one with `register_controller(name, factory)`."""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

from .. import _core
from ..control import PD, PID, NeuroPD, P, SetpointLike, _points
from ..errors import ParameterError


class BuiltinLaw:
    """A built-in law (`hopper.control.P`, `PD`, `PID`) stepped one hop at a time, with the
    same clamps and anti-windup as inside `simulate`: the controller of a real-time loop."""

    def __init__(self, law: P | PD | PID | NeuroPD, params: _core.Params, control_variable: str) -> None:
        self.law = law
        self._inner = _core.HopLaw(law.spec(), params, control_variable)

    def control(self, index: int, last_hop: dict[str, Any] | None) -> float:
        """The control of hop `index` from the record of the hop that just ended (None first)."""
        if last_hop is None:
            return self._inner.control(index)
        applied = last_hop.get("control")
        return self._inner.control(
            index,
            float(last_hop["measured_apex_m"]),
            float(last_hop["apex_time_s"]),
            None if applied is None else float(applied),
        )

    def setpoint(self, index: int, start_s: float = 0.0) -> float:
        """The set-point (m) of hop `index`."""
        return self._inner.setpoint(index, start_s)


ControllerFactory = Callable[[_core.Params, SetpointLike, str, dict[str, float]], Any]


def _builtin(
    cls: type[P] | type[PD] | type[PID] | type[NeuroPD], gains: tuple[str, ...]
) -> ControllerFactory:
    def factory(
        params: _core.Params, setpoint: SetpointLike, control_variable: str, options: dict[str, float]
    ) -> BuiltinLaw:
        unknown = set(options) - set(gains) - {"initial"}
        if unknown:
            raise ParameterError(f"{cls.__name__} takes {gains} and initial, not {sorted(unknown)}", "gains")
        _points(setpoint)
        extra: dict[str, Any] = {}
        if cls is NeuroPD:
            extra["model"] = "default" if control_variable == "duty" else "default-stroke"
        law = cls(setpoint=setpoint, **options, **extra)  # type: ignore[arg-type]
        return BuiltinLaw(law, params, control_variable)

    return factory


CONTROLLERS: dict[str, ControllerFactory] = {
    "p": _builtin(P, ("kp",)),
    "pd": _builtin(PD, ("kp", "kd")),
    "pid": _builtin(PID, ("kp", "ki", "kd")),
    # The paper's Neuro-PD with the shipped net for the control variable of the loop.
    "neuro-pd": _builtin(NeuroPD, ("kp", "kd")),
}


def register_controller(name: str, factory: ControllerFactory) -> None:
    """Makes `hopper control --controller NAME` build `factory(params, setpoint,
    control_variable, options)`: any object with `control(index, last_hop)` (and optionally
    `setpoint(index)`)."""
    if not isinstance(name, str) or not name:
        raise ParameterError(f"name must be a non-empty string, got {name!r}", "name")
    if not callable(factory):
        raise ParameterError(f"factory must be callable, got {factory!r}", "factory")
    CONTROLLERS[name.lower()] = factory


def make_controller(
    name: str,
    params: _core.Params,
    setpoint: SetpointLike,
    control_variable: str = "stroke",
    options: dict[str, float] | None = None,
) -> Any:
    """The controller registered as `name` (case-insensitive)."""
    if not isinstance(name, str):
        raise ParameterError(f"controller must be a name, got {name!r}", "controller")
    try:
        factory = CONTROLLERS[name.lower()]
    except KeyError:
        raise ParameterError(
            f"controller {name!r} is not one of {sorted(CONTROLLERS)}", "controller"
        ) from None
    return factory(params, setpoint, control_variable, dict(options or {}))


def setpoint_of(controller: Any, index: int) -> float:
    """The controller's set-point for hop `index`, NaN if it has none."""
    fn = getattr(controller, "setpoint", None)
    return float(fn(index)) if callable(fn) else math.nan
