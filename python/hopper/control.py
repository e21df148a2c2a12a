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

from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np

from . import _core
from .errors import ParameterError

SetpointLike = float | Sequence[tuple[float, float]]


class HopControllerProtocol(Protocol):
    """What a Python controller provides (``setpoint`` is optional, for the hop records)."""

    def control(self, index: int, last_hop: dict[str, float] | None) -> float: ...


def control_limits(params: _core.Params, control_variable: str) -> tuple[float, float]:
    """The actuator limits of a control variable: ``"stroke"`` (m, eq 19) or ``"duty"`` (eq 16)."""
    if control_variable == "duty":
        return float(params.duty_cycle_min), float(params.duty_cycle_max)
    if control_variable == "stroke":
        return float(params.control_stroke_min_m), float(params.control_stroke_max_m)
    raise ParameterError(
        f"control_variable must be 'stroke' or 'duty', got {control_variable!r}", "control_variable"
    )


def _points(setpoint: SetpointLike) -> list[tuple[float, float]]:
    if isinstance(setpoint, (int, float)):
        return [(0.0, float(setpoint))]
    points = [(float(a), float(h)) for a, h in setpoint]
    if not points:
        raise ParameterError("the set-point schedule needs at least one point", "setpoint")
    return points


@dataclass(frozen=True)
class BuiltinController:
    """Base of the controllers that run in Rust. ``setpoint`` is a height (m) or a schedule of
    ``(from, height_m)`` steps counted in hops (``basis="hop"``) or seconds (``basis="time"``)."""

    setpoint: SetpointLike
    initial: float | None = None
    sign: float | None = None
    limits: tuple[float, float] | None = None
    basis: str = "hop"

    def spec(self) -> dict[str, Any]:
        """The dict the core builds the controller from."""
        spec: dict[str, Any] = {
            "setpoints": _points(self.setpoint),
            "basis": self.basis,
            "initial": self.initial,
            "sign": self.sign,
            "limits": self.limits,
        }
        spec.update(self._law())
        return spec

    def _law(self) -> dict[str, Any]:
        raise NotImplementedError

    def setpoints(self, n_hops: int) -> np.ndarray:
        """The set-point of each of the first ``n_hops`` hops (hop basis only)."""
        if self.basis != "hop":
            raise ValueError("setpoints(n) needs a hop-based schedule; use the hop records instead")
        points = _points(self.setpoint)
        out = np.empty(n_hops)
        for i in range(n_hops):
            out[i] = [h for a, h in points if a <= i][-1]
        return out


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
        return {"law": "pid", "kp": self.kp, "ki": self.ki, "kd": self.kd, "windup": self.windup}


@dataclass(frozen=True)
class RLS:
    """Online adaptation of a Neuro-PD's output layer by recursive least squares: after each
    hop the net learns, in hindsight, the control that took the robot from where it was to the
    apex it reached. ``forgetting`` in (0, 1] discounts old hops; ``initial_covariance`` sets
    how fast the first hops move the weights (normalised units)."""

    forgetting: float = 0.95
    initial_covariance: float = 1.0


@dataclass(frozen=True)
class NeuroPD(BuiltinController):
    """The paper's Neuro-PD (section 7), in Rust: ``mode="on_change"`` lets the inverse-dynamics
    net (`hopper.neural.Network`; ``"default"`` is the shipped one) set the control on each
    set-point change and, in the next hop, the control that holds the new height, then the
    incremental PD (eq 20) takes over; ``mode="feedforward"`` adds the net's control every hop
    to an integrating PD correction. ``adapt=RLS()`` updates the net's output layer from every
    hop. ``initial_apex_m``: the height the run starts from, if known (lets a net that does not
    read the last hop act on the first hop). `band` (default +-5 % or +-1 cm) ends the net's
    hops after a change."""

    kp: float = 0.3
    kd: float = 0.1
    model: Any = "default"
    mode: str = "on_change"
    adapt: RLS | None = None
    initial_apex_m: float | None = None
    band: Band | None = None

    def network(self) -> Any:
        from .neural import Network

        return self.model if isinstance(self.model, Network) else Network.load(self.model)

    def _law(self) -> dict[str, Any]:
        adapt = None
        if self.adapt is not None:
            adapt = {"forgetting": self.adapt.forgetting, "initial_covariance": self.adapt.initial_covariance}
        return {
            "law": "neuro",
            "kp": self.kp,
            "kd": self.kd,
            "model": self.network().core,
            "mode": self.mode,
            "adapt": adapt,
            "initial_apex_m": self.initial_apex_m,
            "band_relative": (self.band or DEFAULT_BAND).relative,
            "band_absolute_m": (self.band or DEFAULT_BAND).absolute_m,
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

    def as_tuple(self) -> tuple[float, float, float, float]:
        return (self.ir_rate_hz, self.ir_noise_m, self.ir_cutoff_hz, self.encoder_resolution_m)


@dataclass(frozen=True)
class Band:
    """The settling band: ``|H - H_d| <= max(relative * H_d, absolute_m)``; by default +-5 % or
    +-1 cm, whichever is wider."""

    relative: float = 0.05
    absolute_m: float = 0.01


DEFAULT_BAND = Band()


def settling_hops(
    heights: np.ndarray, setpoints: np.ndarray, start: int = 0, band: Band = DEFAULT_BAND
) -> int | None:
    """Hops after ``start`` until the apex heights enter the band around their set-points and
    stay there to the end of the series (1 = already inside on hop ``start``); None if they
    never do. The one definition of settling used everywhere in hopper."""
    h = np.ascontiguousarray(heights, dtype=np.float64)
    s = np.ascontiguousarray(setpoints, dtype=np.float64)
    if h.shape != s.shape:
        raise ValueError(f"heights {h.shape} and setpoints {s.shape} differ in shape")
    result: int | None = _core.settling_hop(h, s, int(start), band.relative, band.absolute_m)
    return result


@dataclass
class StepResponse:
    """Per-hop settling after each set-point change of a closed-loop run."""

    change_hops: list[int] = field(default_factory=list)
    setpoints_m: list[float] = field(default_factory=list)
    hops_to_settle: list[int | None] = field(default_factory=list)


def step_responses(hops: dict[str, np.ndarray], band: Band = DEFAULT_BAND) -> StepResponse:
    """Settling after every set-point change in a run's hop records (each change is judged up
    to the next one)."""
    sp = hops["setpoint_m"]
    h = hops["apex_foot_height_m"]
    if sp.size == 0 or not np.all(np.isfinite(sp)):
        raise ValueError("the run has no set-points (open-loop controls)")
    changes = [0] + [i for i in range(1, sp.size) if sp[i] != sp[i - 1]]
    out = StepResponse()
    for k, start in enumerate(changes):
        end = changes[k + 1] if k + 1 < len(changes) else sp.size
        out.change_hops.append(start)
        out.setpoints_m.append(float(sp[start]))
        out.hops_to_settle.append(settling_hops(h[start:end], sp[start:end], 0, band))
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
        self.map = hop_map
        self.points = _points(setpoint)
        self.kp, self.kd, self.sign = kp, kd, sign
        self.limits = limits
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
