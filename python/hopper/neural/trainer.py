"""Training the inverse model in torch (Levenberg-Marquardt, Adam or L-BFGS) and saving it as safetensors."""

from __future__ import annotations

import json
import math
import numbers
import os
import sys
import time
from collections.abc import Sequence
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

from .. import __version__
from .._checks import choice, integer, real
from ..errors import ParameterError
from .data import FEATURES, TrainingData
from .network import Network, model_hash, params_hash

METHODS = ("lm", "adam", "lbfgs")
SCALINGS = ("standard", "minmax")

#: The widest hidden layer and the most hidden layers `TrainSettings` accepts.
MAX_WIDTH = 4096
MAX_LAYERS = 16
#: The most weights (biases included) of a net trained by LM, which forms a dense p x p matrix.
MAX_LM_WEIGHTS = 10_000


def n_weights(inputs: int, hidden: Sequence[int]) -> int:
    """The number of weights, biases included, of a net of `inputs` inputs, `hidden` tanh layers
    and one output."""
    sizes = [inputs, *hidden, 1]
    return sum((a + 1) * b for a, b in zip(sizes[:-1], sizes[1:], strict=True))


@dataclass(frozen=True)
class TrainSettings:
    """`hidden` widths of the tanh layers (the paper: one of 15); `method` "lm" (MATLAB
    `trainlm` semantics, `hopper.neural.lm.LMSettings`), "adam" or "lbfgs" (for larger nets);
    `epochs` (None: 1750 for LM, 300 for Adam, 200 for L-BFGS); the split of the runs into
    train, validation and test; `seed` fixes the split and the initial weights; `scaling` of the
    inputs and the output, from the training split: "standard" (mean 0, standard deviation 1) or
    "minmax" (each onto [-1, 1], MATLAB's `mapminmax`, the default of its `feedforwardnet`).

    Size caps: at most `MAX_LAYERS` (16) hidden layers of at most `MAX_WIDTH` (4096) each, and
    for "lm" at most `MAX_LM_WEIGHTS` (10,000) weights in all, biases included (LM forms a dense
    weights x weights matrix each epoch); the gradient methods suit larger nets. `split` is any
    three real fractions (a tuple, a list or a NumPy array). A bad field is a `ParameterError`
    naming it (`validate`, which `train` calls)."""

    hidden: tuple[int, ...] = (15,)
    method: str = "lm"
    epochs: int | None = None
    split: tuple[float, float, float] = (0.7, 0.15, 0.15)
    seed: int = 0
    learning_rate: float = 3e-3
    batch_size: int = 8192
    max_fail: int = 6
    chunk: int = 8192
    scaling: str = "standard"

    @property
    def epoch_limit(self) -> int:
        """`epochs`, or the method's default (the settings are validated first)."""
        self.validate()
        return self.epochs or {"lm": 1750, "adam": 300, "lbfgs": 200}[self.method]

    def validate(self, inputs: int | None = None) -> None:
        """Every field checked: a bad one is a `ParameterError` naming it. With `inputs`, the
        number of inputs of the net, the LM weight cap is checked exactly (without, for one input)."""
        self.normalised(inputs)

    def normalised(self, inputs: int | None = None) -> TrainSettings:
        """The settings validated (see `validate`), with plain Python numbers in place of NumPy
        scalars and arrays (so that they can be written as JSON)."""
        choice("method", self.method, METHODS)
        choice("scaling", self.scaling, SCALINGS)
        hidden = (
            self.hidden.tolist()
            if isinstance(self.hidden, np.ndarray) and self.hidden.ndim == 1
            else self.hidden
        )
        if (
            isinstance(hidden, (str, bytes))
            or not isinstance(hidden, Sequence)
            or not hidden
            or any(isinstance(h, bool) or not isinstance(h, numbers.Integral) or h < 1 for h in hidden)
        ):
            raise ParameterError(f"hidden: need a sequence of widths >= 1, got {self.hidden!r:.80}", "hidden")
        widths = tuple(int(h) for h in hidden)
        if len(widths) > MAX_LAYERS:
            raise ParameterError(
                f"hidden: {len(widths)} hidden layers exceed the cap of {MAX_LAYERS}", "hidden"
            )
        if max(widths) > MAX_WIDTH:
            raise ParameterError(
                f"hidden: a layer of width {max(widths)} exceeds the cap of {MAX_WIDTH}", "hidden"
            )
        if self.method == "lm":
            p = n_weights(1 if inputs is None else inputs, widths)
            if p > MAX_LM_WEIGHTS:
                raise ParameterError(
                    f"hidden: {widths} gives {p} weights, above the cap of {MAX_LM_WEIGHTS} for method 'lm' "
                    "(a dense weights x weights matrix each epoch); use 'adam' or 'lbfgs' for larger nets",
                    "hidden",
                )
        epochs = None if self.epochs is None else integer("epochs", self.epochs, minimum=1)
        seed = integer("seed", self.seed)
        batch_size = integer("batch_size", self.batch_size, minimum=1)
        max_fail = integer("max_fail", self.max_fail, minimum=1)
        chunk = integer("chunk", self.chunk, minimum=1)
        learning_rate = real("learning_rate", self.learning_rate, finite=True)
        if not learning_rate > 0:
            raise ParameterError(f"learning_rate: must be > 0, got {self.learning_rate!r}", "learning_rate")
        split: Any = self.split
        if isinstance(split, np.ndarray):
            split = split.tolist() if split.ndim == 1 else ()
        elif isinstance(split, (str, bytes)) or not isinstance(split, Sequence):
            split = ()
        if (
            len(split) != 3
            or not all(
                not isinstance(f, bool) and isinstance(f, numbers.Real) and math.isfinite(f) and float(f) >= 0
                for f in split
            )
            or not math.isclose(sum(split), 1.0)
        ):
            raise ParameterError(f"split: three fractions summing to 1, got {self.split!r:.80}", "split")
        fractions = (float(split[0]), float(split[1]), float(split[2]))
        if fractions[0] <= 0:
            raise ParameterError(
                f"split: the training fraction must be above 0 (the net is fitted to it), got {fractions}",
                "split",
            )
        return replace(
            self,
            hidden=widths,
            epochs=epochs,
            split=fractions,
            seed=seed,
            learning_rate=learning_rate,
            batch_size=batch_size,
            max_fail=max_fail,
            chunk=chunk,
        )


