"""Closed-loop analyses: Monte-Carlo of hops to settle, the one-hop map and the fewest-hops lower
bound, and Ziegler-Nichols step-response tuning."""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np
import numpy.typing as npt

from . import _core
from ._checks import choice, integer, real, real_array, real_vector
from ._checks import params as checked_params
from .batch import simulate_many
from .control import (
    DEFAULT_BAND,
    PD,
    PID,
    Band,
    BuiltinController,
    P,
    _check_band,
    _points,
    control_limits,
    settling_hops,
)
from .errors import HopperError, ParameterError

#: Parameters perturbed by default in the closed-loop Monte-Carlo (issue: masses, friction,
#: supply pressure, valve delay).
MONTE_CARLO_FIELDS = (
    "leg_mass_kg",
    "body_mass_kg",
    "static_friction_n",
    "dynamic_friction_n",
    "viscous_friction_n_s_m",
    "supply_pressure_pa",
    "valve_delay_s",
)


def _spread(value: Any) -> float:
    spread = real("spread", value, finite=True)
    if not 0.0 <= spread < 1.0:
        raise ParameterError(f"spread must lie in [0, 1), got {spread:g}", "spread")
    return spread


def _fields(fields: Any, base: dict[str, Any], *, allow_empty: bool) -> list[str]:
    """`fields` as a list of the names of numeric parameters, else a `ParameterError` naming it."""
    if isinstance(fields, (str, bytes)) or not isinstance(fields, Iterable):
        raise ParameterError(f"fields must be a list of parameter names, got {fields!r}", "fields")
    names = list(fields)
    known = {f["name"] for f in _core.param_fields()}
    unknown = [f for f in names if not (isinstance(f, str) and f in known)]
    if unknown or not (names or allow_empty):
        raise ParameterError(f"fields: {unknown or 'none'} given, not numeric parameters", "fields")
    text = [f for f in names if isinstance(base[f], str)]
    if text:
        raise ParameterError(f"fields: {text} are not numeric parameters", "fields")
    return names


def _grid(name: str, values: Any) -> np.ndarray:
    """`values` as a 1-D, non-empty array of finite real numbers (not bools), else a
    `ParameterError` naming it."""
    return real_vector(name, values, min_len=1, finite=True)


def _check_map(obj: Any, axes: tuple[str, str], values: str, labels: str) -> None:
    """Stores a frozen map's two axes as checked grids (1-D, non-empty, finite) and its `values`
    as a float array of the shape (first axis, second axis); else a `ParameterError` naming them."""
    for name in axes:
        object.__setattr__(obj, name, _grid(name, getattr(obj, name)))
    table = real_array(values, getattr(obj, values))
    shape = tuple(getattr(obj, name).size for name in axes)
    if table.shape != shape:
        raise ParameterError(f"{values} must have the shape ({labels}) {shape}, got {table.shape}", values)
    object.__setattr__(obj, values, table)


def _increasing(heights_m: np.ndarray, name: str) -> None:
    """A one-hop map's start heights are interpolated between: they must increase."""
    if np.any(np.diff(heights_m) <= 0):
        raise ParameterError(
            f"{name}: the one-hop map interpolates between its start heights (heights_m): they must "
            f"increase, got {heights_m.tolist()!r:.80}",
            name,
        )


