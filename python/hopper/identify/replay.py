"""The model's response to a log: its valve commands replayed, restarted at every apex, and its
outputs seen through the sensors (stroke, low-passed body height) at the log's sample times."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .. import _core
from .._checks import MAX_THREADS, integer, real
from .._checks import params as checked_params
from .._core import Params
from ..errors import ParameterError
from .log import RunLog
from .segments import Segments, filter_alpha, find_segments


@dataclass
class Response:
    """The model's outputs at a log's samples for one parameter set (NaN rows if it failed)."""

    stroke_m: np.ndarray
    body_height_m: np.ndarray  # as the IR reports it: low-passed like the sensor
    pressure_pa: np.ndarray
    error: str | None


def lowpass(x: np.ndarray, alpha: float) -> np.ndarray:
    """The IR's first-order low-pass y_k = y_(k-1) + alpha (x_k - y_(k-1)), started at x_0,
    along the last axis."""
    if alpha >= 1.0 or x.shape[-1] == 0:
        return x.copy()
    from scipy.signal import lfilter

    zi = (1.0 - alpha) * x[..., :1]
    y, _ = lfilter([alpha], [1.0, alpha - 1.0], x, axis=-1, zi=zi)
    return np.asarray(y)


class Replayer:
    """A log prepared for replay: its valve schedule, its hop restarts and the sensor filter.
    `responses(params_list)` simulates many parameter sets in parallel (rayon, GIL released)."""

    def __init__(
        self,
        log: RunLog,
        params: Params,
        *,
        ir_cutoff_hz: float = 30.0,
        rtol: float = 1e-8,
        threads: int = 0,
        restarts: bool = True,
    ) -> None:
        if not isinstance(log, RunLog):
            raise ParameterError(f"log must be a hopper.identify.RunLog, got {log!r:.80}", "log")
        checked_params(params)
        threads = integer("threads", threads, 0, MAX_THREADS)
        rtol = real("rtol", rtol)
        if not (math.isfinite(rtol) and rtol > 0.0):
            raise ParameterError(f"rtol: the replay tolerance must be finite and > 0, got {rtol}", "rtol")
        self.log = log
        self.segments: Segments = find_segments(log, params, ir_cutoff_hz)
        if not restarts:
            self.segments.restart_times_s = np.zeros(0)
            self.segments.restart_motion = np.zeros((0, 4))
        self.alpha = filter_alpha(ir_cutoff_hz, log.interval_s)
        self.rtol = rtol
        self.threads = threads
        self.valve_times_s, self.valve_codes = log.valve_changes()

    def responses(
        self,
        params_list: list[Params],
        motion_each: np.ndarray | None = None,
        initial_heights_m: list[float] | None = None,
    ) -> list[Response]:
        """The response of every parameter set, in order. `motion_each` (sets, restarts, 4) and
        `initial_heights_m` (one per set) replace the measured restart states and initial foot
        height set by set (to propagate their uncertainty)."""
        seg = self.segments
        # The simulation starts at rest at t = 0: the log's clock is shifted to its first sample.
        t0 = float(self.log.t_s[0])
        states, errors = _core.replay(
            params_list,
            self.log.t_s - t0,
            self.valve_times_s - t0,
            self.valve_codes,
            seg.restart_times_s - t0,
            seg.restart_motion,
            initial_foot_height_m=seg.initial_foot_height_m,
            initial_stroke_m=seg.initial_stroke_m,
            initial_valve=seg.initial_valve,
            rtol=self.rtol,
            threads=self.threads,
            motion_each=motion_each,
            initial_heights_m=initial_heights_m,
        )
        offsets = np.array([float(p.body_cog_offset_m) for p in params_list])[:, None]
        stroke = states[:, :, 2] - states[:, :, 0] - offsets
        body = lowpass(states[:, :, 2], self.alpha)
        return [Response(stroke[i], body[i], states[i, :, 4], errors[i]) for i in range(len(params_list))]