@dataclass
class TrainedModel:
    """The trained net (`network`, evaluated by the Rust core), the metrics (RMSE of the control
    on each split, epochs, stop reason, seconds) and the per-epoch history."""

    network: Network
    metrics: dict[str, Any]
    history: list[dict[str, float]] = field(default_factory=list)

    def save(self, path: str | os.PathLike[str]) -> None:
        self.network.save(path)


def _scaling(values: np.ndarray, how: str) -> tuple[np.ndarray, np.ndarray]:
    """Per column, the offset and scale that normalise `values` as (v - offset) / scale: the
    mean and standard deviation, or the midrange and half-range ("minmax": onto [-1, 1]). A
    constant column gets scale 1."""
    if how == "minmax":
        lo, hi = values.min(axis=0), values.max(axis=0)
        offset, scale = (hi + lo) / 2.0, (hi - lo) / 2.0
    else:
        offset, scale = values.mean(axis=0), values.std(axis=0)
    return offset, np.where(scale > 0, scale, 1.0)


def split_by_run(runs: np.ndarray, fractions: Sequence[float], seed: int) -> tuple[np.ndarray, ...]:
    """Boolean masks (train, validation, test) assigning whole runs to one split, seeded.

    A part whose fraction is above 0 but that would get no whole run (too few runs) is a
    `ParameterError` naming `split`."""
    ids = np.unique(runs)
    order = np.random.default_rng(seed).permutation(ids)
    n_train = int(round(fractions[0] * ids.size))
    n_val = min(int(round(fractions[1] * ids.size)), ids.size - n_train)
    counts = (n_train, n_val, ids.size - n_train - n_val)
    for part, fraction, count in zip(("training", "validation", "test"), fractions, counts, strict=True):
        if fraction > 0 and count < 1:
            raise ParameterError(
                f"split: {ids.size} run(s) leave the {part} part (fraction {fraction:g}) without a run "
                "(whole runs go to one part); give more runs, or a split with that fraction 0",
                "split",
            )
    groups = (order[:n_train], order[n_train : n_train + n_val], order[n_train + n_val :])
    return tuple(np.isin(runs, g) for g in groups)


