"""Hop synchronisation of a log: the initial state and the measured state at every flight apex,
where the replay restarts (multiple shooting), found from the readings alone."""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from .._checks import real
from .._core import Params
from ..errors import ParameterError
from .log import RunLog

MIN_FLIGHT_M = 0.01  # foot clearance (m) above which the robot counts as in flight
START_WINDOW_S = 0.01  # both readings must be present this soon after the log's first sample
#: How far below the ground the first readings may put a standing robot's foot (m): the ground's
#: give under the robot's weight (1.5 mm on the default robot) and the IR's noise (2 mm) are
#: well inside; an IR offset or a body_cog_offset_m that is centimetres off is not.
MAX_BELOW_GROUND_M = 0.02
MIN_FLIGHT_SAMPLES = 10  # shortest flight (samples) that yields a restart
STROKE_WINDOW_S = 0.025  # half-width of the encoder fit around an apex
# Longest gap of missing readings (s) inside a flight that is bridged: well under the shortest
# stance (about 70 ms), so a gap cannot hide a touchdown and lift-off.
MAX_FLIGHT_GAP_S = 0.02


def filter_alpha(ir_cutoff_hz: float, interval_s: float) -> float:
    """Gain of the IR's first-order low-pass per sample (1: unfiltered), as in the sensor model;
    a cutoff of 0 means no filter, a negative or NaN one is a `ParameterError`."""
    ir_cutoff_hz = real("ir_cutoff_hz", ir_cutoff_hz)
    if not ir_cutoff_hz >= 0.0:
        raise ParameterError(
            f"ir_cutoff_hz: the IR low-pass cutoff must be >= 0 Hz (0: no filter), got {ir_cutoff_hz}",
            "ir_cutoff_hz",
        )
    if ir_cutoff_hz == 0.0:
        return 1.0
    return 1.0 - math.exp(-2.0 * math.pi * ir_cutoff_hz * interval_s)


@dataclass
class Segments:
    """Where a replay starts and restarts: the robot at rest at the log's start (standing when
    `initial_stroke_m` is None and the foot height is 0) and one measured state per apex."""

    initial_foot_height_m: float
    initial_stroke_m: float | None
    initial_valve: int
    restart_times_s: np.ndarray
    restart_motion: np.ndarray  # (restarts, 4): foot height, foot velocity, body height, body velocity
    # Covariance (restarts, 2, 2) of each restart's centre-of-mass height and velocity, and the
    # standard error of the release height (0 when standing), from the fits' residuals.
    restart_cov: np.ndarray = field(default_factory=lambda: np.zeros((0, 2, 2)))
    initial_sigma_m: float = 0.0

    @property
    def standing(self) -> bool:
        """Whether the log starts with the robot standing on the ground."""
        return self.initial_stroke_m is None


def _runs(mask: np.ndarray) -> list[tuple[int, int]]:
    """Index ranges [start, end) of the True runs of a boolean array."""
    edges = np.diff(np.concatenate([[0], mask.astype(np.int8), [0]]))
    return list(zip(np.flatnonzero(edges == 1), np.flatnonzero(edges == -1), strict=True))


def _flight_mask(foot_m: np.ndarray, min_flight_m: float, max_gap_samples: int) -> np.ndarray:
    """Which samples are in flight: a known foot height above `min_flight_m`, and a gap of
    unknown (NaN) readings of at most `max_gap_samples` between two samples in flight. A missing
    reading is unknown, not below ground, so dropouts do not cut a flight into pieces."""
    known = np.isfinite(foot_m)
    flight: np.ndarray = known & (np.where(known, foot_m, -np.inf) > min_flight_m)
    for start, end in _runs(~known):
        if 0 < start and end < flight.size and end - start <= max_gap_samples:
            if flight[start - 1] and flight[end]:
                flight[start:end] = True
    return flight


def _inflation(e: np.ndarray) -> float:
    """(1 + rho) / (1 - rho) for the lag-one autocorrelation rho of residuals (at least 1)."""
    if e.size < 3:
        return 1.0
    rho = float(np.dot(e[:-1], e[1:]) / max(float(np.dot(e, e)), 1e-300))
    return float(np.clip((1.0 + rho) / max(1.0 - rho, 1e-3), 1.0, 100.0))


def _release_height(
    log: RunLog, foot: np.ndarray, alpha: float, g: float, min_flight_m: float
) -> tuple[float, float]:
    """Body height at the release of a drop test (the log's start, at rest): in the fall, until
    the foot is near the ground, the IR reads the low-passed free fall h0 - lowpass(g t^2 / 2),
    so h0 is the mean of the readings plus that term (the leg hangs still from the top stop).
    Returns h0 and its standard error."""
    from .replay import lowpass

    t = log.t_s - log.t_s[0]
    clear = np.nan_to_num(foot, nan=1.0) > 2 * min_flight_m
    end = int(np.argmin(clear)) if not clear.all() else clear.size
    if end == 0:
        # Released under 2 min_flight_m: no reading clears the ground; use the first readings.
        end = min(3, t.size)
    fall = lowpass(0.5 * g * t[:end] ** 2, alpha)
    body = log.body_height_m[:end]
    ok = np.isfinite(body)
    if not ok.any():
        return float(log.body_height_m[0]), 0.0
    values = body[ok] + fall[ok]
    e = values - values.mean()
    sigma = float(np.sqrt(np.mean(e**2) * _inflation(e) / max(e.size - 1, 1)))
    return float(values.mean()), sigma