def perturbed(
    params: _core.Params,
    runs: int,
    spread: float = 0.10,
    fields: Sequence[str] = MONTE_CARLO_FIELDS,
    seed: int = 0,
) -> list[_core.Params]:
    """`runs` parameter sets with each field drawn uniformly within +-`spread` of `params`.
    The draws depend only on `seed` (not on threads); the static friction is kept at or above
    the sliding one, as the model requires.

    `runs` and `seed` are integers >= 0, `spread` a number in [0, 1) and `fields` a list of
    numeric parameter names, else a `ParameterError` naming them; so is a draw that takes a
    parameter out of its range (`spread`)."""
    checked_params(params)
    runs = integer("runs", runs, 0)
    seed = integer("seed", seed, 0)
    spread = _spread(spread)
    base = params.to_dict()
    fields = _fields(fields, base, allow_empty=True)
    rng = np.random.default_rng(seed)
    factors = rng.uniform(1.0 - spread, 1.0 + spread, size=(runs, len(fields)))
    out = []
    for row in factors:
        changes = {name: float(base[name]) * f for name, f in zip(fields, row, strict=True)}
        if "dynamic_friction_n" in changes or "static_friction_n" in changes:
            sf = changes.get("static_friction_n", float(base["static_friction_n"]))
            df = changes.get("dynamic_friction_n", float(base["dynamic_friction_n"]))
            changes["dynamic_friction_n"] = min(df, sf)
        try:
            out.append(params.replace(**changes))
        except ParameterError as err:
            raise ParameterError(
                f"spread: +-{spread:g} takes {err.name or 'a parameter'} out of its range ({err}); use a "
                "smaller spread, or leave the parameter out of fields",
                "spread",
            ) from err
    return out


@dataclass(frozen=True, repr=False)
class MonteCarloResult:
    """Hops to settle (NaN: not settled within the run) per controller, one entry per run."""

    hops_to_settle: dict[str, np.ndarray]
    runs: int
    spread: float
    setpoint_m: float

    def __repr__(self) -> str:
        # The share settled and the median per controller; the runs are in `hops_to_settle`.
        shown = []
        for name, h in self.hops_to_settle.items():
            settled = np.isfinite(h)
            median = f", median {np.nanmedian(h):g}" if settled.any() else ""
            shown.append(f"{name}: {settled.mean():.0%} settled{median}" if h.size else f"{name}: no runs")
        fields = [f"runs={self.runs}", f"spread={self.spread:g}", f"setpoint_m={self.setpoint_m:g}"]
        return f"MonteCarloResult({', '.join(fields + (['; '.join(shown)] if shown else []))})"

    def table(self) -> str:
        """Median, 95th percentile and share settled, per controller (Markdown)."""
        lines = ["| controller | median | 95th percentile | settled |", "|---|---|---|---|"]
        for name, h in self.hops_to_settle.items():
            if h.size == 0:
                lines.append(f"| {name} | nan | nan | no runs |")
                continue
            settled = np.isfinite(h)
            med = np.nanmedian(h) if settled.any() else float("nan")
            p95 = np.nanpercentile(h, 95) if settled.any() else float("nan")
            lines.append(f"| {name} | {med:.0f} | {p95:.0f} | {settled.mean():.1%} |")
        return "\n".join(lines)


def closed_loop_monte_carlo(
    params: _core.Params,
    controllers: Mapping[str, tuple[BuiltinController, str | None]],
    *,
    runs: int = 1000,
    spread: float = 0.10,
    hops: int = 30,
    seed: int = 0,
    band: Band = DEFAULT_BAND,
    threads: int = 0,
) -> MonteCarloResult:
    """Runs every controller (with its control variable, e.g. `(PD(...), None)` or
    `(PID(...), "duty")`) on the same `runs` perturbed robots and counts the hops to settle on
    its set-point (constant set-point controllers).

    The set-point of each controller must be constant (a number, or a schedule, on either basis,
    whose heights are all the same): the count is the hops to settle from the standing start.
    `seed` is an integer >= 0 (default 0): the same seed gives the same robots and the same
    counts, for any `threads`. `runs` and `hops` are integers >= 1, `spread` a number in [0, 1).
    Everything, the controllers included, is checked before the first run; a bad argument is a
    `ParameterError` naming it."""
    checked_params(params)
    runs = integer("runs", runs, 1)
    hops = integer("hops", hops, 1)
    seed = integer("seed", seed, 0)
    spread = _spread(spread)
    _check_band(band)
    if not isinstance(controllers, Mapping) or not controllers:
        raise ParameterError(
            "controllers must map names to (controller, control_variable) pairs", "controllers"
        )
    setpoints: dict[str, float] = {}
    for name, entry in controllers.items():
        if not (
            isinstance(entry, tuple)
            and len(entry) == 2
            and isinstance(entry[0], BuiltinController)
            and (entry[1] is None or isinstance(entry[1], str))
        ):
            raise ParameterError(
                f"controllers[{name!r}] must be a (built-in controller, control_variable or None) pair, "
                f"got {entry!r}",
                "controllers",
            )
        controller, variable = entry
        heights = {h for _, h in _points(controller.setpoint)}
        if len(heights) != 1:
            raise ParameterError(
                f"controllers[{name!r}]: the Monte-Carlo needs a constant set-point, got the "
                f"{controller.basis}-based schedule {controller.setpoint!r}",
                "controllers",
            )
        setpoints[name] = heights.pop()
        # Zero hops: the core checks the controller and its control variable without running.
        simulate_many([params], hops=0, control=controller, control_variable=variable, threads=1)
    robots = perturbed(params, runs, spread, seed=seed)
    out: dict[str, np.ndarray] = {}
    setpoint = float("nan")
    for name, (controller, variable) in controllers.items():
        results = simulate_many(
            robots, hops=hops, control=controller, control_variable=variable, threads=threads
        )
        counts = np.full(runs, np.nan)
        for i, r in enumerate(results):
            if r.hops["hop"].size == hops:
                n = settling_hops(r.hops["apex_foot_height_m"], r.hops["setpoint_m"], 0, band)
                counts[i] = np.nan if n is None else n
        out[name] = counts
        setpoint = setpoints[name]
    return MonteCarloResult(hops_to_settle=out, runs=runs, spread=spread, setpoint_m=setpoint)


