"""The fit: bounded, scaled, robust least squares of the replayed model against the logs, with
a parallel finite-difference Jacobian, standard errors, correlations and identifiability."""

from __future__ import annotations

import math
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from .._checks import MAX_THREADS, flag, integer, real
from .._checks import params as checked_params
from .._core import Params, param_fields
from ..errors import HopperError, ParameterError
from .log import RunLog, validate
from .replay import Replayer, Response

FD_STEP = 1e-3  # forward-difference step in scaled units (0.1 % of the start value)
MAX_RSE = 0.02  # relative standard error above which a parameter is flagged not identifiable
MAX_CORRELATION = 0.95  # pairs correlated beyond this are reported as hard to tell apart
# A stroke residual rms this many times the encoder's noise is reported as a misfit (simulated
# logs fitted near the truth reach 2-5 times, from the restart states' errors; the local minima
# seen in drop tests 13-26 times).
MISFIT = 8.0
PENALTY = 1e3  # residual (in noise units) of a parameter set that is invalid or fails
# The fit grows its horizon: each stage fits this first fraction of every log, starting from
# the previous stage's result (the late samples of a drop test, where the leg sticks wherever
# friction leaves it, make the full objective rugged far from the optimum).
HORIZONS = (0.15, 0.3, 0.5, 1.0)
#: The robust losses of scipy's least_squares.
LOSSES = ("linear", "soft_l1", "huber", "cauchy", "arctan")


def _objective(r: np.ndarray, loss: str, f_scale: float) -> float:
    """The cost least_squares minimises: 0.5 f^2 sum rho((r / f)^2), rho the loss (scipy's
    formulas; 0.5 sum r^2 for "linear")."""
    z = (np.asarray(r, dtype=np.float64) / f_scale) ** 2
    if loss == "soft_l1":
        rho = 2.0 * (np.sqrt(1.0 + z) - 1.0)
    elif loss == "huber":
        rho = np.where(z <= 1.0, z, 2.0 * np.sqrt(z) - 1.0)
    elif loss == "cauchy":
        rho = np.log1p(z)
    elif loss == "arctan":
        rho = np.arctan(z)
    else:
        rho = z
    return float(0.5 * f_scale**2 * np.sum(rho))


@dataclass
class Channel:
    """One measured signal of one log in the fit, with its noise scale."""

    name: str
    log_index: int
    rows: np.ndarray  # sample indices with a valid reading
    measured: np.ndarray
    sigma: float


