"""Hop-to-hop controllers: P and PD on the pressurisation stroke (eq 20), PID on the duty cycle
(eq 17, corrected), set-point schedules, and settling.

Built-in controllers run inside the Rust core (closed-loop sweeps keep the simulator's speed).
Any object with a ``control(index, last_hop)`` method works too: ``last_hop`` is a dict of the
hop that just ended (None for the first hop) and the return value is the next hop's control.
It is called back from Rust for every hop, so it is slower (microseconds per hop) but can run
anything, including a real robot's logic.

Sign conventions. ``e_i = H_d - H_i`` is the error of the hop that just ended, measured on the
foot's apex height (m). ``sign`` is the sign of the plant gain: -1 for the stroke on its operating
branch (pressurising later, at a smaller stroke, raises the apex), +1 for the duty cycle. The
derivative acts on the measurement, ``d_i = -(H_i - H_{i-1})``, so a set-point step gives no kick.

* ``P``/``PD`` (eq 20, incremental): ``u_{i+1} = u_i + sign (kp e_i + kd d_i)``. The printed
  ``x_{i+1} = x_i - K_P (H_d - H_i) + K_D (H_i - H_{i-1})`` is this law with ``sign = -1``.
* ``PID`` (eq 17, positional): ``u_{i+1} = u_0 + sign (kp e_i + ki sum_j e_j + kd d_i)``, with
  conditional-integration anti-windup (the printed law adds an integral sum to the incremental
  form, which integrates twice and winds up).

Every control is clamped to the actuator limits (eqs 16 and 19) of the parameter set unless
``limits`` is given.
"""

from __future__ import annotations

import numbers
import os
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np

from . import _core
from ._checks import all_finite, choice, integer, real, real_array, real_vector
from ._checks import params as checked_params
from .errors import ParameterError

SetpointLike = float | Sequence[tuple[float, float]]

#: The highest set-point (m) a schedule may ask for, and the highest start apex a Neuro-PD takes.
MAX_HEIGHT_M = 10.0
#: The most hops `BuiltinController.setpoints` lists (as many as a sweep's run may have).
MAX_SETPOINT_HOPS = 10_000_000


class HopControllerProtocol(Protocol):
    """What a Python controller provides (``setpoint`` is optional, for the hop records)."""

    def control(self, index: int, last_hop: dict[str, float] | None) -> float: ...


def control_limits(params: _core.Params, control_variable: str) -> tuple[float, float]:
    """The actuator limits of a control variable: ``"stroke"`` (m, eq 19) or ``"duty"`` (eq 16)."""
    checked_params(params)
    if choice("control_variable", control_variable, ("stroke", "duty")) == "duty":
        return float(params.duty_cycle_min), float(params.duty_cycle_max)
    return float(params.control_stroke_min_m), float(params.control_stroke_max_m)


def _points(setpoint: SetpointLike) -> list[tuple[float, float]]:
    """The ``(from, height_m)`` steps of a set-point (a number: one step at 0), checked as the core
    checks them: the first step at 0 (the schedule sets the height from the start), change points
    finite and increasing, heights in (0, 10] m; anything else is a `ParameterError` naming
    ``setpoint``."""
    if isinstance(setpoint, np.ndarray) and setpoint.ndim == 0:
        setpoint = setpoint.item()
    if isinstance(setpoint, numbers.Real) and not isinstance(setpoint, bool):
        steps: list[Any] = [(0, setpoint)]
    elif isinstance(setpoint, Iterable) and not isinstance(setpoint, (str, bytes, Mapping)):
        steps = list(setpoint)
    else:
        raise ParameterError(
            f"setpoint must be a height (m) or a schedule of (from, height_m) pairs, got {setpoint!r}",
            "setpoint",
        )
    if not steps:
        raise ParameterError("setpoint: the schedule needs at least one (from, height_m) step", "setpoint")
    points: list[tuple[float, float]] = []
    for i, step in enumerate(steps):
        pair = _pair(step)
        if len(pair) != 2 or not all(isinstance(v, numbers.Real) and not isinstance(v, bool) for v in pair):
            raise ParameterError(
                f"setpoint: step {i} must be a (from, height_m) pair of numbers, got {step!r}", "setpoint"
            )
        at, height = float(pair[0]), float(pair[1])
        if i == 0 and at != 0.0:
            raise ParameterError(
                f"setpoint: the first change point must be 0 (the schedule sets the height from the "
                f"start), got {at:g}",
                "setpoint",
            )
        if not np.isfinite(at) or (points and at <= points[-1][0]):
            previous = f"{points[-1][0]:g} then " if points else ""
            raise ParameterError(
                f"setpoint: change points must be finite and increase: {previous}{at:g}", "setpoint"
            )
        if not (np.isfinite(height) and 0.0 < height <= MAX_HEIGHT_M):
            raise ParameterError(
                f"setpoint: the height of step {i} must lie in (0, {MAX_HEIGHT_M:g}] m, got {height:g}",
                "setpoint",
            )
        points.append((at, height))
    return points