@dataclass(frozen=True)
class OneHopMap:
    """Apex height after one hop (`next_m[i, j]`) from an apex at `heights_m[i]` with the
    control `controls[j]` (leg hanging at full stroke, chamber exhausted: the state at an apex).

    Array-likes are stored as float arrays: `heights_m` and `controls` 1-D, non-empty and
    finite, `next_m` of shape `(heights, controls)` (NaN: a stalled hop), `control_variable`
    "stroke" or "duty"; anything else is a `ParameterError` naming it."""

    heights_m: np.ndarray
    controls: np.ndarray
    next_m: np.ndarray
    control_variable: str

    def __post_init__(self) -> None:
        _check_map(self, ("heights_m", "controls"), "next_m", "heights, controls")
        choice("control_variable", self.control_variable, ("stroke", "duty"))

    def reachable(self, height_m: float) -> tuple[float, float]:
        """Lowest and highest apex reachable in one hop from `height_m` (interpolated).

        Interpolation needs increasing start heights: a map whose `heights_m` do not increase
        is a `ParameterError` naming `heights_m`, as `fewest_hops` refuses it."""
        _increasing(self.heights_m, "heights_m")
        # A start height from which every control stalls has no reach (NaN), and neither has a
        # height between it and the next: the map cannot say what happens there.
        hopping = np.isfinite(self.next_m).any(axis=1)
        rows = np.where(hopping[:, None], self.next_m, 0.0)
        lowest = np.where(hopping, np.min(np.where(np.isfinite(rows), rows, np.inf), axis=1), np.nan)
        highest = np.where(hopping, np.max(np.where(np.isfinite(rows), rows, -np.inf), axis=1), np.nan)
        lo = np.interp(height_m, self.heights_m, lowest)
        hi = np.interp(height_m, self.heights_m, highest)
        return float(lo), float(hi)


def one_hop_map(
    params: _core.Params,
    heights_m: npt.ArrayLike,
    controls: npt.ArrayLike,
    control_variable: str | None = None,
    threads: int = 0,
) -> OneHopMap:
    """The simulator's one-hop map on a grid of start heights and controls (one batch run per
    grid point; a start height of 0 is the standing start). Stalled hops give NaN. The grids are
    1-D, non-empty and finite, else a `ParameterError` naming them."""
    checked_params(params)
    h = _grid("heights_m", heights_m)
    if np.any(h < 0) or np.any(h > 100):
        bad = float(h[(h < 0) | (h > 100)][0])
        raise ParameterError(f"heights_m must lie in [0, 100] m, got {bad:g}", "heights_m")
    u = _grid("controls", controls)
    hh, uu = np.meshgrid(h, u, indexing="ij")
    runs = simulate_many(
        [params] * hh.size,
        hops=1,
        control=uu.reshape(-1, 1),
        control_variable=control_variable,
        initial_foot_height_m=hh.ravel().tolist(),
        hop_timeout_s=3.0,
        threads=threads,
    )
    nxt = np.array([r.hops["apex_foot_height_m"][0] if r.hops["hop"].size else np.nan for r in runs])
    return OneHopMap(h, u, nxt.reshape(hh.shape), control_variable or "stroke")


