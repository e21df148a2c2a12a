"""Training data for the inverse model: hops with random controls from random apexes, via the sweep engine."""

from __future__ import annotations

import json
import math
import os
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from .. import _core
from .._checks import integer, real
from .._loading import load_params
from ..analysis import MONTE_CARLO_FIELDS
from ..control import control_limits
from ..errors import ParameterError
from ..sweep import MAX_HOPS_PER_RUN, MAX_INITIAL_HEIGHT_M, SPEC_FILE

#: Inputs an inverse model may take (`h_k` is the apex the hop starts from, the target the apex
#: it should reach); the Rust controller computes the same ones from the apexes it measures.
FEATURES = {
    "apex_m": "h_k, the measured apex foot height the hop starts from (m)",
    "apex_change_m": "h_k - h_{k-1}, the hop-to-hop change of the apex height (m)",
    "previous_apex_m": "h_{k-1}, the apex before (m)",
    "previous_control": "u_{k-1}, the control of the hop that ended at h_k",
    "target_apex_m": "the apex height the hop should reach (m)",
}

#: The paper's three inputs s = [x, xdot, y2] read at the apex: the apex height, its
#: hop-to-hop rate and the desired apex (docs/neural.md says why).
DEFAULT_INPUTS = ("apex_m", "apex_change_m", "target_apex_m")


def dataset_spec(
    runs: int,
    *,
    hops: int = 20,
    base: str = "default",
    seed: int = 0,
    randomise: float = 0.0,
    fields: Sequence[str] = MONTE_CARLO_FIELDS,
    control_variable: str | None = None,
    max_initial_height_m: float = 0.3,
    chunk_runs: int = 1000,
    control_range: tuple[float, float] | None = None,
) -> dict[str, Any]:
    """The sweep spec of a training set: `runs` runs of `hops` hops, each hop with a control
    drawn uniformly within the preset's actuator limits, each run released from a uniform
    random height in ``[0, max_initial_height_m]``; with ``randomise > 0`` every field in
    `fields` is drawn within +-randomise of the preset (domain randomisation). `control_range`
    narrows the controls drawn (default: the actuator limits; for the duty cycle from 0.35,
    since below about 0.3 the `default` robot stops hopping, which ends the run).
    `randomise` lies in [0, 1) (a relative width), `max_initial_height_m` in (0, 100] m, `seed`
    in [0, 2^64); a bad argument is a `ParameterError` naming it."""
    runs = integer("runs", runs, 1, 2**63 - 1)
    hops = integer("hops", hops, 2, MAX_HOPS_PER_RUN)
    seed = integer("seed", seed, 0, 2**64 - 1)
    chunk_runs = integer("chunk_runs", chunk_runs, 1, 2**63 - 1)
    if not isinstance(base, (str, os.PathLike)):
        raise ParameterError(f"base must be a preset name or a parameter file, got {base!r:.80}", "base")
    base = os.fspath(base)
    if Path(base).is_file():
        # The dataset is read from other folders later (`hopper train`): a file by its full path.
        base = str(Path(base).resolve())
    randomise = real("randomise", randomise, finite=True)
    if not 0.0 <= randomise < 1.0:
        raise ParameterError(
            f"randomise must lie in [0, 1) (+-randomise of each field; 0: none), got {randomise}", "randomise"
        )
    fields = _names("fields", fields, [f["name"] for f in _core.param_fields()])
    max_initial_height_m = real("max_initial_height_m", max_initial_height_m, finite=True)
    if not 0.0 < max_initial_height_m <= MAX_INITIAL_HEIGHT_M:
        raise ParameterError(
            f"max_initial_height_m must lie in (0, {MAX_INITIAL_HEIGHT_M:g}] m, got {max_initial_height_m}",
            "max_initial_height_m",
        )
    params = load_params(base)
    d = params.to_dict()
    limit_low, limit_high = control_limits(params, control_variable or "stroke")
    if control_range is not None:
        try:
            low_in, high_in = control_range
        except (TypeError, ValueError):
            raise ParameterError(
                f"control_range must be a pair (LOW, HIGH), got {control_range!r:.80}", "control_range"
            ) from None
        low, high = real("control_range", low_in), real("control_range", high_in)
        if not (math.isfinite(low) and math.isfinite(high) and low < high):
            raise ParameterError(
                f"control_range: need finite LOW < HIGH, got ({low:g}, {high:g})", "control_range"
            )
        if low < limit_low or high > limit_high:
            raise ParameterError(
                f"control_range: ({low:g}, {high:g}) leaves the actuator limits of the "
                f"{control_variable or 'stroke'} control [{limit_low:g}, {limit_high:g}] of {base!r} "
                "(every control outside them would be clamped to a limit)",
                "control_range",
            )
    else:
        low, high = limit_low, limit_high
        if control_variable == "duty":
            low = max(low, 0.35)
    spec: dict[str, Any] = {
        "base": base,
        "hops": hops,
        "seed": seed,
        "samples": runs,
        "chunk_runs": chunk_runs,
        "random_controls": {"low": low, "high": high},
        "initial_foot_height_m": {"dist": "uniform", "low": 0.0, "high": max_initial_height_m},
    }
    if control_variable is not None:
        spec["control_variable"] = control_variable
    if randomise > 0:
        # A field that is 0 in the base has no relative spread: it stays 0.
        spec["random"] = {
            name: {"dist": "relative", "width": randomise} for name in fields if float(d[name]) != 0.0
        }
        if "static_friction_n" in fields and "dynamic_friction_n" in fields:
            # Keep the sliding friction below the static one whatever the draws.
            gap = float(d["static_friction_n"]) * (1 - randomise) - float(d["dynamic_friction_n"]) * (
                1 + randomise
            )
            if gap < 0:
                del spec["random"]["dynamic_friction_n"]
    return spec