@dataclass(repr=False)
class Identification:
    """The result of `identify`: fitted values, their standard errors and correlations, and
    which parameters the logs determine. `params` is the fitted set; `to_toml()` its preset."""

    params: Params
    start: Params
    free: list[str]
    values: np.ndarray
    start_values: np.ndarray
    std_errors: np.ndarray
    correlation: np.ndarray
    identifiable: list[bool]
    reasons: list[str]
    correlated_pairs: list[tuple[str, str, float]]
    singular_values: np.ndarray
    cost: float  # the objective the fit minimised (the robust loss's, noise units), at the fit
    start_cost: float  # ... and at the start values
    rms: dict[str, float]
    nfev: int
    njev: int
    seconds: float
    message: str
    warnings: list[str] = field(default_factory=list)
    responses: list[Response] = field(default_factory=list, repr=False)
    start_responses: list[Response] = field(default_factory=list, repr=False)
    logs: list[RunLog] = field(default_factory=list, repr=False)
    restart_times: list[np.ndarray] = field(default_factory=list, repr=False)

    def __repr__(self) -> str:
        # A summary: `table()` has the standard errors and flags, `params` the fitted set.
        values = ", ".join(f"{n}={v:.6g}" for n, v in zip(self.free, self.values, strict=True))
        return (
            f"Identification({values}; identifiable {sum(self.identifiable)} of {len(self.free)}, "
            f"cost {self.start_cost:.4g} -> {self.cost:.4g}, {self.nfev} evaluations)"
        )

    @property
    def relative_std_errors(self) -> np.ndarray:
        """Standard errors relative to the fitted values."""
        return np.asarray(self.std_errors / np.maximum(np.abs(self.values), 1e-300))

    def to_toml(self) -> str:
        """The fitted parameter set as a complete TOML preset, the fit summarised in comments."""
        lines = [
            "# identified by hopper identify from " + ", ".join(log.source or "a log" for log in self.logs)
        ]
        for name, v, se, ok in zip(self.free, self.values, self.std_errors, self.identifiable, strict=True):
            flag = "" if ok else "  NOT IDENTIFIABLE from these logs"
            lines.append(f"#   {name} = {v:.6g} +- {se:.3g}{flag}")
        return "\n".join(lines) + "\n" + self.params.to_toml()

    def to_dict(self) -> dict[str, Any]:
        """Everything as plain JSON-ready values."""

        def num(x: float) -> float | None:
            return float(x) if math.isfinite(x) else None

        # Non-finite numbers as null: bare NaN is not JSON.
        return {
            "free": self.free,
            "start": [num(v) for v in self.start_values],
            "values": [num(v) for v in self.values],
            "std_errors": [num(v) for v in self.std_errors],
            "relative_std_errors": [num(v) for v in self.relative_std_errors],
            "identifiable": self.identifiable,
            "reasons": self.reasons,
            "correlation": [[num(v) for v in row] for row in self.correlation],
            "correlated_pairs": [[a, b, num(c)] for a, b, c in self.correlated_pairs],
            "singular_values": [num(v) for v in self.singular_values],
            "cost": num(self.cost),
            "start_cost": num(self.start_cost),
            "rms": {k: num(v) for k, v in self.rms.items()},
            "nfev": self.nfev,
            "njev": self.njev,
            "seconds": num(self.seconds),
            "message": self.message,
            "warnings": self.warnings,
        }

    def table(self) -> str:
        """A text table of the fitted parameters."""
        head = f"{'parameter':<26} {'start':>11} {'fitted':>11} {'std err':>10} {'rse':>7}  identifiable"
        rows = [head]
        for i, name in enumerate(self.free):
            rse = self.relative_std_errors[i]
            at_bound = not self.identifiable[i] and self.reasons[i].startswith("at a ")
            if self.values[i] == 0.0 or at_bound:
                rse_text = "    n/a"  # relative to zero, or a bound's one-sided error: meaningless
            else:
                rse_text = f"{100 * rse:6.2f}%" if math.isfinite(rse) else "    inf"
            rows.append(
                f"{name:<26} {self.start_values[i]:>11.5g} {self.values[i]:>11.5g} "
                f"{self.std_errors[i]:>10.3g} {rse_text}  {'yes' if self.identifiable[i] else 'NO: '}"
                f"{'' if self.identifiable[i] else self.reasons[i]}"
            )
        for a, b, c in self.correlated_pairs:
            rows.append(f"correlation {a} / {b}: {c:+.3f} (the logs hardly tell them apart)")
        rows += [f"warning: {w}" for w in self.warnings]
        return "\n".join(rows)


#: An upper end of a field's range more than this many times the parameter's scale (its start
#: value) is left open in the fit; past it, the set is invalid and gets the penalty residual.
FAR_BOUND = 10.0


