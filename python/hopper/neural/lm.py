"""Levenberg-Marquardt for tanh MLPs with MATLAB `trainlm` semantics, J^T J accumulated in float64 chunks."""

from __future__ import annotations

import math
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import torch

from .._checks import integer, real
from ..errors import ParameterError
from .trainer import MAX_LM_WEIGHTS  # LM forms a dense p x p matrix each epoch

Tensor = torch.Tensor


@dataclass(frozen=True)
class LMSettings:
    """`trainlm`'s parameters: ``mu`` start, ``mu_dec`` on a successful step, ``mu_inc`` on a
    failed one, stop when ``mu > mu_max``, after ``max_fail`` epochs in a row without a better
    validation error, after ``epochs`` epochs, when the gradient norm falls below ``min_grad``,
    or when the training MSE reaches ``goal``. ``chunk`` samples of the Jacobian are formed at
    a time, so the Jacobian takes ``chunk x parameters`` whatever the number of samples (the
    accepted trial's hidden activations are kept besides, two copies of
    ``samples x sum(width + 1)`` floats, while they fit in 1 GiB)."""

    epochs: int = 1750
    mu: float = 1e-3
    mu_dec: float = 0.1
    mu_inc: float = 10.0
    mu_max: float = 1e10
    max_fail: int = 6
    min_grad: float = 1e-7
    goal: float = 0.0
    chunk: int = 8192

    def __post_init__(self) -> None:
        for name in ("epochs", "max_fail", "chunk"):
            integer(name, getattr(self, name), minimum=1)
        for name in ("mu", "mu_dec", "mu_inc", "mu_max", "min_grad", "goal"):
            real(name, getattr(self, name), finite=True)
        # Integers >= 1 and finite reals are checked above; the ranges below.
        checks = [
            ("mu", self.mu > 0, "> 0 and finite (mu_inc could never raise 0)"),
            ("mu_dec", 0 < self.mu_dec < 1, "in (0, 1)"),
            ("mu_inc", self.mu_inc > 1, "> 1 and finite"),
            ("mu_max", self.mu_max > self.mu, "finite and above mu"),
            ("min_grad", self.min_grad >= 0, ">= 0"),
            ("goal", self.goal >= 0, ">= 0"),
        ]
        for name, ok, want in checks:
            if not ok:
                raise ParameterError(f"{name}: must be {want}, got {getattr(self, name)!r}", name)


@dataclass
class LMResult:
    """The weights with the best validation error, the reason training stopped, and one history
    entry per epoch (``epoch``, ``mse``, ``val_mse``, ``mu``, ``seconds``)."""

    weights: list[tuple[Tensor, Tensor]]
    stop_reason: str
    best_epoch: int
    history: list[dict[str, float]] = field(default_factory=list)


def sizes_of(weights: list[tuple[Tensor, Tensor]]) -> int:
    """Number of parameters of a net given as ``[(W, b), ...]``."""
    return sum(w.numel() + b.numel() for w, b in weights)


def forward(weights: list[tuple[Tensor, Tensor]], x: Tensor) -> Tensor:
    """The net's normalised output for normalised inputs `x` (tanh hidden layers, linear out)."""
    a = x
    for w, b in weights[:-1]:
        a = torch.tanh(torch.addmm(b, a, w.T))
    w, b = weights[-1]
    return torch.addmm(b, a, w.T)[:, 0]


def _augmented(weights: list[tuple[Tensor, Tensor]]) -> list[Tensor]:
    """Each layer as one matrix ``[W | b]`` (the order of the flat parameter vector)."""
    return [torch.cat([w, b[:, None]], dim=1) for w, b in weights]


def _inputs_t(x: Tensor) -> Tensor:
    """The inputs feature-major, ``(inputs + 1, n)`` with a last row of ones (the bias input).
    Every array of the training loop is feature-major: the Jacobian's rows are then
    contiguous outer products, about 30 % faster to form than sample-major ones."""
    out = torch.empty(x.shape[1] + 1, x.shape[0], dtype=x.dtype)
    out[:-1] = x.T
    out[-1] = 1.0
    return out