def _names(name: str, values: Any, known: Sequence[str]) -> tuple[str, ...]:
    """A sequence of names each in `known` (one name alone may be a str), else a `ParameterError`."""
    if isinstance(values, str):
        values = (values,)
    if not isinstance(values, Sequence):
        raise ParameterError(f"{name} must be a sequence of names, got {values!r:.80}", name)
    unknown = [v for v in values if not isinstance(v, str) or v not in known]
    if unknown:
        raise ParameterError(f"{name}: unknown {unknown} (known: {list(known)})", name)
    twice = sorted({v for v in values if list(values).count(v) > 1})
    if twice:
        raise ParameterError(f"{name}: {twice} named more than once", name)
    return tuple(values)


def make_dataset(
    out: str | os.PathLike[str],
    spec: dict[str, Any],
    *,
    threads: int = 0,
    resume: bool = False,
    quiet: bool = False,
) -> Any:
    """Runs the spec (see `dataset_spec`) into a Parquet dataset folder; resumable like a sweep."""
    from ..sweep import run_sweep

    return run_sweep(spec, out, threads=threads, resume=resume, quiet=quiet)


@dataclass(frozen=True)
class TrainingData:
    """Inputs `x` (one row per hop, columns named by `inputs`), the control applied `y`, and
    the run each row came from (`run`, for splitting by run)."""

    x: np.ndarray
    y: np.ndarray
    run: np.ndarray
    inputs: tuple[str, ...]
    control_variable: str
    base: str
    #: The base's parameter values as the dataset stored them (its `_spec.json`), if known.
    base_params: dict[str, Any] | None = None

    def __len__(self) -> int:
        return int(self.y.size)

    def params(self) -> _core.Params:
        """The robot the data came from: the values the dataset stored, so that a dataset
        copied elsewhere, or made with a parameter file since moved or edited, still names
        its robot; else `base` loaded now."""
        if self.base_params:
            return _core.Params.default().replace(**self.base_params)
        return load_params(self.base)