def _pair(value: Any) -> tuple[Any, ...]:
    """The items of a sequence (a tuple, a list, an array row); () for a string or a non-sequence."""
    if isinstance(value, (str, bytes, Mapping)):
        return ()
    try:
        return tuple(value)
    except TypeError:
        return ()


def _limits(limits: Any) -> tuple[float, float] | None:
    """``limits`` as a (low, high) pair of floats (any 2-sequence; the core checks low <= high)."""
    if limits is None:
        return None
    pair = _pair(limits)
    if len(pair) != 2:
        raise ParameterError(f"limits must be a (low, high) pair, got {limits!r}", "limits")
    return real("limits", pair[0]), real("limits", pair[1])


@dataclass(frozen=True)
class BuiltinController:
    """Base of the controllers that run in Rust. ``setpoint`` is a height (m) or a schedule of
    ``(from, height_m)`` steps counted in hops (``basis="hop"``) or seconds (``basis="time"``),
    the first from 0, the next at increasing change points, with heights in (0, 10] m.
    ``limits`` is None (the parameter set's actuator limits) or a ``(low, high)`` pair."""

    setpoint: SetpointLike
    initial: float | None = None
    sign: float | None = None
    limits: tuple[float, float] | None = None
    basis: str = "hop"

    def __post_init__(self) -> None:
        # Checked when made, so that a bad gain fails where it was written; what depends on
        # the robot (its limits, the run's control variable) is checked when a run starts.
        _core.check_law(self.spec())

    def spec(self) -> dict[str, Any]:
        """The dict the core builds the controller from. The fields are checked here (a bad one is a
        `ParameterError` naming it), the gains and the sign by the core."""
        spec: dict[str, Any] = {
            "setpoints": _points(self.setpoint),
            "basis": choice("basis", self.basis, ("hop", "time")),
            "initial": None if self.initial is None else real("initial", self.initial, finite=True),
            "sign": self.sign,
            "limits": _limits(self.limits),
        }
        spec.update(self._law())
        return spec

    def _law(self) -> dict[str, Any]:
        raise NotImplementedError

    def setpoints(self, n_hops: int) -> np.ndarray:
        """The set-point of each of the first ``n_hops`` hops (hop basis only: a time-based schedule
        is a `ParameterError` naming ``basis``)."""
        if choice("basis", self.basis, ("hop", "time")) != "hop":
            raise ParameterError(
                "setpoints(n) needs a hop-based schedule; use the hop records instead", "basis"
            )
        n_hops = integer("n_hops", n_hops, 0, MAX_SETPOINT_HOPS)
        points = _points(self.setpoint)
        at = np.array([a for a, _ in points])
        heights = np.array([h for _, h in points])
        return heights[np.searchsorted(at, np.arange(n_hops), side="right") - 1]


@dataclass(frozen=True)
class P(BuiltinController):
    """The paper's P controller on the stroke (eq 20 with ``kd = 0``)."""

    kp: float = 0.3

    def _law(self) -> dict[str, Any]:
        return {"law": "incremental", "kp": self.kp, "kd": 0.0}


@dataclass(frozen=True)
class PD(BuiltinController):
    """The paper's PD controller on the stroke (eq 20)."""

    kp: float = 0.3
    kd: float = 0.1

    def _law(self) -> dict[str, Any]:
        return {"law": "incremental", "kp": self.kp, "kd": self.kd}


@dataclass(frozen=True)
class PID(BuiltinController):
    """Positional PID with anti-windup (eq 17 corrected), e.g. on the duty cycle with
    ``timing="touchdown"``. ``windup="none"`` disables the anti-windup (for comparison)."""

    kp: float = 1.0
    ki: float = 0.5
    kd: float = 0.0
    windup: str = "clamp"

    def _law(self) -> dict[str, Any]:
        windup = choice("windup", self.windup, ("clamp", "none"))
        return {"law": "pid", "kp": self.kp, "ki": self.ki, "kd": self.kd, "windup": windup}