def _hidden_t(mats: list[Tensor], xt: Tensor, outs: list[Tensor] | None = None) -> list[Tensor]:
    """The hidden activations of feature-major inputs, each ``(width + 1, n)`` with a last row of
    ones (the next layer's bias input), written into `outs` when given."""
    if outs is None:
        outs = [torch.empty(m.shape[0] + 1, xt.shape[1], dtype=xt.dtype) for m in mats[:-1]]
    a = xt
    for m, o in zip(mats[:-1], outs, strict=True):
        torch.tanh(m @ a, out=o[:-1])
        o[-1] = 1.0
        a = o
    return outs


def _jacobian_t(mats: list[Tensor], xt: Tensor, hidden: list[Tensor], jt: Tensor) -> Tensor:
    """Writes the transposed Jacobian ``J^T`` (parameters x samples) into `jt` from the
    feature-major inputs and hidden activations; returns the output. One outer product per
    layer: the rows of layer ``l`` are ``delta_l (x) [a_{l-1}, 1]``, row-major over ``[W | b]``."""
    inputs = [xt, *hidden]
    n = xt.shape[1]
    y = mats[-1][0] @ inputs[-1]
    row = jt.shape[0]
    delta: Tensor | None = None  # None: the output layer, delta = 1
    for layer in range(len(mats) - 1, -1, -1):
        a_in = inputs[layer]
        n_out, n_in = mats[layer].shape
        row -= n_out * n_in
        block = jt[row : row + n_out * n_in]
        if delta is None:
            block.copy_(a_in)
        else:
            torch.mul(delta[:, None, :], a_in[None, :, :], out=block.view(n_out, n_in, n))
        if layer > 0:
            a = a_in[:-1]
            back = mats[layer][:, :-1]
            g = back[0][:, None].expand(-1, n) if delta is None else back.T @ delta
            # delta = g (1 - a^2), as g - (g a) a in one fused pass.
            delta = torch.addcmul(g, g * a, a, value=-1.0)
    return y


def jacobian(
    weights: list[tuple[Tensor, Tensor]], x: Tensor, out: Tensor | None = None, chunk: int = 8192
) -> tuple[Tensor, Tensor]:
    """The output and its Jacobian with respect to every weight (rows: samples; columns: each
    layer's ``[W | b]`` row-major, the order of `_flatten`), in `x`'s dtype, by one batched
    backward pass per `chunk` samples; written into `out` (shape ``(n, parameters)``) when
    given, so memory beyond it stays at one chunk."""
    mats = [m.to(x.dtype) for m in _augmented(weights)]
    n, p = x.shape[0], sizes_of(weights)
    j = torch.empty(n, p, dtype=x.dtype) if out is None else out[:n]
    y = torch.empty(n, dtype=x.dtype)
    buffer = torch.empty(p, min(chunk, n), dtype=x.dtype)
    for start in range(0, n, chunk):
        xt = _inputs_t(x[start : start + chunk])
        jt = buffer[:, : xt.shape[1]]
        y[start : start + chunk] = _jacobian_t(mats, xt, _hidden_t(mats, xt), jt)
        j[start : start + chunk] = jt.T
    return y, j


#: The hidden activations of every sample, per chunk of samples and per hidden layer, each
#: ``(width + 1, chunk)`` (the last row ones): kept from the accepted trial for the next
#: epoch's Jacobian.
Cache = list[list[Tensor]]


def _new_cache(n: int, chunk: int, shapes: list[tuple[int, int]]) -> Cache:
    return [
        [torch.empty(n_out + 1, min(chunk, n - start), dtype=torch.float64) for n_out, _ in shapes[:-1]]
        for start in range(0, n, chunk)
    ]