def _init(sizes: list[int], seed: int) -> list[tuple[Any, Any]]:
    import torch

    rng = np.random.default_rng(seed)
    out = []
    for n_in, n_out in zip(sizes[:-1], sizes[1:], strict=True):
        bound = math.sqrt(6.0 / (n_in + n_out))  # Glorot
        w = rng.uniform(-bound, bound, size=(n_out, n_in))
        out.append((torch.tensor(w, dtype=torch.float64), torch.zeros(n_out, dtype=torch.float64)))
    return out


def _fit_gradient(
    method: str, weights: list[Any], x: Any, t: Any, xv: Any, tv: Any, s: TrainSettings, bar: Any
) -> tuple[list[tuple[Any, Any]], str, list[dict[str, float]]]:
    import torch

    from .lm import forward

    params = [p.clone().requires_grad_(True) for pair in weights for p in pair]

    def pairs() -> list[tuple[Any, Any]]:
        return [(params[i], params[i + 1]) for i in range(0, len(params), 2)]

    epochs = s.epoch_limit
    gen = torch.Generator().manual_seed(s.seed)
    best = [p.detach().clone() for p in params]
    best_val, fails, stop = math.inf, 0, "epochs"
    history: list[dict[str, float]] = []
    start = time.perf_counter()
    opt: Any
    if method == "adam":
        opt = torch.optim.Adam(params, lr=s.learning_rate)
    else:
        opt = torch.optim.LBFGS(params, lr=1.0, max_iter=20, history_size=20, line_search_fn="strong_wolfe")
    try:
        for epoch in range(1, epochs + 1):
            if method == "adam":
                for idx in torch.randperm(x.shape[0], generator=gen).split(s.batch_size):
                    opt.zero_grad()
                    loss = torch.mean((forward(pairs(), x[idx]) - t[idx]) ** 2)
                    loss.backward()
                    opt.step()
            else:

                def closure() -> Any:
                    opt.zero_grad()
                    loss = torch.mean((forward(pairs(), x) - t) ** 2)
                    loss.backward()
                    return loss

                opt.step(closure)
            with torch.no_grad():
                mse = float(torch.mean((forward(pairs(), x) - t) ** 2))
                val = float(torch.mean((forward(pairs(), xv) - tv) ** 2)) if xv.shape[0] else mse
            entry = {
                "epoch": float(epoch),
                "mse": mse,
                "val_mse": val,
                "seconds": time.perf_counter() - start,
            }
            history.append(entry)
            bar(entry)
            if val < best_val:
                best_val, fails, best = val, 0, [p.detach().clone() for p in params]
            else:
                fails += 1
                if fails >= s.max_fail:
                    stop = "max_fail"
                    break
    except KeyboardInterrupt:
        stop = "interrupted"
    weights = [(best[i], best[i + 1]) for i in range(0, len(best), 2)]
    return weights, stop, history