def fewest_hops(
    hop_map: OneHopMap, start_m: float, target_m: float, band: Band = DEFAULT_BAND, max_hops: int = 50
) -> int | None:
    """Lower bound on the hops any controller within the actuator limits needs to bring the
    apex from `start_m` into the settling band of `target_m`: the reachable set after k hops is
    propagated as an interval through the one-hop map (it is connected: the map is continuous in
    the control). None if the band is not reachable within `max_hops`.

    The map is not extrapolated: `start_m` must lie within its start heights (`heights_m`), and
    `target_m` be a set-point in (0, 10] m, else a `ParameterError` naming the argument; if the
    propagated interval leaves the map's heights before the band is reached, or its start
    heights do not increase, the map does not fit the bound and that is a `ParameterError`
    naming `hop_map`."""
    start = real("start_m", start_m, finite=True)
    target = real("target_m", target_m, finite=True)
    _check_band(band)
    max_hops = integer("max_hops", max_hops, 1)
    if not isinstance(hop_map, OneHopMap):
        raise ParameterError(f"hop_map must be a OneHopMap, got {hop_map!r}", "hop_map")
    _increasing(hop_map.heights_m, "hop_map")
    h_lo, h_hi = float(np.min(hop_map.heights_m)), float(np.max(hop_map.heights_m))
    if not h_lo <= start <= h_hi:
        raise ParameterError(
            f"start_m = {start:g} m lies outside the one-hop map's start heights [{h_lo:g}, {h_hi:g}] m",
            "start_m",
        )
    if not 0.0 < target <= 10.0:
        raise ParameterError(f"target_m must lie in (0, 10] m, got {target:g}", "target_m")
    tol = max(band.relative * target, band.absolute_m)
    lo, hi = start, start
    for k in range(1, max_hops + 1):
        if lo < h_lo or hi > h_hi:
            raise ParameterError(
                f"hop_map: after {k - 1} hop(s) the apex can reach [{lo:.4g}, {hi:.4g}] m, beyond "
                f"the one-hop map's start heights [{h_lo:g}, {h_hi:g}] m: extend heights_m",
                "hop_map",
            )
        grid = np.linspace(lo, hi, 9) if hi > lo else np.array([lo])
        bounds = np.array([hop_map.reachable(x) for x in grid])
        if not np.isfinite(bounds).any():
            return None  # the robot stalls from every height it can reach
        lo, hi = float(np.nanmin(bounds[:, 0])), float(np.nanmax(bounds[:, 1]))
        if lo <= target + tol and hi >= target - tol:
            return k
    return None


@dataclass(frozen=True)
class ZieglerNichols:
    """A first-order-plus-dead-time fit of the open-loop step response (in hops) and the gains
    of the Ziegler-Nichols step-response rules for each law.

    `gain` is per unit of the step the actuator applied (the requested controls clamped to the
    limits), and the controllers start (`initial`) from the applied `u0`."""

    gain: float
    dead_hops: float
    time_constant_hops: float
    p: P
    pd: PD
    pid: PID


#: The smallest change of the apex height (m) a step must cause to be fitted.
MIN_STEP_RESPONSE_M = 1e-4