@dataclass(frozen=True)
class RLS:
    """Online adaptation of a Neuro-PD's output layer by recursive least squares: after each
    hop the net learns, in hindsight, the control that took the robot from where it was to the
    apex it reached. ``forgetting`` in (0, 1] discounts old hops; ``initial_covariance`` sets
    how fast the first hops move the weights (normalised units)."""

    forgetting: float = 0.95
    initial_covariance: float = 1.0

    def __post_init__(self) -> None:
        _core.check_rls(
            real("forgetting", self.forgetting), real("initial_covariance", self.initial_covariance)
        )


@dataclass(frozen=True)
class NeuroPD(BuiltinController):
    """The paper's Neuro-PD (section 7), in Rust: ``mode="on_change"`` lets the inverse-dynamics
    net (`hopper.neural.Network`; ``"default"`` is the shipped one) set the control on each
    set-point change and, in the next hop, the control that holds the new height, then the
    incremental PD (eq 20) takes over; ``mode="feedforward"`` adds the net's control every hop
    to an integrating PD correction. ``adapt=RLS()`` updates the net's output layer from every
    hop. ``initial_apex_m``: the height the run starts from, if known (lets a net that does not
    read the last hop act on the first hop), in [0, 10] m. `band` (a `Band`, default +-5 % or
    +-1 cm) ends the net's hops after a change. `model` is a `Network`, a shipped net's name or a
    weights file's path."""

    kp: float = 0.3
    kd: float = 0.1
    model: Any = "default"
    mode: str = "on_change"
    adapt: RLS | None = None
    initial_apex_m: float | None = None
    band: Band | None = None

    def network(self) -> Any:
        """The net: `model` itself, or the shipped net or weights file it names, loaded once
        (when the controller is made; its checks and warnings come once)."""
        from .neural import Network

        if isinstance(self.model, Network):
            return self.model
        loaded = self.__dict__.get("_loaded_network")
        if loaded is not None:
            return loaded
        if not isinstance(self.model, (str, os.PathLike)) or self.model == "":
            raise ParameterError(
                f"model must be a hopper.neural.Network, a shipped net's name or a weights file's path, "
                f"got {self.model!r}",
                "model",
            )
        loaded = Network.load(self.model)
        object.__setattr__(self, "_loaded_network", loaded)  # not a field: eq and repr ignore it
        return loaded

    def _law(self) -> dict[str, Any]:
        mode = choice("mode", self.mode, ("on_change", "feedforward"))
        adapt = None
        if self.adapt is not None:
            if not isinstance(self.adapt, RLS):
                raise ParameterError(f"adapt must be None or an RLS, got {self.adapt!r}", "adapt")
            adapt = {"forgetting": self.adapt.forgetting, "initial_covariance": self.adapt.initial_covariance}
        initial_apex_m = self.initial_apex_m
        if initial_apex_m is not None:
            initial_apex_m = real("initial_apex_m", initial_apex_m, finite=True)
            if not 0.0 <= initial_apex_m <= MAX_HEIGHT_M:
                raise ParameterError(
                    f"initial_apex_m must lie in [0, {MAX_HEIGHT_M:g}] m, got {initial_apex_m:g}",
                    "initial_apex_m",
                )
        band = DEFAULT_BAND if self.band is None else _check_band(self.band)
        return {
            "law": "neuro",
            "kp": self.kp,
            "kd": self.kd,
            "model": self.network().core,
            "mode": mode,
            "adapt": adapt,
            "initial_apex_m": initial_apex_m,
            "band_relative": band.relative,
            "band_absolute_m": band.absolute_m,
        }