def train(
    data: TrainingData,
    settings: TrainSettings = TrainSettings(),
    *,
    progress: bool = True,
) -> TrainedModel:
    """Trains the inverse model on `data` (from `training_arrays`): inputs and output are
    normalised from the training split (mean and std, or onto [-1, 1] with
    `settings.scaling="minmax"`; stored with the weights), whole runs
    go to one split, and the weights of the best validation epoch are kept. Needs torch (the
    `train` extra). Ctrl-C stops training and keeps the best weights so far."""
    import torch
    from tqdm import tqdm

    from .lm import LMSettings, levenberg_marquardt

    if not isinstance(settings, TrainSettings):
        raise ParameterError(
            f"settings must be a hopper.neural.trainer.TrainSettings, got {settings!r:.80}", "settings"
        )
    settings = settings.normalised()
    data = _checked_data(data)
    settings = settings.normalised(inputs=data.x.shape[1])
    data.params()  # a robot that cannot be loaded fails now, not after training
    train_m, val_m, test_m = split_by_run(data.run, settings.split, settings.seed)
    x_mean, x_std = _scaling(data.x[train_m], settings.scaling)
    y_offset, y_scale = _scaling(data.y[train_m][:, None], settings.scaling)
    y_mean, y_std = float(y_offset[0]), float(y_scale[0])

    def tensors(mask: np.ndarray) -> tuple[Any, Any]:
        x = torch.from_numpy((data.x[mask] - x_mean) / x_std)
        return x, torch.from_numpy((data.y[mask] - y_mean) / y_std)

    (x, t), (xv, tv), (xt, tt) = tensors(train_m), tensors(val_m), tensors(test_m)
    sizes = [data.x.shape[1], *[int(h) for h in settings.hidden], 1]
    weights = _init(sizes, settings.seed)
    epochs = settings.epoch_limit
    # A bar only on a terminal, as the sweep's: piped to a file it would fill it with updates.
    shown = progress and sys.stderr.isatty()
    bar = tqdm(total=epochs, unit="epoch", disable=not shown, leave=False, dynamic_ncols=True)

    def report(entry: dict[str, float]) -> None:
        shown = {"mse": f"{entry['mse']:.3g}"}
        if "val_mse" in entry:
            shown["val"] = f"{entry['val_mse']:.3g}"
        if "mu" in entry:
            shown["mu"] = f"{entry['mu']:.0e}"
        bar.set_postfix(shown, refresh=False)
        bar.update(1)

    start = time.perf_counter()
    try:
        if settings.method == "lm":
            lm = LMSettings(epochs=epochs, max_fail=settings.max_fail, chunk=settings.chunk)
            result = levenberg_marquardt(weights, x, t, xv, tv, lm, callback=report)
            weights, stop, history = result.weights, result.stop_reason, result.history
        else:
            weights, stop, history = _fit_gradient(settings.method, weights, x, t, xv, tv, settings, report)
    finally:
        bar.close()
    seconds = time.perf_counter() - start
    weights = [(w.detach().to(torch.float64), b.detach().to(torch.float64)) for w, b in weights]

    def rmse(xs: Any, ts: Any) -> float:
        from .lm import forward

        if xs.shape[0] == 0:
            return math.nan
        with torch.no_grad():
            return float(torch.sqrt(torch.mean((forward(weights, xs) - ts) ** 2))) * y_std

    metrics: dict[str, Any] = {
        "method": settings.method,
        "scaling": settings.scaling,
        "hidden": list(settings.hidden),
        "epochs": len(history),
        "stop_reason": stop,
        "seconds": round(seconds, 3),
        "samples": {"train": int(train_m.sum()), "validation": int(val_m.sum()), "test": int(test_m.sum())},
        "rmse_train": rmse(x, t),
        "rmse_validation": rmse(xv, tv),
        "rmse_test": rmse(xt, tt),
        "seed": settings.seed,
    }
    network = _to_network(weights, data, (x_mean, x_std, y_mean, y_std), metrics)
    return TrainedModel(network=network, metrics=metrics, history=history)


