"""Many independent runs at once: parallel in Rust (rayon), the same numbers for any thread count."""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from typing import Any, cast

import numpy as np

from . import _core
from ._checks import MAX_THREADS, choice, integer, real, real_array
from .control import BuiltinController
from .errors import InterruptedRun, ParameterError
from .simulate import METHODS, TIMINGS, hops_repr


@dataclass(frozen=True, repr=False)
class BatchRun:
    """One run of a batch: its per-hop columns (as `SimulationResult.hops`), its status
    ("completed", "stalled", "time_limit", "interrupted" or "failed") and, for a failed run,
    the error's message."""

    hops: dict[str, np.ndarray]
    status: str
    error: str | None

    def __repr__(self) -> str:
        return f"BatchRun(status={self.status!r}, {hops_repr(self.hops)}, error={self.error!r})"


def _per_run(name: str, value: Any) -> list[float]:
    """One number, or one per run (a 1-D sequence of numbers; the core checks its length)."""
    raw = real_array(name, value)
    if raw.ndim > 1:
        raise ParameterError(f"{name} must be a number or a 1-D sequence of numbers, got {value!r}", name)
    values: list[float] = np.atleast_1d(raw).tolist()
    return values


def _fixed_controls(control: Any, hops: int, timing: str) -> list[list[float]]:
    """Fixed controls as rows, one per run (or one row for every run), each checked as
    `hopper.simulate` checks its `control`: real numbers, finite, 1 or at least `hops` of them."""
    values = real_array("control", control)
    if values.ndim > 2:
        raise ParameterError("control must be a number, a 1-D or a 2-D sequence", "control")
    rows = np.atleast_2d(values)
    if rows.shape[1] == 0:
        raise ParameterError("every run needs at least one control", "control")
    if timing != "closed" and not np.all(np.isfinite(rows)):
        run, hop = (int(i) for i in np.argwhere(~np.isfinite(rows))[0])
        where = f"[{hop}]" if values.ndim < 2 else f"[{run}][{hop}]"
        raise ParameterError(f"control{where} must be finite, got {rows[run, hop]}", "control")
    if rows.shape[1] != 1 and rows.shape[1] < hops:
        raise ParameterError(
            f"control has {rows.shape[1]} values per run for {hops} hops (give 1 or at least {hops})",
            "control",
        )
    controls: list[list[float]] = rows.tolist()
    return controls


def simulate_many(
    params: Sequence[_core.Params],
    *,
    hops: int,
    control: Any = None,
    timing: str = "stroke",
    control_variable: str | None = None,
    rtol: float = 1e-6,
    method: str = "auto",
    initial_foot_height_m: float | Sequence[float] = 0.0,
    exhaust_delay_after_liftoff_s: float | Sequence[float] = 0.0,
    hop_timeout_s: float = 5.0,
    threads: int = 0,
) -> list[BatchRun]:
    """Runs one simulation per parameter set in parallel (`threads=0`: one thread per core).

    `control` is a built-in controller (`hopper.control.PD(...)`; each run gets its own copy)
    or fixed controls: a number, a 1-D sequence of per-hop values for every run, or a 2-D
    sequence with one row per run (each checked as `simulate` checks its `control`: finite real
    numbers, one or at least `hops` per run). `initial_foot_height_m` and `exhaust_delay_after_liftoff_s`
    are one value or one per run; `method` is the integrator, as in `hopper.simulate`. A run
    that fails does not stop the batch: its `status` is "failed" and `error` says why. Ctrl-C
    raises `InterruptedRun` whose `result` is the list of runs, finished or not.
    """
    if isinstance(params, _core.Params) or not isinstance(params, Iterable):
        raise ParameterError(
            f"params must be a sequence of hopper.Params, got a {type(params).__name__}", "params"
        )
    params_list = list(params)
    bad = [p for p in params_list if not isinstance(p, _core.Params)]
    if bad:
        raise ParameterError(f"params must be hopper.Params, got a {type(bad[0]).__name__}", "params")
    hops = integer("hops", hops)
    choice("timing", timing, TIMINGS)
    choice("method", method, METHODS)
    if control_variable is not None:
        choice("control_variable", control_variable, ("stroke", "duty"))
    controller = None
    controls: list[list[float]] = [[0.0]]
    if isinstance(control, BuiltinController):
        controller = control.spec()
    elif callable(getattr(control, "control", None)):
        raise ParameterError(
            "control: a Python controller runs only in hopper.simulate (it would hold the GIL in "
            "every thread); a batch takes a built-in one from hopper.control, or fixed controls",
            "control",
        )
    elif control is not None:
        controls = _fixed_controls(control, hops, timing)
    elif timing != "closed":
        raise ParameterError("control is required unless timing='closed'", "control")
    heights = _per_run("initial_foot_height_m", initial_foot_height_m)
    delays = _per_run("exhaust_delay_after_liftoff_s", exhaust_delay_after_liftoff_s)
    threads = integer("threads", threads, maximum=MAX_THREADS)
    rtol = real("rtol", rtol)
    hop_timeout_s = real("hop_timeout_s", hop_timeout_s)
    if not params_list:
        # Nothing to run, but the options are checked as a run would check them (on the
        # default robot, for no hop).
        params_list, hops, empty = [_core.Params.default()], 0, True
    else:
        empty = False
    try:
        raw = _core.simulate_batch(
            params_list,
            hops,
            controls,
            controller=controller,
            timing=timing,
            control_variable=control_variable,
            rtol=rtol,
            method=method,
            initial_foot_height_m=heights,
            exhaust_delay_after_liftoff_s=delays,
            hop_timeout_s=hop_timeout_s,
            threads=threads,
        )
    except InterruptedRun as err:
        # The core hands over plain dicts; the caller gets the same runs as on success.
        err.result = [_run(r) for r in cast(list[dict[str, Any]], err.result)]
        raise
    return [] if empty else [_run(r) for r in raw]


def _run(raw: dict[str, Any]) -> BatchRun:
    return BatchRun(hops=raw["hops"], status=raw["status"], error=raw["error"])