def ziegler_nichols(
    params: _core.Params,
    setpoint_m: float,
    u0: float,
    u1: float,
    *,
    control_variable: str | None = None,
    hops: int = 25,
    step_hop: int = 10,
    rule: str = "ziegler-nichols",
) -> ZieglerNichols:
    """Ziegler-Nichols step-response tuning (the paper's method) from a simulated step of the
    control from `u0` to `u1` at hop `step_hop`. The response is fitted by Smith's two-point
    method (28.3 % and 63.2 % of the change), with half a hop added to the dead time for the
    per-hop sampling.

    Hops `0 .. step_hop - 1` run at `u0`, the rest at `u1`. The simulator clamps every control to
    the actuator limits, so the process gain is computed from the controls actually applied (the
    run's `hops["control"]`): a step beyond a limit is a smaller step, not a larger gain, and the
    controllers start from the applied `u0`. A step that applies no change (`u0 == u1`, or both
    beyond the same limit), moves the apex by less than `MIN_STEP_RESPONSE_M` or by less than 5
    times the drift of the hop before the step, stalls the robot, or has not settled by the last
    hop cannot be fitted: a `ParameterError` naming `u0`, `u1` or `hops`. `hops` must be >= 4 and
    `step_hop` lie in `1 .. hops - 3` (the final value is the median of the last three hops, all
    after the step).

    The paper's incremental "P" and "PD" laws (eq 20) are the velocity forms of an integral and
    a PI controller, so they get the I and PI rules: `kp` of the incremental law is the integral
    gain `K_I = K_P / T_i` and its `kd` is the proportional gain. The PID gets the PID rule.
    `rule="chr"` uses the Chien-Hrones-Reswick set-point rules without overshoot instead, which
    are gentler (Ziegler-Nichols aims at a quarter decay ratio)."""
    checked_params(params)
    choice("rule", rule, ("ziegler-nichols", "chr"))
    setpoint_m = real("setpoint_m", setpoint_m, finite=True)
    if not 0.0 < setpoint_m <= 10.0:
        raise ParameterError(f"setpoint_m must lie in (0, 10] m, got {setpoint_m:g}", "setpoint_m")
    u0, u1 = real("u0", u0, finite=True), real("u1", u1, finite=True)
    if u0 == u1:
        raise ParameterError(f"u1 must differ from u0 (both {u0:g}): no step", "u1")
    hops = integer("hops", hops, 4)
    step_hop = integer("step_hop", step_hop, 1)
    if step_hop > hops - 3:
        raise ParameterError(
            f"step_hop must lie in 1 .. hops - 3 = {hops - 3} (three hops after the step give the "
            f"final value), got {step_hop}",
            "step_hop",
        )
    sim = _core.simulate(
        params,
        hops,
        np.array([u0] * step_hop + [u1], dtype=np.float64),
        control_variable=control_variable,
        initial_foot_height_m=0.0,
    )
    y = sim["hops"]["apex_foot_height_m"]
    if y.size < hops:
        culprit = "u0" if y.size < step_hop else "u1"
        raise ParameterError(
            f"the step run stalled after {y.size} hops (step at hop {step_hop}); choose another {culprit}",
            culprit,
        )
    applied = sim["hops"]["control"]
    a0, a1 = float(applied[step_hop - 1]), float(applied[step_hop])
    if a0 == a1:
        raise ParameterError(
            f"the step from u0 = {u0:g} to u1 = {u1:g} applies no change: both are clamped to the "
            f"actuator limit {a0:g}",
            "u1",
        )
    y0, y1 = float(y[step_hop - 1]), float(np.median(y[-3:]))
    change = y1 - y0
    drift = abs(float(y[step_hop - 1] - y[step_hop - 2])) if step_hop >= 2 else 0.0
    if abs(change) < max(MIN_STEP_RESPONSE_M, 5.0 * drift):
        raise ParameterError(
            f"the step from {a0:.10g} to {a1:.10g} moves the apex by {change:.3g} m, too little to fit "
            f"(at least {MIN_STEP_RESPONSE_M:g} m and 5 times the drift before the step, {drift:.3g} m): "
            "choose a larger step, or a later step_hop",
            "u1",
        )
    if abs(float(y[-1] - y[-3])) > 0.05 * abs(change):
        raise ParameterError(
            f"the step response has not settled by the last of {hops} hops; run more hops", "hops"
        )
    response = (y[step_hop - 1 :] - y0) / change

    def crossing(level: float) -> float:
        k = int(np.argmax(response >= level))
        if k == 0:
            return 0.0
        return float(k - 1 + (level - response[k - 1]) / (response[k] - response[k - 1]))

    t28, t63 = crossing(0.283), crossing(0.632)
    tau = max(1.5 * (t63 - t28), 0.25)
    # Half a hop is added for the sampling: the controller acts once per hop, on the apex of
    # the hop that just ended (the usual correction of the continuous-time rules).
    dead = max(t63 - tau, 0.0) + 0.5
    gain = change / (a1 - a0)
    sign = 1.0 if gain > 0 else -1.0
    k = abs(gain)
    ratio = tau / (k * dead)
    if rule == "ziegler-nichols":
        kp_p, kp_pi, ti_pi = ratio, 0.9 * ratio, dead / 0.3
        kp_pid, ti_pid, td_pid = 1.2 * ratio, 2.0 * dead, 0.5 * dead
    else:
        kp_p, kp_pi, ti_pi = 0.3 * ratio, 0.35 * ratio, 1.2 * tau
        kp_pid, ti_pid, td_pid = 0.6 * ratio, tau, 0.5 * dead
    gains = (kp_p / ti_pi, kp_pi / ti_pi, kp_pi, kp_pid, kp_pid / ti_pid, kp_pid * td_pid)
    if not all(math.isfinite(g) for g in gains):
        raise HopperError(f"the step response gave non-finite gains {gains}; choose another step")
    return ZieglerNichols(
        gain=gain,
        dead_hops=dead,
        time_constant_hops=tau,
        p=P(setpoint=setpoint_m, initial=a0, sign=sign, kp=kp_p / ti_pi),
        pd=PD(setpoint=setpoint_m, initial=a0, sign=sign, kp=kp_pi / ti_pi, kd=kp_pi),
        pid=PID(
            setpoint=setpoint_m, initial=a0, sign=sign, kp=kp_pid, ki=kp_pid / ti_pid, kd=kp_pid * td_pid
        ),
    )