def _check_cache(cache: Cache | None, n: int, chunk: int) -> None:
    """A cache is indexed by chunk: it must have been made for these samples and this chunk."""
    if cache is not None and (
        len(cache) != -(-n // chunk) or (cache and cache[0] and cache[0][0].shape[1] != min(chunk, n))
    ):
        raise ValueError(f"activation cache made for other chunks than {n} samples by {chunk}")


def _normal_equations(
    mats: list[Tensor], xt: Tensor, t: Tensor, chunk: int, cache: Cache | None
) -> tuple[Tensor, Tensor]:
    """``J^T J`` and ``J^T e`` summed over chunks in float64 (hidden activations from `cache`
    when the last accepted trial kept them); `xt` feature-major."""
    p = sum(m.numel() for m in mats)
    n = xt.shape[1]
    jtj = torch.zeros(p, p, dtype=torch.float64)
    jte = torch.zeros(p, dtype=torch.float64)
    buffer = torch.empty(p, min(chunk, n), dtype=torch.float64)
    _check_cache(cache, n, chunk)
    for index, start in enumerate(range(0, n, chunk)):
        xc = xt[:, start : start + chunk]
        hidden = cache[index] if cache is not None else _hidden_t(mats, xc)
        jt = buffer[:, : xc.shape[1]]
        y = _jacobian_t(mats, xc, hidden, jt)
        jtj.addmm_(jt, jt.T)
        jte.addmv_(jt, y - t[start : start + chunk])
    return jtj, jte


def _evaluate(
    mats: list[Tensor], xt: Tensor, t: Tensor, chunk: int, into: Cache | None, above: float = math.inf
) -> float:
    """The MSE of feature-major inputs `xt`; with `into`, the hidden activations are written
    there (for the next epoch). Stops with ``inf`` as soon as the partial sum shows the MSE
    cannot be below `above` (the sum of squares only grows, so the answer to ``mse < above``
    is the same)."""
    n = xt.shape[1]
    if n == 0:
        return math.nan
    limit = above * n
    sse = 0.0
    _check_cache(into, n, chunk)
    for index, start in enumerate(range(0, n, chunk)):
        xc = xt[:, start : start + chunk]
        hidden = _hidden_t(mats, xc, into[index] if into is not None else None)
        last = hidden[-1] if hidden else xc
        e = mats[-1][0] @ last - t[start : start + chunk]
        sse += float(e @ e)
        if sse >= limit:
            return math.inf
    return sse / n


def _damped_step(jtj: Tensor, jte: Tensor, mu: float, eye: Tensor) -> Tensor | None:
    """``-(J^T J + mu I)^-1 J^T e`` by a float64 Cholesky factorisation; None when the matrix is
    not numerically positive definite (``J^T J`` of a net is often conditioned 1e12, and exactly
    singular when an input is constant), which LM treats as a failed trial: ``mu`` goes up."""
    factor, info = torch.linalg.cholesky_ex(jtj + mu * eye)
    if int(info) != 0:
        return None
    step = torch.cholesky_solve(-jte[:, None], factor)[:, 0]
    return step if bool(torch.isfinite(step).all()) else None


def _unflatten(weights: list[tuple[Tensor, Tensor]], flat: Tensor) -> list[tuple[Tensor, Tensor]]:
    shapes = [(w.shape[0], w.shape[1] + 1) for w, _ in weights]
    return [(m[:, :-1].clone(), m[:, -1].clone()) for m in _mats_of(flat, shapes)]


def _flatten(weights: list[tuple[Tensor, Tensor]]) -> Tensor:
    return torch.cat([m.reshape(-1) for m in _augmented(weights)])


def _mats_of(flat: Tensor, shapes: list[tuple[int, int]]) -> list[Tensor]:
    out, i = [], 0
    for n_out, n_in in shapes:
        out.append(flat[i : i + n_out * n_in].reshape(n_out, n_in))
        i += n_out * n_in
    return out


def _check_tensor(name: str, value: Any, ndim: int, what: str) -> None:
    """`value` a finite real torch tensor of `ndim` dimensions, else a `ParameterError` naming it."""
    if not isinstance(value, torch.Tensor):
        raise ParameterError(f"{name} must be a torch.Tensor ({what}), got {type(value).__name__}", name)
    if value.ndim != ndim or not value.dtype.is_floating_point:
        raise ParameterError(
            f"{name} must be a floating-point tensor {what}, got shape {tuple(value.shape)} of {value.dtype}",
            name,
        )
    if not bool(torch.isfinite(value).all()):
        raise ParameterError(f"{name} holds NaN or infinite values", name)


def _check_arguments(
    weights: Any, x: Any, t: Any, x_val: Any, t_val: Any, settings: Any, callback: Any
) -> None:
    """The arguments of `levenberg_marquardt`, each checked: a bad one is a `ParameterError` naming it."""
    if not isinstance(weights, (list, tuple)) or not weights:
        raise ParameterError(
            f"weights must be a non-empty list of (W, b) tensor pairs, got {weights!r:.80}", "weights"
        )
    n_in: int | None = None
    for i, pair in enumerate(weights):
        if not isinstance(pair, (list, tuple)) or len(pair) != 2:
            raise ParameterError(
                f"weights[{i}] must be a pair (W, b) of tensors, got {pair!r:.80}", "weights"
            )
        w, b = pair
        _check_tensor("weights", w, 2, f"W of layer {i}, (outputs, inputs)")
        _check_tensor("weights", b, 1, f"b of layer {i}, (outputs,)")
        if b.shape[0] != w.shape[0] or w.shape[0] == 0 or (n_in is not None and w.shape[1] != n_in):
            raise ParameterError(
                f"weights: layer {i} has W {tuple(w.shape)} and b {tuple(b.shape)}, which do not chain "
                f"({n_in} inputs expected, as many biases as outputs)",
                "weights",
            )
        n_in = int(w.shape[0])
    if n_in != 1:
        raise ParameterError(f"weights: the last layer must have one output, got {n_in}", "weights")
    p = sizes_of(list(weights))
    if p > MAX_LM_WEIGHTS:
        raise ParameterError(
            f"weights: {p} weights exceed LM's cap of {MAX_LM_WEIGHTS} (it forms a dense p x p matrix); "
            "use a gradient method for larger nets",
            "weights",
        )
    inputs = int(weights[0][0].shape[1])
    for xn, tn, xs, ts, required in (("x", "t", x, t, True), ("x_val", "t_val", x_val, t_val, False)):
        if not required and xs is None and ts is None:
            continue
        _check_tensor(xn, xs, 2, f"(samples, {inputs})")
        _check_tensor(tn, ts, 1, "(samples,)")
        if xs.shape[1] != inputs:
            raise ParameterError(f"{xn}: the net takes {inputs} inputs, got {xs.shape[1]} columns", xn)
        if (required and xs.shape[0] == 0) or xs.shape[0] != ts.shape[0]:
            raise ParameterError(
                f"{xn}, {tn}: need as many targets as samples"
                f"{', at least one' if required else ''}; got {xs.shape[0]} and {ts.shape[0]}",
                xn,
            )
    if not isinstance(settings, LMSettings):
        raise ParameterError(f"settings must be a LMSettings, got {settings!r:.80}", "settings")
    if callback is not None and not callable(callback):
        raise ParameterError(f"callback must be callable or None, got {callback!r:.80}", "callback")


#: The smallest ``mu`` LM uses: the smallest normal float64.
_MU_FLOOR = sys.float_info.min


def levenberg_marquardt(
    weights: list[tuple[Tensor, Tensor]],
    x: Tensor,
    t: Tensor,
    x_val: Tensor | None = None,
    t_val: Tensor | None = None,
    settings: LMSettings = LMSettings(),
    callback: Callable[[dict[str, float]], Any] | None = None,
) -> LMResult:
    """Trains `weights` (float64, normalised units) to map `x` to `t`, as MATLAB's `trainlm`:
    each epoch forms ``J^T J`` and ``J^T e`` once, then tries ``dw = -(J^T J + mu I)^-1 J^T e``
    with ``mu`` raised by ``mu_inc`` until the MSE falls (then ``mu`` drops by ``mu_dec``).
    Returns the weights of the best validation epoch (the last epoch without validation data).
    `callback` receives each epoch's history entry. Ctrl-C stops training with the best
    weights so far (``stop_reason == "interrupted"``).

    `weights` is ``[(W, b), ...]`` (W ``(outputs, inputs)``, b ``(outputs,)``, one output at the
    end, at most `MAX_LM_WEIGHTS` in all), `x` ``(samples, inputs)``, `t` ``(samples,)``, the
    validation pair likewise or both None; all finite floating-point tensors. A bad argument is
    a `ParameterError` naming it."""
    s = settings
    _check_arguments(weights, x, t, x_val, t_val, settings, callback)
    w = [(a.detach().to(torch.float64).clone(), b.detach().to(torch.float64).clone()) for a, b in weights]
    shapes = [(m.shape[0], m.shape[1]) for m in _augmented(w)]
    flat = _flatten(w)
    xa = _inputs_t(x.to(torch.float64))
    have_val = x_val is not None and t_val is not None and x_val.shape[0] > 0
    xva = _inputs_t(x_val.to(torch.float64)) if have_val else None  # type: ignore[union-attr]
    # Keeping the accepted trial's activations saves the next epoch's forward pass.
    keep = 2 * x.shape[0] * sum(n + 1 for n, _ in shapes[:-1]) * 8 < 1 << 30
    cache = _new_cache(x.shape[0], s.chunk, shapes) if keep else None
    spare = _new_cache(x.shape[0], s.chunk, shapes) if keep else None
    mu = s.mu
    mse = _evaluate(_mats_of(flat, shapes), xa, t, s.chunk, cache)
    best_val = _evaluate(_mats_of(flat, shapes), xva, t_val, s.chunk, None) if have_val else math.inf  # type: ignore[arg-type]
    best, best_epoch, fails = flat, 0, 0
    history: list[dict[str, float]] = []
    stop = "epochs"
    eye = torch.eye(flat.numel(), dtype=torch.float64)
    start = time.perf_counter()
    try:
        for epoch in range(1, s.epochs + 1):
            if mse <= s.goal:
                stop = "goal"
                break
            jtj, jte = _normal_equations(_mats_of(flat, shapes), xa, t, s.chunk, cache)
            gradient = 2.0 * float(torch.linalg.vector_norm(jte)) / x.shape[0]
            if gradient < s.min_grad:
                stop = "min_grad"
                break
            improved = False
            while mu <= s.mu_max:
                # A step that cannot be factorised at this mu is a failed trial, like one that
                # does not lower the error; a failing trial is stopped as soon as its partial
                # error exceeds the current one.
                step = _damped_step(jtj, jte, mu, eye)
                if step is not None:
                    trial = flat + step
                    trial_mse = _evaluate(_mats_of(trial, shapes), xa, t, s.chunk, spare, above=mse)
                    if trial_mse < mse:
                        flat, mse, improved = trial, trial_mse, True
                        cache, spare = spare, cache  # the trial's activations are the new ones
                        # Never down to 0 (10^-324 after ~320 more successes than failures),
                        # from where mu_inc could not raise it again.
                        mu = max(mu * s.mu_dec, _MU_FLOOR)
                        break
                mu *= s.mu_inc
            if not improved:
                stop = "mu_max"
                break
            entry = {"epoch": float(epoch), "mse": mse, "mu": mu, "seconds": time.perf_counter() - start}
            if have_val:
                val = _evaluate(_mats_of(flat, shapes), xva, t_val, s.chunk, None)  # type: ignore[arg-type]
                entry["val_mse"] = val
                if val < best_val:
                    best_val, best, best_epoch, fails = val, flat, epoch, 0
                else:
                    fails += 1
            else:
                best, best_epoch = flat, epoch
            history.append(entry)
            if callback is not None:
                callback(entry)
            if have_val and fails >= s.max_fail:
                stop = "max_fail"
                break
    except KeyboardInterrupt:
        stop = "interrupted"  # Ctrl-C keeps the best weights so far
    return LMResult(weights=_unflatten(w, best), stop_reason=stop, best_epoch=best_epoch, history=history)