def _bounds(free: list[str], scale: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    specs = {f["name"]: f for f in param_fields()}
    lo, hi = np.empty(len(free)), np.empty(len(free))
    for i, name in enumerate(free):
        f = specs[name]
        lo[i] = f["min"] if f["min_inclusive"] else f["min"] + 1e-6 * scale[i]
        hi[i] = f["max"] if f["max_inclusive"] else f["max"] - 1e-9 * scale[i]
        if hi[i] > FAR_BOUND * abs(scale[i]):
            # Trust-region-reflective scales each step by the distance to the bound it heads
            # for: a bound this far (a field's generous physical cap) would only distort it.
            hi[i] = np.inf
    return lo / scale, hi / scale


def check_free(free: list[str], params: Params) -> list[str]:
    """The free parameter names, checked: numeric fields of the parameter set, each once (one
    name alone may be given as a str)."""
    known = [f["name"] for f in param_fields()]
    if isinstance(free, str):
        free = [free]
    if free is not None and not isinstance(free, Sequence):
        raise ParameterError(f"free must be a list of parameter names, got {free!r:.80}", "free")
    if not free:
        raise ParameterError("free: name at least one parameter to fit", "free")
    for name in free:
        if not isinstance(name, str) or name not in known:
            message = f"free: {name!r} is not a numeric parameter; known: {', '.join(known)}"
            raise ParameterError(message, "free")
        if name in NOT_IN_A_REPLAY:
            message = (
                f"free: {name} is a setting of the controller or the valve driver, which a replay "
                "of logged valve commands does not use: the logs cannot depend on it"
            )
            raise ParameterError(message, "free")
    if len(set(free)) != len(free):
        raise ParameterError(f"free: a parameter is named twice in {free}", "free")
    return list(free)


#: Parameters a replay never reads: the hop cycle's actuator limits and pressurisation stroke,
#: the duty cycle and the PWM frequency (the log's valve column holds every change itself).
NOT_IN_A_REPLAY = frozenset(
    {
        "control_stroke_min_m",
        "control_stroke_max_m",
        "pressurise_stroke_m",
        "duty_cycle",
        "duty_cycle_min",
        "duty_cycle_max",
        "pwm_frequency_hz",
    }
)


def _check_logs(logs: Any) -> list[RunLog]:
    """The logs of a fit, each validated: a list of `RunLog`s (or one alone)."""
    if isinstance(logs, RunLog):
        logs = [logs]
    if not isinstance(logs, Sequence) or isinstance(logs, str):
        raise ParameterError(f"logs must be a list of RunLogs, got {logs!r:.80}", "logs")
    if not logs:
        raise ParameterError("logs: give at least one log", "logs")
    for k, log in enumerate(logs):
        if not isinstance(log, RunLog):
            raise ParameterError(
                f"logs[{k}] must be a RunLog (read_log, record_log), got {log!r:.80}", "logs"
            )
        validate(log)
    return list(logs)


def _check_horizons(horizons: Any) -> tuple[float, ...]:
    """The fit's stages: a non-empty sequence of fractions of each log in (0, 1]."""
    if isinstance(horizons, str) or not isinstance(horizons, (Sequence, np.ndarray)):
        raise ParameterError(
            f"horizons must be a sequence of fractions of each log in (0, 1], got {horizons!r:.80}",
            "horizons",
        )
    values = tuple(real("horizons", h, finite=True) for h in horizons)
    if not values:
        raise ParameterError("horizons must hold at least one fraction of each log (e.g. (1.0,))", "horizons")
    for h in values:
        if not 0.0 < h <= 1.0:
            raise ParameterError(f"horizons must be fractions of each log in (0, 1], got {h!r}", "horizons")
    return values


class _Objective:
    """Residuals in noise units for a scaled parameter vector, and their Jacobian by forward
    differences with all perturbed sets replayed in one parallel call."""

    def __init__(self, replayers: list[Replayer], start: Params, free: list[str], scale: np.ndarray) -> None:
        self.replayers, self.start, self.free, self.scale = replayers, start, free, scale
        self.channels: list[Channel] = []
        for k, rp in enumerate(replayers):
            log = rp.log
            for name, values, sigma in (
                ("stroke_m", log.stroke_m, _encoder_sigma(log.stroke_m)),
                ("body_height_m", log.body_height_m, 1e-3),
            ):
                rows = np.flatnonzero(np.isfinite(values))
                self.channels.append(Channel(name, k, rows, values[rows], sigma))
        self.set_horizon(1.0)
        self.cache: dict[bytes, np.ndarray] = {}
        self.nfev = 0
        # Parameters whose last Jacobian column needed the backward difference: the forward
        # side breaks a relation between fields (static friction >= dynamic friction).
        self.one_sided: set[int] = set()

    def set_horizon(self, fraction: float) -> None:
        """Fits only the first `fraction` of each log's duration (1: all of it)."""
        for ch in self.channels:
            log = self.replayers[ch.log_index].log
            t_end = log.t_s[0] + fraction * log.duration_s
            values = getattr(log, ch.name)
            ch.rows = np.flatnonzero(np.isfinite(values) & (log.t_s <= t_end + 1e-12))
            ch.measured = values[ch.rows]
        self.cache = {}

    def params_at(self, x: np.ndarray) -> Params | None:
        try:
            return self.start.replace(
                **{n: float(v * s) for n, v, s in zip(self.free, x, self.scale, strict=True)}
            )
        except (ParameterError, ValueError):
            return None

    def _residuals(self, responses: list[Response] | None) -> np.ndarray:
        parts = []
        for ch in self.channels:
            if responses is None or responses[ch.log_index].error is not None:
                parts.append(np.full(ch.rows.size, PENALTY))
                continue
            sim = getattr(responses[ch.log_index], ch.name)[ch.rows]
            parts.append((sim - ch.measured) / ch.sigma)
        r = np.concatenate(parts)
        return np.where(np.isfinite(r), r, PENALTY)

    def evaluate(self, xs: list[np.ndarray]) -> list[np.ndarray]:
        """Residual vectors of many points, replayed together (parallel on rayon)."""
        sets = [self.params_at(x) for x in xs]
        valid = [p for p in sets if p is not None]
        per_log: list[list[Response]] = [rp.responses(valid) if valid else [] for rp in self.replayers]
        self.nfev += len(valid)
        out, j = [], 0
        for p in sets:
            if p is None:
                out.append(self._residuals(None))
                continue
            out.append(self._residuals([per_log[k][j] for k in range(len(self.replayers))]))
            j += 1
        return out

    def responses(self, x: np.ndarray) -> list[Response]:
        p = self.params_at(x)
        if p is None:
            raise ParameterError(f"the parameter vector {x * self.scale} is invalid")
        return [rp.responses([p])[0] for rp in self.replayers]

    def fun(self, x: np.ndarray) -> np.ndarray:
        key = x.tobytes()
        if key not in self.cache:
            self.cache = {key: self.evaluate([x])[0]}
        return self.cache[key]

    def jac(self, x: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
        n = x.size
        steps = np.full(n, FD_STEP)
        steps = np.where(x + steps > hi, -steps, steps)
        points = [x] + [x + steps[i] * np.eye(n)[i] for i in range(n)]
        key = x.tobytes()
        base_known = key in self.cache
        results = self.evaluate(points[1:] if base_known else points)
        base = self.cache[key] if base_known else results[0]
        perturbed = results if base_known else results[1:]
        self.cache = {key: base}
        J = np.empty((base.size, n))
        self.one_sided = set()
        for i in range(n):
            if np.all(perturbed[i] == PENALTY) and not np.all(base == PENALTY):
                # Invalid on this side (a relation between fields): difference backwards.
                back = self.evaluate([x - steps[i] * np.eye(n)[i]])[0]
                J[:, i] = (base - back) / steps[i]
                self.one_sided.add(i)
            else:
                J[:, i] = (perturbed[i] - base) / steps[i]
        return J


def _held_by_a_fixed_field(obj: _Objective, x: np.ndarray, one_sided: set[int]) -> set[int]:
    """The parameters among `one_sided` (whose forward step breaks a relation between fields)
    that no other free parameter can release: held by a fixed field, their fitted value is the
    relation's, not the log's. With the relation's other field free as well (static and dynamic
    friction fitted together), moving that one restores it: not held."""
    n = x.size
    eye = np.eye(n)
    held = set()
    for i in one_sided:
        forward = x + FD_STEP * eye[i]
        released = any(
            obj.params_at(forward + sign * 10 * FD_STEP * eye[j]) is not None
            for j in range(n)
            if j != i
            for sign in (1.0, -1.0)
        )
        if not released:
            held.add(i)
    return held


def _encoder_sigma(stroke: np.ndarray) -> float:
    """Noise of the encoder: its step (smallest change between readings) over sqrt(12), at
    least 10 micrometres."""
    d = np.abs(np.diff(stroke[np.isfinite(stroke)]))
    d = d[d > 1e-12]
    step = float(np.min(d)) if d.size else 0.0
    return max(step / math.sqrt(12.0), 1e-5)


def _covariance(J: np.ndarray, r: np.ndarray, channels: list[Channel]) -> tuple[np.ndarray, np.ndarray]:
    """Covariance of the scaled parameters: the sandwich (J'J)^+ (sum_c f_c s_c^2 J_c'J_c)
    (J'J)^+, with s_c^2 each channel's residual variance and f_c = (1 + rho)/(1 - rho) its
    inflation for the lag-one autocorrelation rho of its residuals (the IR low-pass makes them
    correlated). Also the singular values of J with its columns normalised."""
    m, n = J.shape
    A = J.T @ J
    B = np.zeros_like(A)
    start = 0
    for ch in channels:
        rows = slice(start, start + ch.rows.size)
        start += ch.rows.size
        rc, Jc = r[rows], J[rows]
        if rc.size < 2:
            continue
        rho = float(np.dot(rc[:-1], rc[1:]) / max(np.dot(rc, rc), 1e-300))
        inflation = min(max((1.0 + rho) / (1.0 - rho), 1.0), 100.0) if rho < 1.0 else 100.0
        s2 = float(np.mean(rc**2)) * m / max(m - n, 1)
        B += inflation * s2 * (Jc.T @ Jc)
    A_pinv = np.linalg.pinv(A, rcond=1e-13, hermitian=True)
    cov = A_pinv @ B @ A_pinv
    norms = np.linalg.norm(J, axis=0)
    sv = np.linalg.svd(J / np.where(norms > 0, norms, 1.0), compute_uv=False)
    # Directions the data do not see at all: infinite variance.
    cov[np.diag_indices(n)] = np.where(norms > 0, np.diag(cov), np.inf)
    return cov, sv


def _restart_covariance(obj: _Objective, x: np.ndarray, J: np.ndarray, r: np.ndarray) -> np.ndarray:
    """Covariance of the scaled parameters that the restart states' measurement errors cause:
    each restart's centre-of-mass height and velocity (and a drop's release height) is moved by
    one standard deviation along each principal direction of its covariance, the log replayed
    (all moves in one parallel call), and the residual change D mapped through the
    least-squares solution, G = (J'J)^+ J' D; the contribution is G G'."""
    fitted = obj.params_at(x)
    if fitted is None:
        return np.zeros((x.size, x.size))
    base = obj.responses(x)
    columns = []
    for k, rp in enumerate(obj.replayers):
        seg = rp.segments
        motions, heights = [], []
        for j in range(seg.restart_times_s.size):
            w, V = np.linalg.eigh(seg.restart_cov[j])
            for e in range(2):
                d = V[:, e] * math.sqrt(max(float(w[e]), 0.0))
                motion = seg.restart_motion.copy()
                motion[j, [0, 2]] += d[0]
                motion[j, [1, 3]] += d[1]
                motions.append(motion)
                heights.append(seg.initial_foot_height_m)
        if seg.initial_sigma_m > 0:
            motions.append(seg.restart_motion)
            heights.append(seg.initial_foot_height_m + seg.initial_sigma_m)
        if not motions:
            continue
        moved = rp.responses([fitted] * len(motions), np.stack(motions).reshape(len(motions), -1, 4), heights)
        for response in moved:
            responses = list(base)
            responses[k] = response
            columns.append(obj._residuals(responses) - r)
    if not columns:
        return np.zeros((x.size, x.size))
    G = np.linalg.pinv(J.T @ J, rcond=1e-13, hermitian=True) @ J.T @ np.column_stack(columns)
    return np.asarray(G @ G.T)


def identify(
    logs: list[RunLog],
    free: list[str],
    params: Params,
    *,
    ir_cutoff_hz: float = 30.0,
    rtol: float = 1e-8,
    threads: int = 0,
    loss: str = "soft_l1",
    f_scale: float = 3.0,
    max_nfev: int = 60,
    max_rse: float = MAX_RSE,
    horizons: tuple[float, ...] = HORIZONS,
    valve: str = "commanded",
    restart_uncertainty: bool = True,
) -> Identification:
    """Estimates the `free` parameters from `logs`, starting from `params`. The model replays
    each log's valve commands and restarts at every measured flight apex (multiple shooting);
    the residuals are the encoder stroke and the low-passed IR body height at every valid
    sample, each in its noise units. scipy's bounded trust-region least squares (trf) works on
    the parameters scaled by their start values, within the ends of their physical ranges that
    lie within 10 times the start value (`FAR_BOUND`; farther ones are left open), with a robust
    loss; the Jacobian is a forward difference whose perturbed sets are replayed in parallel.
    The horizon grows in stages (`horizons`: a non-empty sequence of fractions of each log in
    (0, 1], the last normally 1), each stage starting from the last; the channel noise is then
    re-estimated from the residuals and the fit polished once with it. `valve="physical"` reads
    the logs' valve column as the valve's physical state (replayed with no delay) instead of the
    command (format v1). The standard errors include the sensor noise (inflated for its
    autocorrelation) and, with `restart_uncertainty`, the measurement error of the restart
    states. `logs` is a list of logs (or one log), each checked by `validate`; a bad argument
    is a `ParameterError` naming it."""
    try:
        from scipy.optimize import least_squares
    except ImportError as err:  # pragma: no cover - scipy is in the identify extra
        raise ImportError('hopper identify needs scipy: pip install "hopper[identify]"') from err

    t0 = time.perf_counter()
    checked_params(params)  # the start
    free = check_free(free, params)
    given = params
    if not isinstance(valve, str) or valve not in ("commanded", "physical"):
        raise ParameterError(f"valve: {valve!r} is not one of ['commanded', 'physical']", "valve")
    if valve == "physical":
        if "valve_delay_s" in free:
            raise ParameterError(
                "free: valve_delay_s cannot be fitted from a log of the physical valve state", "free"
            )
        params = params.replace(valve_delay_s=0.0)
    logs = _check_logs(logs)
    max_rse = real("max_rse", max_rse)
    if not max_rse > 0.0:
        raise ParameterError(
            f"max_rse: the relative standard error above which a parameter is flagged must be > 0, "
            f"got {max_rse}",
            "max_rse",
        )
    if not isinstance(loss, str) or loss not in LOSSES:
        raise ParameterError(f"loss must be one of {list(LOSSES)}, got {loss!r}", "loss")
    f_scale = real("f_scale", f_scale, finite=True)
    if not f_scale > 0.0:
        raise ParameterError(f"f_scale must be > 0 (noise units), got {f_scale}", "f_scale")
    max_nfev = integer("max_nfev", max_nfev, minimum=1)
    horizons = _check_horizons(horizons)
    restart_uncertainty = flag("restart_uncertainty", restart_uncertainty)
    threads = integer("threads", threads, 0, MAX_THREADS)
    ir_cutoff_hz = real("ir_cutoff_hz", ir_cutoff_hz)
    rtol = real("rtol", rtol)
    start_values = np.array([float(getattr(params, n)) for n in free])
    scale = np.where(np.abs(start_values) > 0, np.abs(start_values), 1.0)
    lo, hi = _bounds(free, scale)
    replayers = [Replayer(log, params, ir_cutoff_hz=ir_cutoff_hz, rtol=rtol, threads=threads) for log in logs]
    obj = _Objective(replayers, params, free, scale)
    x0 = np.clip(start_values / scale, lo, hi)
    r0 = obj.fun(x0)
    if np.all(r0 == PENALTY):
        responses = [rp.responses([params])[0] for rp in replayers]
        errors = [r.error for r in responses if r.error]
        raise HopperError(
            f"the start parameter set cannot replay the log: {errors[0] if errors else 'invalid'}"
        )
    # A log that the start cannot replay while the others can would sit at the penalty, ignored
    # by the fit (its rms NaN): name it.
    start = 0
    for k, rp in enumerate(replayers):
        size = sum(ch.rows.size for ch in obj.channels if ch.log_index == k)
        part = r0[start : start + size]
        start += size
        if part.size and np.all(part == PENALTY):
            error = rp.responses([params])[0].error or "invalid"
            source = rp.log.source or f"logs[{k}]"
            raise ParameterError(
                f"{source}: the start parameter set cannot replay this log ({error}); "
                "fit it alone to see why, or leave it out",
                "logs",
            )
    x, njev, message = x0, 0, ""
    # The last stage's stop at max_nfev, if it did (an earlier stage's does not matter: the
    # next one goes on from where it stopped).
    stopped: list[str] = []

    def solve(x_start: np.ndarray, stage: str) -> np.ndarray:
        nonlocal njev, message
        sol = least_squares(
            obj.fun,
            x_start,
            jac=lambda v: obj.jac(v, lo, hi),
            bounds=(lo, hi),
            method="trf",
            loss=loss,
            f_scale=f_scale,
            x_scale=1.0,
            max_nfev=max_nfev,
            xtol=1e-10,
            ftol=1e-10,
            gtol=1e-10,
        )
        njev += int(sol.njev or 0)
        message = str(sol.message)
        stopped[:] = [f"{stage}: {sol.message}"] if sol.status == 0 else []
        return np.asarray(sol.x)

    for fraction in horizons:
        obj.set_horizon(fraction)
        x = solve(x, f"horizon {fraction:g}")
    # The channel noise from the residuals; polish once if it differs much from the guess.
    r = obj.fun(x)
    changed, start = False, 0
    for ch in obj.channels:
        rc = r[start : start + ch.rows.size]
        start += ch.rows.size
        rms = float(np.sqrt(np.mean(rc**2))) * ch.sigma if rc.size else ch.sigma
        changed |= not 0.7 < rms / ch.sigma < 1.4
        ch.sigma = max(rms, 1e-6)
    obj.cache = {}
    if changed:
        x = solve(x, "polish")
    r0 = obj.fun(x0)
    r = obj.fun(x)
    J = obj.jac(x, lo, hi)
    one_sided = _held_by_a_fixed_field(obj, x, obj.one_sided)
    cov, sv = _covariance(J, r, obj.channels)
    if restart_uncertainty:
        cov = cov + _restart_covariance(obj, x, J, r)
    values = x * scale
    se = np.sqrt(np.maximum(np.diag(cov), 0.0)) * scale
    with np.errstate(invalid="ignore", divide="ignore"):
        d = np.sqrt(np.diag(cov))
        corr = cov / np.outer(d, d)
    corr = np.where(np.isfinite(corr), corr, np.nan)
    np.fill_diagonal(corr, 1.0)
    rse = se / np.maximum(np.abs(values), 1e-300)
    at_bound = (np.abs(x - lo) < 1e-8) | (np.abs(x - hi) < 1e-8)
    identifiable, reasons = [], []
    for i in range(len(free)):
        if at_bound[i]:
            identifiable.append(False)
            reasons.append("at a bound of its physical range")
        elif i in one_sided:
            # Held by another field (the fit pushed it against the relation): its error is
            # one-sided, not a measure of what the log determines.
            identifiable.append(False)
            reasons.append(
                "at a relation between fields of the parameter set (e.g. static >= dynamic friction)"
            )
        elif not rse[i] <= max_rse:
            identifiable.append(False)
            reasons.append(f"relative standard error {100 * rse[i]:.3g} % > {100 * max_rse:g} %")
        else:
            identifiable.append(True)
            reasons.append("")
    pairs = [
        (free[i], free[j], float(corr[i, j]))
        for i in range(len(free))
        for j in range(i + 1, len(free))
        if abs(corr[i, j]) > MAX_CORRELATION
    ]
    fitted = obj.params_at(x)
    assert fitted is not None
    if valve == "physical":
        fitted = fitted.replace(valve_delay_s=float(given.valve_delay_s))
    start_responses = obj.responses(x0)
    responses = obj.responses(x)
    rms_out: dict[str, float] = {}
    warnings: list[str] = []
    for ch in obj.channels:
        resp = responses[ch.log_index]
        key = f"log{ch.log_index}.{ch.name}"
        rms_out[key] = float(np.sqrt(np.mean((getattr(resp, ch.name)[ch.rows] - ch.measured) ** 2)))
        floor = _encoder_sigma(ch.measured) if ch.name == "stroke_m" else math.nan
        if rms_out[key] > MISFIT * floor:
            source = obj.replayers[ch.log_index].log.source or f"log {ch.log_index}"
            ratio = rms_out[key] / floor
            warnings.append(
                f"{source}: stroke residual rms {1e3 * rms_out[key]:.3g} mm is {ratio:.0f} times "
                "the encoder's noise: the model does not follow the log (a local minimum, fixed "
                "parameters that are off, or effects the model lacks); see the plot"
            )
    if stopped:
        warnings.append(
            f"the fit stopped at max_nfev={max_nfev} evaluations before converging "
            f"({stopped[-1]}); the values may not be the optimum: raise max_nfev or fit fewer parameters"
        )
    return Identification(
        params=fitted,
        start=given,
        free=free,
        values=values,
        start_values=start_values,
        std_errors=se,
        correlation=corr,
        identifiable=identifiable,
        reasons=reasons,
        correlated_pairs=pairs,
        singular_values=sv,
        cost=_objective(r, loss, f_scale),
        start_cost=_objective(r0, loss, f_scale),
        rms=rms_out,
        nfev=obj.nfev,
        njev=njev,
        seconds=time.perf_counter() - t0,
        message=message,
        warnings=warnings,
        responses=responses,
        start_responses=start_responses,
        logs=list(logs),
        restart_times=[rp.segments.restart_times_s for rp in replayers],
    )