@dataclass(frozen=True)
class Sensors:
    """The measurement path the controllers see (section 5): an IR sensor on the body height,
    sampled at ``ir_rate_hz`` with Gaussian noise ``ir_noise_m`` and a first-order low-pass at
    ``ir_cutoff_hz`` (0: none), and a linear encoder on the stroke with steps of
    ``encoder_resolution_m`` (0: exact). The measured apex is the largest filtered body height
    in flight minus the body offset and the encoder stroke; the noise follows `simulate`'s seed."""

    ir_rate_hz: float = 500.0
    ir_noise_m: float = 0.002
    ir_cutoff_hz: float = 30.0
    encoder_resolution_m: float = 1e-4

    def __post_init__(self) -> None:
        names = ("ir_rate_hz", "ir_noise_m", "ir_cutoff_hz", "encoder_resolution_m")
        _core.check_sensors(*(real(name, getattr(self, name)) for name in names))

    def as_tuple(self) -> tuple[float, float, float, float]:
        return (self.ir_rate_hz, self.ir_noise_m, self.ir_cutoff_hz, self.encoder_resolution_m)


@dataclass(frozen=True)
class Band:
    """The settling band: ``|H - H_d| <= max(relative * H_d, absolute_m)``; by default +-5 % or
    +-1 cm, whichever is wider. Both widths are finite numbers >= 0, at least one of them > 0
    (else a `ParameterError` naming it)."""

    relative: float = 0.05
    absolute_m: float = 0.01

    def __post_init__(self) -> None:
        for name in ("relative", "absolute_m"):
            value = real(name, getattr(self, name), finite=True)
            if value < 0.0:
                raise ParameterError(f"{name} must be >= 0, got {value:g}", name)
            object.__setattr__(self, name, value)
        if self.relative == 0.0 and self.absolute_m == 0.0:
            raise ParameterError(
                "relative and absolute_m are both 0: a band of zero width, no height settles", "absolute_m"
            )


DEFAULT_BAND = Band()


def _check_band(band: Any) -> Band:
    """``band`` if it is a `Band` (which checks its own widths), else a `ParameterError` naming it."""
    if not isinstance(band, Band):
        raise ParameterError(f"band must be a hopper.control.Band, got {band!r}", "band")
    return band


def _series(name: str, values: Any, *, missing: bool = False) -> np.ndarray:
    """``values`` as a 1-D contiguous float array of finite numbers (with ``missing``, NaN too:
    a reading that was lost), else a `ParameterError` naming it."""
    return np.ascontiguousarray(all_finite(name, real_vector(name, values), nan=missing))


def settling_hops(
    heights: np.ndarray, setpoints: np.ndarray, start: int = 0, band: Band = DEFAULT_BAND
) -> int | None:
    """Hops after ``start`` until the apex heights enter the band around their set-points and
    stay there to the end of the series (1 = already inside on hop ``start``); None if they
    never do. The one definition of settling used everywhere in hopper.

    ``heights`` and ``setpoints`` are 1-D arrays of finite numbers of one length (a NaN height, a
    lost reading, counts as outside the band), ``start`` an integer in ``0 .. len - 1`` (0 for an
    empty series) and ``band`` a `Band`; anything else is a `ParameterError` naming it."""
    h = _series("heights", heights, missing=True)
    s = _series("setpoints", setpoints)
    if h.shape != s.shape:
        raise ParameterError(f"heights {h.shape} and setpoints {s.shape} differ in shape", "setpoints")
    start = integer("start", start, 0, max(h.size - 1, 0))
    band = _check_band(band)
    result: int | None = _core.settling_hop(h, s, start, band.relative, band.absolute_m)
    return result


@dataclass
class StepResponse:
    """Per-hop settling after each set-point change of a closed-loop run."""

    change_hops: list[int] = field(default_factory=list)
    setpoints_m: list[float] = field(default_factory=list)
    hops_to_settle: list[int | None] = field(default_factory=list)


