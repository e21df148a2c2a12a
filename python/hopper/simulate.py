"""One simulated run: `simulate(params, hops=..., control=...)` and its result."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Union

import numpy as np
import numpy.typing as npt

from . import _core
from ._checks import flag, integer, real, real_array
from ._checks import seed as checked_seed
from ._checks import sensors as checked_sensors
from .control import BuiltinController, HopControllerProtocol, Sensors
from .errors import InterruptedRun, ParameterError

#: Timing strategies: what the per-hop control means.
TIMINGS = ("stroke", "touchdown", "closed")
METHODS = ("auto", "rodas5p", "dopri5", "tsit5")

#: Columns of `SimulationResult.hops` (one row per hop).
HOP_COLUMNS = (
    "hop",
    "control",
    "setpoint_m",
    "measured_apex_m",
    "start_time_s",
    "touchdown_time_s",
    "pressurise_time_s",
    "liftoff_time_s",
    "exhaust_time_s",
    "apex_time_s",
    "apex_foot_height_m",
    "apex_body_height_m",
    "apex_stroke_m",
    "min_stroke_m",
    "max_stroke_m",
    "peak_pressure_pa",
    "apex_energy_j",
    "steps",
    "events",
)

ControlLike = Union[float, "npt.ArrayLike", BuiltinController, HopControllerProtocol, None]


def _short(values: np.ndarray) -> str:
    """A 1-D array as its first and last few values (a result's repr)."""
    shown = [f"{v:.4g}" for v in values[:3]]
    if values.size > 5:
        shown.append("...")
    shown += [f"{v:.4g}" for v in values[max(3, values.size - 2) :]]
    return "[" + ", ".join(shown) + "]"


def hops_repr(hops: dict[str, np.ndarray]) -> str:
    """The per-hop columns in a repr: their count and the apex heights, not every array."""
    n = int(hops["hop"].shape[0]) if "hop" in hops else 0
    apex = hops.get("apex_foot_height_m")
    heights = f", apex_foot_height_m={_short(apex)}" if apex is not None and n else ""
    return f"{n} hops{heights}"


@dataclass(frozen=True, repr=False)
class SimulationResult:
    """What `simulate` returns.

    `hops` maps each name in `HOP_COLUMNS` to a numpy array with one entry per completed hop.
    `trajectory` (with `record=True`) maps time_s, foot/body height and velocity, stroke_m,
    pressure_pa, valve (0 closed, 1 supply, 2 exhaust), ground_contact and energy_j to arrays
    sampled at every accepted step and every event. `status` is "completed", "stalled" (no apex
    within `hop_timeout_s`: the robot stopped hopping, or a hop outlasted the timeout),
    "time_limit" or "interrupted".
    """

    params: _core.Params
    timing: str
    hops: dict[str, np.ndarray]
    trajectory: dict[str, np.ndarray] | None
    status: str
    final_time_s: float
    final_state: np.ndarray
    stats: dict[str, int]
    seed: int | None = None
    options: dict[str, Any] = field(default_factory=dict)

    @property
    def n_hops(self) -> int:
        """Number of completed hops."""
        return int(self.hops["hop"].shape[0])

    def __repr__(self) -> str:
        # A summary: the arrays are in `hops` and `trajectory`, the parameters in `params`.
        samples = "None" if self.trajectory is None else f"<{self.trajectory['time_s'].size} samples>"
        return (
            f"SimulationResult(status={self.status!r}, timing={self.timing!r}, {hops_repr(self.hops)}, "
            f"final_time_s={self.final_time_s:.4g}, trajectory={samples}, seed={self.seed!r})"
        )

    def table(self) -> str:
        """A per-hop text table of apex heights, stroke and pressure extremes."""
        h = self.hops
        closed = self.n_hops > 0 and bool(np.all(np.isfinite(h["setpoint_m"])))
        lines = [
            f"{'hop':>4} {'control':>8} "
            + (f"{'set [m]':>8} " if closed else "")
            + f"{'apex t [s]':>10} {'foot [m]':>9} {'body [m]':>9} {'min x [m]':>9} {'P max [kPa]':>11}"
        ]
        for i in range(self.n_hops):
            # The valve stays shut under closed timing: no control to show.
            control = f"{'-':>8}" if self.timing == "closed" else f"{h['control'][i]:>8.4f}"
            lines.append(
                f"{int(h['hop'][i]):>4} {control} "
                + (f"{h['setpoint_m'][i]:>8.3f} " if closed else "")
                + f"{h['apex_time_s'][i]:>10.4f} "
                f"{h['apex_foot_height_m'][i]:>9.4f} {h['apex_body_height_m'][i]:>9.4f} "
                f"{h['min_stroke_m'][i]:>9.4f} {h['peak_pressure_pa'][i] / 1e3:>11.1f}"
            )
        return "\n".join(lines)


def _controls(control: ControlLike, hops: int, timing: str) -> np.ndarray:
    if timing == "closed" and control is None:
        return np.zeros(1)
    values = real_array("control", control)
    if values.ndim == 0:
        values = values.reshape(1)
    if values.ndim != 1 or values.size == 0:
        raise ParameterError("control must be a number or a 1-D sequence with one value per hop", "control")
    if timing != "closed" and not np.all(np.isfinite(values)):
        bad = int(np.flatnonzero(~np.isfinite(values))[0])
        raise ParameterError(f"control[{bad}] must be finite, got {values[bad]}", "control")
    if values.size not in (1, hops) and values.size < hops:
        raise ParameterError(
            f"control has {values.size} values for {hops} hops (give 1 or at least {hops})", "control"
        )
    return np.ascontiguousarray(values)


def simulate(
    params: _core.Params,
    *,
    hops: int,
    control: ControlLike = None,
    timing: str = "stroke",
    control_variable: str | None = None,
    rtol: float = 1e-6,
    atol: npt.ArrayLike | None = None,
    method: str = "auto",
    record: bool = False,
    seed: int | None = None,
    initial_foot_height_m: float = 0.0,
    initial_stroke_m: float | None = None,
    exhaust_delay_after_liftoff_s: float = 0.0,
    hop_timeout_s: float = 5.0,
    max_time_s: float | None = None,
    max_steps_per_hop: int = 200_000,
    max_events_per_instant: int = 64,
    sensors: Sensors | None = None,
) -> SimulationResult:
    """Simulates `hops` hops of the robot, from rest in the air at `initial_foot_height_m`.

    `control` is a controller (`hopper.control.PD(...)` etc., or any object with a
    `control(index, last_hop)` method), or a fixed per-hop control (a number, or one value per
    hop): with `timing="stroke"`
    the stroke (m) at which pressurisation starts during the compression, with
    `timing="touchdown"` the PWM duty cycle applied from touchdown to lift-off; ignored with
    `timing="closed"` (valve closed: the drop test). Values are clamped to the actuator limits
    of `params` (eqs 16 and 19); the applied value is in `hops["control"]`. With
    `control_variable="duty"` under stroke timing the control is the duty cycle and the
    pressurisation starts at `params.pressurise_stroke_m`.

    The run ends early, without error, if a hop reaches no apex within `hop_timeout_s`
    (`status="stalled"`: the robot stopped hopping; a drop from tens of metres, whose first hop
    lasts longer than the default 5 s, needs a longer timeout) or `max_time_s` passes. Ctrl-C
    raises `InterruptedRun` whose `result` keeps the hops finished.
    `sensors` (a `hopper.control.Sensors`) puts the real robot's measurement path between the
    robot and the controller: `hops["measured_apex_m"]` is what it reads. `seed` seeds the
    sensor noise (each sample's draw depends only on the seed and the sample's index); the
    simulator itself is deterministic.
    `method` picks the integrator: `"auto"` (Tsitouras 5(4) on the non-stiff stretches and
    Rodas5P on the stiff ones, at rtol 1e-6 to 1e-5; Rodas5P throughout at other tolerances),
    `"rodas5p"`, `"tsit5"` or `"dopri5"` (docs/solver.md; the explicit two are for checks: on a
    ground stiffer than about 1e7 N/m for `"tsit5"`, 1e8 for `"dopri5"`, their apexes go wrong
    at the usual tolerances).
    A solver failure raises a `SolverError` subclass carrying the time `t` and `state`: more
    than `max_events_per_instant` events at one instant (Zeno behaviour) is a `ChatteringError`
    (a touchdown from flight is two, the contact and the stick of leg and body it breaks, so a
    hop needs at least 2), more than `max_steps_per_hop` steps in a hop a `TooManyStepsError`.
    """
    if not isinstance(params, _core.Params):
        raise TypeError(f"params must be a hopper.Params, got {type(params).__name__}")
    if not isinstance(timing, str) or timing not in TIMINGS:
        raise ParameterError(f"timing must be one of {TIMINGS}, got {timing!r}", "timing")
    if method not in METHODS:
        raise ParameterError(f"method must be one of {METHODS}, got {method!r}", "method")
    hops = integer("hops", hops)
    if seed is not None:
        seed = integer("seed", seed, minimum=-(2**63))
    record = flag("record", record)
    if control is None and timing != "closed":
        raise ParameterError("control is required unless timing='closed'", "control")
    controller: Any = None
    if isinstance(control, BuiltinController):
        controller = control.spec()
        controls = np.zeros(1)
    elif callable(getattr(control, "control", None)):
        controller = control
        controls = np.zeros(1)
    else:
        controls = _controls(control, hops, timing)
    atol_values = None
    if atol is not None:
        try:
            atol_array = np.broadcast_to(np.asarray(atol, dtype=np.float64), (5,))
        except (TypeError, ValueError) as err:
            raise ParameterError(
                f"atol must be one number or five (one per state component), got {atol!r}", "atol"
            ) from err
        atol_values = [float(a) for a in atol_array]
    if control_variable not in (None, "stroke", "duty"):
        raise ParameterError(
            f"control_variable must be 'stroke', 'duty' or None, got {control_variable!r}", "control_variable"
        )
    options: dict[str, Any] = {
        "timing": timing,
        "control_variable": control_variable,
        "rtol": real("rtol", rtol),
        "atol": atol_values,
        "method": method,
        "initial_foot_height_m": real("initial_foot_height_m", initial_foot_height_m),
        "initial_stroke_m": None if initial_stroke_m is None else real("initial_stroke_m", initial_stroke_m),
        "exhaust_delay_after_liftoff_s": real("exhaust_delay_after_liftoff_s", exhaust_delay_after_liftoff_s),
        "hop_timeout_s": real("hop_timeout_s", hop_timeout_s),
        "max_time_s": None if max_time_s is None else real("max_time_s", max_time_s),
        "max_steps_per_hop": integer("max_steps_per_hop", max_steps_per_hop, minimum=1),
        "max_events_per_instant": integer(
            "max_events_per_instant", max_events_per_instant, minimum=1, maximum=2**32 - 1
        ),
        "record": bool(record),
        "sensors": checked_sensors(sensors),
        "seed": 0 if seed is None else checked_seed("seed", seed),
    }
    raw = _core.simulate(params, hops, controls, controller=controller, **options)
    result = SimulationResult(
        params=params,
        timing=timing,
        hops=raw["hops"],
        trajectory=raw["trajectory"],
        status=raw["status"],
        final_time_s=raw["final_time_s"],
        final_state=raw["final_state"],
        stats=raw["stats"],
        seed=None if seed is None else int(seed),
        options=options,
    )
    if result.status == "interrupted":
        message = f"interrupted after {result.n_hops} hops at t = {result.final_time_s:.3f} s"
        interrupted = InterruptedRun(message)
        interrupted.result = result
        raise interrupted
    return result