def find_segments(
    log: RunLog, params: Params, ir_cutoff_hz: float, min_flight_m: float = MIN_FLIGHT_M
) -> Segments:
    """The initial state and the apex restarts of `log`. In each flight the height of the centre
    of mass (IR body height less the leg's share of offset and stroke; the masses and the offset
    are taken as known) is fitted by the free-fall parabola (curvature -g/2, the IR filter's lag
    removed), which gives the apex time and height, with the centre of mass at rest there; a
    quadratic through the encoder around it gives the stroke and its rate, hence both velocities."""
    g = float(params.gravity_m_s2)
    offset = float(params.body_cog_offset_m)
    t, body, stroke = log.t_s, log.body_height_m, log.stroke_m
    dt = log.interval_s
    alpha = filter_alpha(ir_cutoff_hz, dt)
    lag_s = (1.0 - alpha) / alpha * dt
    foot = body - offset - stroke
    source = log.source or "the log"
    first = np.flatnonzero(np.isfinite(foot))[:3]
    if not first.size or t[first[0]] - t[0] > START_WINDOW_S + 1e-9:
        # The replay starts at rest from the first readings: taken late, the robot has moved.
        raise ParameterError(
            f"{source}: the log must start with both readings, the robot at rest (no sample "
            f"within {1e3 * START_WINDOW_S:g} ms of the first has both the encoder and the IR)",
            "log",
        )
    foot0 = float(np.median(foot[first]))
    stroke0 = float(np.median(stroke[first]))
    initial_sigma = 0.0
    if foot0 < -MAX_BELOW_GROUND_M:
        raise ParameterError(
            f"{source}: the log must start with both readings, the robot at rest; its first "
            f"readings give a foot height of {foot0:.4g} m, below the ground (check the IR "
            "offset and body_cog_offset_m)",
            "log",
        )
    if foot0 < min_flight_m:
        initial_foot, initial_stroke = 0.0, None
    else:
        initial_stroke = float(np.clip(stroke0, 0.0, float(params.stroke_m)))
        release_m, initial_sigma = _release_height(log, foot, alpha, g, min_flight_m)
        initial_foot = release_m - offset - initial_stroke
        if initial_foot < 0.0:
            raise ParameterError(
                f"{source}: the log must start with both readings, the robot at rest; its first "
                f"readings give a foot height of {initial_foot:.4g} m, below the ground",
                "log",
            )
    m_leg, m_body = float(params.leg_mass_kg), float(params.body_mass_kg)
    share = m_leg / (m_leg + m_body)
    # The centre of mass is ballistic in flight whatever the leg does inside; its height from
    # the IR reading and the encoder (low-passed alike, so the IR's lag applies to the sum).
    from .replay import lowpass

    filled = np.where(
        np.isfinite(stroke), stroke, np.interp(t, t[np.isfinite(stroke)], stroke[np.isfinite(stroke)])
    )
    com = body - share * (offset + lowpass(filled, alpha))
    times: list[float] = []
    motion: list[list[float]] = []
    covs: list[np.ndarray] = []
    flight = _flight_mask(foot, min_flight_m, int(round(MAX_FLIGHT_GAP_S / dt)))
    for start, end in _runs(flight):
        sel = np.arange(start, end)
        sel = sel[np.isfinite(com[sel])]
        if sel.size < MIN_FLIGHT_SAMPLES:
            continue
        tt = t[sel] - t[sel[0]]
        y = com[sel] + 0.5 * g * tt**2
        a, b = np.polynomial.polynomial.polyfit(tt, y, 1)
        vertex = b / g
        e = y - (a + b * tt)
        X = np.column_stack([np.ones_like(tt), tt])
        cov_ab = (
            np.linalg.inv(X.T @ X) * float(np.mean(e**2)) * sel.size / max(sel.size - 2, 1) * _inflation(e)
        )
        # Height h = a + b^2 / (2 g) at the apex; the velocity error at the apex taken is the
        # slope's error b (the apex time is b / g).
        D = np.array([[1.0, vertex], [0.0, 1.0]])
        apex_t = t[sel[0]] + vertex - lag_s
        apex_com = a + 0.5 * g * vertex**2 + 0.5 * g * lag_s**2
        margin = 3 * dt
        if not (t[start] + margin < apex_t < t[end - 1] - margin) or apex_t < t[0] + 0.05:
            continue
        near = np.flatnonzero((np.abs(t - apex_t) <= STROKE_WINDOW_S) & np.isfinite(stroke) & flight)
        if near.size < 5:
            continue
        s0, rate, _ = np.polynomial.polynomial.polyfit(t[near] - apex_t, stroke[near], 2)
        body_h = apex_com + share * (offset + s0)
        body_v = share * rate
        times.append(float(apex_t))
        covs.append(D @ cov_ab @ D.T)
        motion.append([float(body_h - offset - s0), float(body_v - rate), float(body_h), float(body_v)])
    return Segments(
        initial_foot_height_m=initial_foot,
        initial_stroke_m=initial_stroke,
        initial_valve=int(log.valve[0]),
        restart_times_s=np.asarray(times, dtype=np.float64),
        restart_motion=np.asarray(motion, dtype=np.float64).reshape(-1, 4),
        restart_cov=np.asarray(covs, dtype=np.float64).reshape(-1, 2, 2),
        initial_sigma_m=initial_sigma,
    )