def step_responses(hops: dict[str, np.ndarray], band: Band = DEFAULT_BAND) -> StepResponse:
    """Settling after every set-point change in a run's hop records (each change is judged up
    to the next one). ``hops`` maps ``"setpoint_m"`` and ``"apex_foot_height_m"`` to 1-D arrays
    (or lists) of one length; records without them, or without set-points (an open-loop run),
    are a `ParameterError` naming ``hops``."""
    columns = ("setpoint_m", "apex_foot_height_m")
    if not (isinstance(hops, Mapping) and all(c in hops for c in columns)):
        got = (
            f"the columns {sorted(map(str, hops))}"
            if isinstance(hops, Mapping)
            else f"a {type(hops).__name__}"
        )
        raise ParameterError(
            f"hops must be a run's hop records with the columns {columns}, got {got}", "hops"
        )
    try:
        sp = real_array("hops", hops["setpoint_m"])
        h = real_array("hops", hops["apex_foot_height_m"])
    except ParameterError:
        raise ParameterError(f"hops: {columns} must be arrays of real numbers", "hops") from None
    if sp.ndim != 1 or h.shape != sp.shape:
        raise ParameterError(
            f"hops: {columns} must be 1-D of one length, got shapes {sp.shape}, {h.shape}", "hops"
        )
    if sp.size == 0 or not np.all(np.isfinite(sp)):
        raise ParameterError("the run has no set-points (open-loop controls)", "hops")
    if np.any(np.isinf(h)):
        raise ParameterError("hops: the apex heights must be finite (NaN: a lost reading)", "hops")
    band = _check_band(band)
    changes = [0] + [i for i in range(1, sp.size) if sp[i] != sp[i - 1]]
    out = StepResponse()
    for k, start in enumerate(changes):
        end = changes[k + 1] if k + 1 < len(changes) else sp.size
        out.change_hops.append(start)
        out.setpoints_m.append(float(sp[start]))
        # Checked once above: the core's count directly (a NaN height counts as outside the band).
        h_step, sp_step = np.ascontiguousarray(h[start:end]), np.ascontiguousarray(sp[start:end])
        out.hops_to_settle.append(_core.settling_hop(h_step, sp_step, 0, band.relative, band.absolute_m))
    return out


class InverseMapPD:
    """A predictive controller from the simulator's one-hop map (`hopper.analysis.OneHopMap`):
    on a set-point change it applies the control that the map says brings the robot from its
    current apex to the new set-point in one hop, then the control that holds the set-point,
    and from there the incremental PD law (eq 20) corrects the remaining error. It is the
    model-based counterpart of the paper's Neuro-PD (whose inverse model is a trained network).
    A Python controller: it runs through the callback interface."""

    def __init__(
        self,
        hop_map: Any,
        setpoint: SetpointLike,
        kp: float,
        kd: float,
        sign: float,
        limits: tuple[float, float],
    ) -> None:
        from .analysis import OneHopMap, _increasing

        if not isinstance(hop_map, OneHopMap):
            raise ParameterError(
                f"hop_map must be a hopper.analysis.OneHopMap, got {hop_map!r:.80}", "hop_map"
            )
        # The inverse interpolates along both axes of the map: the heights, checked as
        # fewest_hops checks them, and the controls.
        _increasing(hop_map.heights_m, "hop_map")
        if np.any(np.diff(hop_map.controls) <= 0):
            raise ParameterError("hop_map: its controls must increase (they are interpolated)", "hop_map")
        self.map = hop_map
        self.points = _points(setpoint)
        self.kp, self.kd = real("kp", kp, finite=True), real("kd", kd, finite=True)
        self.sign = real("sign", sign, finite=True)
        pair = _limits(limits)
        if pair is None or not all(map(np.isfinite, pair)) or pair[0] > pair[1]:
            raise ParameterError(f"limits must be (low, high) with low <= high, got {limits!r}", "limits")
        self.limits = pair
        self.u = float("nan")
        self.last_height: float | None = None
        self.hold_next = False

    def setpoint(self, index: int, start_s: float = 0.0) -> float:
        return [h for a, h in self.points if a <= index][-1]

    def _inverse(self, from_m: float, to_m: float) -> float:
        """The control whose one-hop map value from `from_m` is closest to `to_m`."""
        rows = np.array([np.interp(from_m, self.map.heights_m, col) for col in self.map.next_m.T])
        finite = np.isfinite(rows)
        u = self.map.controls[finite]
        values = rows[finite]
        fine = np.linspace(u.min(), u.max(), 401)
        interpolated = np.interp(fine, u, values)
        return float(np.clip(fine[np.argmin(np.abs(interpolated - to_m))], *self.limits))

    def control(self, index: int, last_hop: dict[str, float] | None) -> float:
        target = self.setpoint(index)
        height = 0.0 if last_hop is None else float(last_hop["measured_apex_m"])
        changed = last_hop is None or target != self.setpoint(index - 1)
        if changed:
            self.u = self._inverse(height, target)
            self.hold_next = True
        elif self.hold_next:
            self.u = self._inverse(target, target)
            self.hold_next = False
        else:
            error = target - height
            derivative = 0.0 if self.last_height is None else -(height - self.last_height)
            self.u = float(
                np.clip(self.u + self.sign * (self.kp * error + self.kd * derivative), *self.limits)
            )
        self.last_height = height
        return self.u