def _real_array(field_name: str, value: Any, ndim: int) -> np.ndarray:
    """A field of `TrainingData` as a finite array of real numbers of `ndim` dimensions (floats as
    float64), else a `ParameterError` naming `data` and the field."""
    try:
        array = np.asarray(value)
    except (TypeError, ValueError):
        array = np.asarray(None)
    if array.dtype.kind not in "iuf" or array.ndim != ndim:
        raise ParameterError(
            f"data.{field_name} must be a {ndim}-D array of real numbers, got "
            f"{type(value).__name__} of shape {array.shape} and dtype {array.dtype}",
            "data",
        )
    array = np.ascontiguousarray(array, dtype=np.float64) if array.dtype.kind == "f" else array
    if array.dtype.kind == "f" and not np.all(np.isfinite(array)):
        raise ParameterError(f"data.{field_name} holds NaN or infinite values", "data")
    return array


def _checked_data(data: Any) -> TrainingData:
    """`data` checked before any training (float32 arrays and lists become float64 arrays)."""
    if not isinstance(data, TrainingData):
        raise ParameterError(
            f"data must be a hopper.neural.TrainingData (from training_arrays), got {type(data).__name__}",
            "data",
        )
    x = np.ascontiguousarray(_real_array("x", data.x, 2), dtype=np.float64)
    y = np.ascontiguousarray(_real_array("y", data.y, 1), dtype=np.float64)
    run = _real_array("run", data.run, 1)
    inputs = data.inputs
    if (
        isinstance(inputs, str)
        or not isinstance(inputs, Sequence)
        or not inputs
        or any(not isinstance(name, str) or name not in FEATURES for name in inputs)
    ):
        raise ParameterError(f"data.inputs: need names among {list(FEATURES)}, got {inputs!r:.80}", "data")
    if x.shape[1] != len(inputs):
        raise ParameterError(
            f"data.x has {x.shape[1]} column(s) but data.inputs names {len(inputs)}: {list(inputs)}", "data"
        )
    if not (x.shape[0] == y.shape[0] == run.shape[0]):
        raise ParameterError(
            f"data: x, y and run need one row per sample, got {x.shape[0]}, {y.shape[0]} and {run.shape[0]}",
            "data",
        )
    if data.control_variable not in ("stroke", "duty"):
        raise ParameterError(
            f"data.control_variable must be 'stroke' or 'duty', got {data.control_variable!r:.80}", "data"
        )
    if not isinstance(data.base, str):
        raise ParameterError(
            f"data.base must be a preset name or a parameter file, got {data.base!r:.80}", "data"
        )
    if y.shape[0] < 10:
        raise ParameterError(f"data: need at least 10 samples, got {y.shape[0]}", "data")
    return replace(data, x=x, y=y, run=run, inputs=tuple(inputs))


def _to_network(
    weights: list[Any], data: TrainingData, norm: tuple[Any, ...], metrics: dict[str, Any]
) -> Network:
    from safetensors.numpy import save

    x_mean, x_std, y_mean, y_std = norm
    tensors: dict[str, np.ndarray] = {}
    for i, (w, b) in enumerate(weights):
        tensors[f"layers.{i}.weight"] = np.ascontiguousarray(w.numpy(), dtype=np.float64)
        tensors[f"layers.{i}.bias"] = np.ascontiguousarray(b.numpy(), dtype=np.float64)
    tensors["input_mean"] = np.asarray(x_mean, dtype=np.float64)
    tensors["input_std"] = np.asarray(x_std, dtype=np.float64)
    tensors["output_mean"] = np.array([y_mean], dtype=np.float64)
    tensors["output_std"] = np.array([y_std], dtype=np.float64)
    base = data.base
    params = data.params()
    metadata = {
        "format": "hopper-mlp",
        "format_version": "1",
        "activation": "tanh",
        "inputs": ",".join(data.inputs),
        "output": "control",
        "control_variable": data.control_variable,
        "preset": base,
        "params_hash": params_hash(params),
        "model_hash": model_hash(tensors),
        "hopper_version": __version__,
        "training": json.dumps(metrics),
    }
    return Network.from_bytes(save(tensors, metadata=metadata))