def _steady(run_hops: dict[str, np.ndarray], hops: int, last: int = 5) -> float:
    h = run_hops["apex_foot_height_m"]
    return float(np.median(h[-last:])) if h.size == hops else float("nan")


@dataclass(frozen=True)
class Map2D:
    """A steady apex height (m, median of the last 5 hops; NaN where the robot stalled) on a grid
    of two quantities."""

    x_name: str
    x: np.ndarray
    y_name: str
    y: np.ndarray
    apex_m: np.ndarray

    def __post_init__(self) -> None:
        # Checked here, not where a plot would fail on it later.
        _check_map(self, ("x", "y"), "apex_m", "x, y")

    #: Display label (with unit) and factor from the stored SI values, per axis quantity name;
    #: for plots only, the stored values stay SI.
    LABELS: ClassVar[dict[str, tuple[str, float]]] = {
        "supply_pressure_pa": ("supply pressure [kPa abs]", 1e-3),
        "stroke": ("pressurisation stroke [cm]", 100.0),
        "duty": ("PWM duty cycle [%]", 100.0),
        "pressurise_stroke_m": ("pressurisation stroke [cm]", 100.0),
        "exhaust_delay_after_liftoff_s": ("exhaust delay after lift-off [ms]", 1e3),
    }

    def axis(self, which: str) -> tuple[str, np.ndarray]:
        """The display label with unit and the values scaled to it of axis `which` ("x" or
        "y"); a quantity not in `LABELS` keeps its name and SI values."""
        choice("which", which, ("x", "y"))
        name, values = (self.x_name, self.x) if which == "x" else (self.y_name, self.y)
        label, factor = self.LABELS.get(name, (name, 1.0))
        return label, np.asarray(values, dtype=np.float64) * factor

    def best(self) -> tuple[float, float, float]:
        """(x, y, apex) of the highest steady apex; a `HopperError` if the robot stalled everywhere."""
        if not np.any(np.isfinite(self.apex_m)):
            raise HopperError("the robot stalled at every point of the map: no steady apex")
        i, j = np.unravel_index(np.nanargmax(self.apex_m), self.apex_m.shape)
        return float(self.x[i]), float(self.y[j]), float(self.apex_m[i, j])