def training_arrays(
    source: Any,
    inputs: Sequence[str] = DEFAULT_INPUTS,
    *,
    control_variable: str = "stroke",
    base: str = "default",
) -> TrainingData:
    """The inverse model's samples from a dataset (a folder written by `make_dataset`, or a
    `pyarrow.Table` of its rows): hop ``i`` of a run gives ``inputs -> control`` with the
    apex it started from (the previous hop's, or the release height for the first hop) and
    the apex it reached as the target. Rows whose inputs are unknown (e.g. the apex change of
    a run's first hop) are dropped. A bad argument is a `ParameterError` naming it."""
    inputs = _names("inputs", inputs, list(FEATURES))
    if not inputs:
        raise ParameterError(f"inputs: name at least one (known: {list(FEATURES)})", "inputs")
    if control_variable not in ("stroke", "duty"):
        raise ParameterError(
            f"control_variable must be 'stroke' or 'duty', got {control_variable!r}", "control_variable"
        )
    if not isinstance(base, str):
        raise ParameterError(f"base must be a preset name or a parameter file, got {base!r:.80}", "base")
    if isinstance(source, (str, os.PathLike)):
        from ..sweep import read

        try:
            table = read(source)
        except ParameterError as err:
            if err.name != "out":
                raise
            message = f"source: the dataset {os.fspath(source)} is not finished ({err}); finish it with "
            raise ParameterError(message + "`hopper dataset ... --resume`", "source") from None
        _check_columns(table.column_names, f"the dataset {os.fspath(source)}")
        stored = _spec_json(source)  # read once: the spec and the base's values
        meta = dict(stored.get("spec", {}))
        control_variable = meta.get("control_variable") or control_variable
        base = meta.get("base", base)
        values = stored.get("base_params")
        base_params = dict(values) if isinstance(values, dict) else None
    elif isinstance(getattr(source, "column_names", None), list) and hasattr(source, "sort_by"):
        base_params = None
        _check_columns(source.column_names, "the table")
        table = source.sort_by([("run", "ascending"), ("hop", "ascending")])
    else:
        raise ParameterError(
            "source must be a dataset folder (make_dataset) or a pyarrow.Table of its rows, "
            f"got {source!r:.80}",
            "source",
        )
    run = table.column("run").to_numpy()
    hop = table.column("hop").to_numpy()
    u = table.column("control").to_numpy()
    reached = table.column("measured_apex_m").to_numpy()
    released = table.column("initial_foot_height_m").to_numpy()
    same_run = np.r_[False, run[1:] == run[:-1]]
    same_run2 = np.r_[False, False, run[2:] == run[:-2]]
    start = np.where(hop == 0, released, np.where(same_run, np.r_[np.nan, reached[:-1]], np.nan))
    before = np.where(
        hop == 1, released, np.where(same_run2 & (hop >= 2), np.r_[np.nan, np.nan, reached[:-2]], np.nan)
    )
    previous_u = np.where(same_run & (hop >= 1), np.r_[np.nan, u[:-1]], np.nan)
    columns = {
        "apex_m": start,
        "apex_change_m": start - before,
        "previous_apex_m": before,
        "previous_control": previous_u,
        "target_apex_m": reached,
    }
    x = np.column_stack([columns[name] for name in inputs])
    keep = np.all(np.isfinite(x), axis=1) & np.isfinite(u)
    return TrainingData(
        x=np.ascontiguousarray(x[keep]),
        y=np.ascontiguousarray(u[keep]),
        run=run[keep],
        inputs=tuple(inputs),
        control_variable=control_variable,
        base=base,
        base_params=base_params,
    )


#: The columns of a dataset that `training_arrays` reads (those `make_dataset` writes).
DATASET_COLUMNS = ("run", "hop", "control", "measured_apex_m", "initial_foot_height_m")


def _check_columns(names: Sequence[str], what: str) -> None:
    """Raises a `ParameterError` naming `source` and the missing columns of a dataset."""
    missing = [name for name in DATASET_COLUMNS if name not in names]
    if missing:
        raise ParameterError(
            f"source: {what} lacks column(s) {', '.join(missing)}; a training set needs "
            f"{', '.join(DATASET_COLUMNS)} (as hopper dataset writes them)",
            "source",
        )


def _spec_json(folder: Any) -> dict[str, Any]:
    """A dataset folder's `_spec.json` (the spec it was made from, the base's values), or {}."""
    marker = Path(folder) / SPEC_FILE
    if not marker.exists():
        return {}
    return dict(json.loads(marker.read_text()))
