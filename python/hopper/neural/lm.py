"""Levenberg-Marquardt for tanh MLPs with MATLAB `trainlm` semantics, J^T J accumulated in float64 chunks."""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import torch

Tensor = torch.Tensor


@dataclass(frozen=True)
class LMSettings:
    """`trainlm`'s parameters: ``mu`` start, ``mu_dec`` on a successful step, ``mu_inc`` on a
    failed one, stop when ``mu > mu_max``, after ``max_fail`` epochs in a row without a better
    validation error, after ``epochs`` epochs, when the gradient norm falls below ``min_grad``,
    or when the training MSE reaches ``goal``. ``chunk`` rows of the Jacobian are formed at a
    time, so memory stays at ``chunk x parameters`` whatever the number of samples."""

    epochs: int = 1750
    mu: float = 1e-3
    mu_dec: float = 0.1
    mu_inc: float = 10.0
    mu_max: float = 1e10
    max_fail: int = 6
    min_grad: float = 1e-7
    goal: float = 0.0
    chunk: int = 16384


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


def _with_ones(a: Tensor) -> Tensor:
    return torch.cat([a, torch.ones(a.shape[0], 1, dtype=a.dtype)], dim=1)


def _hidden(mats: list[Tensor], xa: Tensor) -> list[Tensor]:
    """The hidden activations, each with a column of ones (the next layer's bias input)."""
    acts = [xa]
    for m in mats[:-1]:
        acts.append(_with_ones(torch.tanh(acts[-1] @ m.T)))
    return acts[1:]


def _jacobian_aug(mats: list[Tensor], xa: Tensor, hidden: list[Tensor], j: Tensor) -> Tensor:
    """Writes the Jacobian into `j` from the augmented inputs `xa` and the hidden activations;
    returns the output. One outer product per layer: the columns of layer ``l`` are
    ``delta_l (x) [a_{l-1}, 1]``, row-major over ``[W | b]``."""
    inputs = [xa, *hidden]
    n = xa.shape[0]
    y = inputs[-1] @ mats[-1][0]
    col = j.shape[1]
    delta: Tensor | None = None  # None: the output layer, delta = 1
    for layer in range(len(mats) - 1, -1, -1):
        a_in = inputs[layer]
        n_out, n_in = mats[layer].shape
        col -= n_out * n_in
        block = j[:, col : col + n_out * n_in]
        if delta is None:
            block.copy_(a_in)
        else:
            torch.mul(delta[:, :, None], a_in[:, None, :], out=block.view(n, n_out, n_in))
        if layer > 0:
            a = a_in[:, :-1]
            back = mats[layer][:, :-1]
            delta = (back.expand(n, -1) if delta is None else delta @ back) * (1.0 - a * a)
    return y


def jacobian(
    weights: list[tuple[Tensor, Tensor]], x: Tensor, out: Tensor | None = None
) -> tuple[Tensor, Tensor]:
    """The output and its Jacobian with respect to every weight (rows: samples; columns: each
    layer's ``[W | b]`` row-major, the order of `_flatten`), by one batched backward pass
    written straight into `out` (shape ``(n, parameters)``) when given."""
    mats = _augmented(weights)
    xa = _with_ones(x)
    j = torch.empty(x.shape[0], sizes_of(weights), dtype=x.dtype) if out is None else out[: x.shape[0]]
    y = _jacobian_aug(mats, xa, _hidden(mats, xa), j)
    return y, j


#: The hidden activations of every sample, one ``(n, width + 1)`` tensor per hidden layer (the
#: last column ones): kept from the accepted trial for the next epoch's Jacobian.
Cache = list[Tensor]


def _new_cache(n: int, shapes: list[tuple[int, int]]) -> Cache:
    out = []
    for n_out, _ in shapes[:-1]:
        a = torch.empty(n, n_out + 1, dtype=torch.float64)
        a[:, -1] = 1.0
        out.append(a)
    return out


def _hidden_into(mats: list[Tensor], xc: Tensor, outs: list[Tensor]) -> list[Tensor]:
    a = xc
    for m, o in zip(mats[:-1], outs, strict=True):
        torch.tanh(a @ m.T, out=o[:, :-1])
        a = o
    return outs


def _normal_equations(
    mats: list[Tensor], xa: Tensor, t: Tensor, chunk: int, cache: Cache | None
) -> tuple[Tensor, Tensor]:
    """``J^T J`` and ``J^T e`` summed over chunks in float64 (hidden activations from `cache`
    when the last accepted trial kept them)."""
    p = sum(m.numel() for m in mats)
    jtj = torch.zeros(p, p, dtype=torch.float64)
    jte = torch.zeros(p, dtype=torch.float64)
    buffer = torch.empty(min(chunk, xa.shape[0]), p, dtype=torch.float64)
    for start in range(0, xa.shape[0], chunk):
        xc = xa[start : start + chunk]
        if cache is not None:
            hidden = [a[start : start + chunk] for a in cache]
        else:
            hidden = _hidden(mats, xc)
        j = buffer[: xc.shape[0]]
        y = _jacobian_aug(mats, xc, hidden, j)
        jtj.addmm_(j.T, j)
        jte.addmv_(j.T, y - t[start : start + chunk])
    return jtj, jte


def _evaluate(
    mats: list[Tensor], xa: Tensor, t: Tensor, chunk: int, into: Cache | None, above: float = math.inf
) -> float:
    """The MSE; with `into`, the hidden activations are written there (for the next epoch).
    Stops with ``inf`` as soon as the partial sum shows the MSE cannot be below `above` (the
    sum of squares only grows, so the answer to ``mse < above`` is the same)."""
    if xa.shape[0] == 0:
        return math.nan
    limit = above * xa.shape[0]
    sse = 0.0
    for start in range(0, xa.shape[0], chunk):
        xc = xa[start : start + chunk]
        if into is not None:
            hidden = _hidden_into(mats, xc, [a[start : start + chunk] for a in into])
        else:
            hidden = _hidden(mats, xc)
        last = hidden[-1] if hidden else xc
        e = last @ mats[-1][0] - t[start : start + chunk]
        sse += float(e @ e)
        if sse >= limit:
            return math.inf
    return sse / xa.shape[0]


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
    weights so far (``stop_reason == "interrupted"``)."""
    s = settings
    w = [(a.detach().to(torch.float64).clone(), b.detach().to(torch.float64).clone()) for a, b in weights]
    shapes = [(m.shape[0], m.shape[1]) for m in _augmented(w)]
    flat = _flatten(w)
    xa = _with_ones(x.to(torch.float64))
    have_val = x_val is not None and t_val is not None and x_val.shape[0] > 0
    xva = _with_ones(x_val.to(torch.float64)) if have_val else None  # type: ignore[union-attr]
    # Keeping the accepted trial's activations saves the next epoch's forward pass.
    keep = 2 * x.shape[0] * sum(n + 1 for n, _ in shapes[:-1]) * 8 < 1 << 30
    cache = _new_cache(x.shape[0], shapes) if keep else None
    spare = _new_cache(x.shape[0], shapes) if keep else None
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
                trial = flat + torch.linalg.solve(jtj + mu * eye, -jte)
                # A trial that fails is stopped as soon as its partial error exceeds the current one.
                trial_mse = _evaluate(_mats_of(trial, shapes), xa, t, s.chunk, spare, above=mse)
                if trial_mse < mse:
                    flat, mse, improved = trial, trial_mse, True
                    cache, spare = spare, cache  # the trial's activations are the new ones
                    mu *= s.mu_dec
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