def actuator_sizing(
    params: _core.Params,
    supply_pressures_pa: npt.ArrayLike,
    controls: npt.ArrayLike,
    *,
    control_variable: str | None = None,
    hops: int = 30,
    threads: int = 0,
) -> Map2D:
    """Steady apex height against supply pressure and control (section 3: sizing the actuator and
    the air supply). The grids are 1-D, non-empty and finite (the pressures valid supply
    pressures of `params`) and `hops` an integer >= 1, else a `ParameterError` naming them."""
    checked_params(params)
    ps = _grid("supply_pressures_pa", supply_pressures_pa)
    us = _grid("controls", controls)
    hops = integer("hops", hops, 1)
    try:
        robots = [params.replace(supply_pressure_pa=float(p)) for p in ps for _ in us]
    except ParameterError as err:
        raise ParameterError(f"supply_pressures_pa: {err}", "supply_pressures_pa") from err
    runs = simulate_many(
        robots, hops=hops, control=[[float(u)] for _ in ps for u in us], control_variable=control_variable,
        threads=threads,
    )  # fmt: skip
    apex = np.array([_steady(r.hops, hops) for r in runs]).reshape(ps.size, us.size)
    return Map2D("supply_pressure_pa", ps, control_variable or "stroke", us, apex)


def timing_map(
    params: _core.Params,
    pressurise_strokes_m: npt.ArrayLike,
    exhaust_delays_s: npt.ArrayLike,
    *,
    hops: int = 30,
    threads: int = 0,
) -> Map2D:
    """Steady apex height against the moment pressurisation starts (the stroke during the
    compression) and the moment the chamber exhausts (delay after lift-off): the paper's
    proposed test bed for the timing of muscle activation in jumping.

    The grids are 1-D, non-empty and finite, the strokes within `0 .. params.stroke_m` and the
    delays >= 0, and `hops` an integer >= 1, else a `ParameterError` naming them."""
    checked_params(params)
    xs = _grid("pressurise_strokes_m", pressurise_strokes_m)
    ds = _grid("exhaust_delays_s", exhaust_delays_s)
    hops = integer("hops", hops, 1)
    if np.any(xs < 0.0) or np.any(xs > params.stroke_m):
        raise ParameterError(
            f"pressurise_strokes_m must lie in [0, stroke_m = {params.stroke_m:g}] m, got {xs.tolist()}",
            "pressurise_strokes_m",
        )
    if np.any(ds < 0.0):
        raise ParameterError(f"exhaust_delays_s must be >= 0, got {ds.tolist()}", "exhaust_delays_s")
    # The map explores timings beyond the controllers' operating limits.
    free = params.replace(control_stroke_min_m=0.0, control_stroke_max_m=float(params.stroke_m))
    runs = simulate_many(
        [free] * (xs.size * ds.size),
        hops=hops,
        control=[[float(x)] for x in xs for _ in ds],
        exhaust_delay_after_liftoff_s=[float(d) for _ in xs for d in ds],
        threads=threads,
    )
    apex = np.array([_steady(r.hops, hops) for r in runs]).reshape(xs.size, ds.size)
    return Map2D("pressurise_stroke_m", xs, "exhaust_delay_after_liftoff_s", ds, apex)


@dataclass(frozen=True)
class Sensitivity:
    """Elasticities of the steady apex height, d ln H / d ln p, per parameter (largest first)."""

    names: list[str]
    elasticities: np.ndarray
    apex_m: float

    def table(self) -> str:
        lines = ["| parameter | elasticity |", "|---|---|"]
        lines += [f"| `{n}` | {e:+.3f} |" for n, e in zip(self.names, self.elasticities, strict=True)]
        return "\n".join(lines)


def sensitivity(
    params: _core.Params,
    control: float,
    *,
    fields: Sequence[str] | None = None,
    relative_step: float = 0.05,
    control_variable: str | None = None,
    hops: int = 30,
    threads: int = 0,
) -> Sensitivity:
    """Which parameters move the steady apex height most (section 3: choosing the sensors): central
    differences of ln H against ln p, +-`relative_step`, for every physical parameter that is not
    zero (the actuator limits and the flow regularisation are settings, left out), or the given
    `fields`. Where one side of the step would leave the parameter's range or break a relation
    (the stroke at its limit, a polytropic factor at the heat-capacity ratio), the difference is
    one-sided; a parameter that can move neither way is left out, or, when named in `fields`,
    is a `ParameterError`.

    `control` lies within the actuator limits of `control_variable` (the stroke's by default),
    `relative_step` in (0, 0.5], `fields` is None or a non-empty list of numeric parameter
    names, `hops` an integer >= 1. Every run must hop steadily to the last hop: if the robot of
    `params` does not at `control`, that is a `ParameterError` naming `control` (a `HopperError`
    if its run failed), and if a stepped robot does not, a `ParameterError` naming
    `relative_step` that says which parameter (a smaller step may keep it hopping)."""
    checked_params(params)
    control = real("control", control, finite=True)
    lo, hi = control_limits(params, control_variable or "stroke")
    if not lo <= control <= hi:
        # Beyond the limits every control is clamped to the limit: the answer would be the
        # limit's, under another name.
        raise ParameterError(
            f"control must lie within the actuator limits [{lo:g}, {hi:g}], got {control:g}", "control"
        )
    relative_step = real("relative_step", relative_step, finite=True)
    if not 0 < relative_step <= 0.5:
        raise ParameterError(f"relative_step must lie in (0, 0.5], got {relative_step!r}", "relative_step")
    hops = integer("hops", hops, 1)
    base = params.to_dict()
    if fields is not None:
        fields = _fields(fields, base, allow_empty=False)
    settings = ("control_stroke_", "duty_cycle_", "flow_linearisation_ratio")
    names = [
        f["name"]
        for f in _core.param_fields()
        if (fields is not None and f["name"] in fields)
        or (fields is None and not f["name"].startswith(settings) and base[f["name"]] != 0.0)
    ]
    robots: list[_core.Params] = []
    stepped: list[tuple[str, float]] = []  # per robot: the parameter and its factor
    plan: list[tuple[str, list[tuple[int, float]]]] = []  # name, [(robot index, ln p step)]
    for name in names:
        value = base[name]
        if isinstance(value, str) or value == 0.0:
            if fields is not None:
                raise ParameterError(f"fields: {name} is {value!r}: no relative step", "fields")
            continue
        sides = []
        for sign in (-1, 1):
            try:
                robots.append(params.replace(**{name: float(value) * (1 + sign * relative_step)}))
            except ParameterError:
                continue  # this side would leave the parameter's range or break a relation
            stepped.append((name, 1 + sign * relative_step))
            sides.append((len(robots), float(np.log1p(sign * relative_step))))
        if not sides:
            if fields is not None:
                message = f"fields: {name} cannot move by +-{relative_step:g} either way"
                raise ParameterError(message, "fields")
            continue
        plan.append((name, sides))
    runs = simulate_many(
        [params, *robots], hops=hops, control=control, control_variable=control_variable, threads=threads
    )
    with np.errstate(divide="ignore", invalid="ignore"):
        ln_h = [np.log(_steady(run.hops, hops)) for run in runs]
    for k, (run, value) in enumerate(zip(runs, ln_h, strict=True)):
        if np.isfinite(value):
            continue
        what = f"{run.status} after {run.hops['hop'].size} of {hops} hops" + (
            f": {run.error}" if run.error else ""
        )
        if k == 0:
            message = f"the robot of params does not hop steadily at control = {control!r} ({what})"
            if run.status == "failed":
                raise HopperError(f"{message}: no sensitivity to measure")
            raise ParameterError(f"{message}: no sensitivity to measure; choose another control", "control")
        name, factor = stepped[k - 1]
        raise ParameterError(
            f"relative_step: with {name} at {factor:g} times its value the robot does not hop steadily "
            f"({what}); choose a smaller relative_step, or leave {name} out of fields",
            "relative_step",
        )
    e = []
    for _, sides in plan:
        # Central where both sides exist, else one-sided against the base robot (index 0).
        (i, di), (j, dj) = sides if len(sides) == 2 else ((0, 0.0), sides[0])
        e.append((ln_h[j] - ln_h[i]) / (dj - di))
    order = np.argsort(-np.abs(np.array(e)))
    return Sensitivity([plan[k][0] for k in order], np.array(e)[order], float(np.exp(ln_h[0])))
