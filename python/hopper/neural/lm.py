"""Levenberg-Marquardt for tanh MLPs with MATLAB `trainlm` semantics, J^T J accumulated in float64 chunks."""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np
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
    return sum(w.numel() + b.numel() for w, b in weights)


def forward(weights: list[tuple[Tensor, Tensor]], x: Tensor) -> Tensor:
    """The net's normalised output for normalised inputs `x` (tanh hidden layers, linear out)."""
    a = x
    for w, b in weights[:-1]:
        a = torch.tanh(torch.addmm(b, a, w.T))
    w, b = weights[-1]
    return torch.addmm(b, a, w.T)[:, 0]


def jacobian(
    weights: list[tuple[Tensor, Tensor]], x: Tensor, out: Tensor | None = None
) -> tuple[Tensor, Tensor]:
    """The output and its Jacobian with respect to every weight (rows: samples; columns: each
    layer's weight row-major, then its bias), by one batched backward pass written straight
    into `out` (shape ``(n, parameters)``) when given."""
    acts = [x]
    for w, b in weights[:-1]:
        acts.append(torch.tanh(torch.addmm(b, acts[-1], w.T)))
    w_out, b_out = weights[-1]
    y = torch.addmm(b_out, acts[-1], w_out.T)[:, 0]
    n = x.shape[0]
    j = torch.empty(n, sizes_of(weights), dtype=x.dtype) if out is None else out[:n]
    col = j.shape[1]
    delta = torch.ones(n, 1, dtype=x.dtype)
    for layer in range(len(weights) - 1, -1, -1):
        a_in = acts[layer]
        n_out, n_in = weights[layer][0].shape
        col -= n_out
        j[:, col : col + n_out] = delta  # bias
        col -= n_out * n_in
        torch.mul(
            delta[:, :, None], a_in[:, None, :], out=j[:, col : col + n_out * n_in].view(n, n_out, n_in)
        )
        if layer > 0:
            delta = (delta @ weights[layer][0]).mul_(1.0 - acts[layer] ** 2)
    return y, j


def _syrk() -> Callable[..., Any] | None:
    """BLAS `dsyrk` (half the flops of a general product for the symmetric ``J^T J``), if scipy
    is there."""
    try:
        from scipy.linalg.blas import dsyrk
    except ImportError:  # pragma: no cover - scipy is in the train extra
        return None
    return dsyrk  # type: ignore[no-any-return]


def _normal_equations(
    weights: list[tuple[Tensor, Tensor]], x: Tensor, t: Tensor, chunk: int
) -> tuple[Tensor, Tensor, float]:
    p = sizes_of(weights)
    syrk = _syrk()
    jtj = torch.zeros(p, p, dtype=torch.float64)
    upper = np.zeros((p, p), dtype=np.float64, order="F")
    jte = torch.zeros(p, dtype=torch.float64)
    sse = 0.0
    buffer = torch.empty(min(chunk, x.shape[0]), p, dtype=torch.float64)
    for start in range(0, x.shape[0], chunk):
        y, j = jacobian(weights, x[start : start + chunk], buffer)
        e = y - t[start : start + chunk]
        if syrk is not None:
            # j is C-ordered (n x p), so j.T is an F-ordered (p x n) view: no copy.
            upper = syrk(1.0, j.numpy().T, beta=1.0, c=upper, trans=0, lower=0, overwrite_c=1)
        else:
            jtj.addmm_(j.T, j)
        jte.addmv_(j.T, e)
        sse += float(e @ e)
    if syrk is not None:
        full = np.triu(upper) + np.triu(upper, 1).T
        jtj = torch.from_numpy(np.ascontiguousarray(full))
    return jtj, jte, sse


def _mse(weights: list[tuple[Tensor, Tensor]], x: Tensor, t: Tensor, chunk: int) -> float:
    if x.shape[0] == 0:
        return math.nan
    sse = 0.0
    for start in range(0, x.shape[0], 4 * chunk):
        e = forward(weights, x[start : start + 4 * chunk]) - t[start : start + 4 * chunk]
        sse += float(e @ e)
    return sse / x.shape[0]


def _unflatten(weights: list[tuple[Tensor, Tensor]], flat: Tensor) -> list[tuple[Tensor, Tensor]]:
    out, i = [], 0
    for w, b in weights:
        nw, nb = w.numel(), b.numel()
        out.append((flat[i : i + nw].reshape(w.shape), flat[i + nw : i + nw + nb].reshape(b.shape)))
        i += nw + nb
    return out


def _flatten(weights: list[tuple[Tensor, Tensor]]) -> Tensor:
    return torch.cat([torch.cat([w.reshape(-1), b.reshape(-1)]) for w, b in weights])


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
    mu = s.mu
    mse = _mse(w, x, t, s.chunk)
    have_val = x_val is not None and t_val is not None and x_val.shape[0] > 0
    best_val = _mse(w, x_val, t_val, s.chunk) if have_val else math.inf  # type: ignore[arg-type]
    best, best_epoch, fails = w, 0, 0
    history: list[dict[str, float]] = []
    stop = "epochs"
    eye = torch.eye(sizes_of(w), dtype=torch.float64)
    start = time.perf_counter()
    try:
        for epoch in range(1, s.epochs + 1):
            if mse <= s.goal:
                stop = "goal"
                break
            jtj, jte, sse = _normal_equations(w, x, t, s.chunk)
            gradient = 2.0 * float(torch.linalg.vector_norm(jte)) / x.shape[0]
            if gradient < s.min_grad:
                stop = "min_grad"
                break
            flat = _flatten(w)
            improved = False
            while mu <= s.mu_max:
                step = torch.linalg.solve(jtj + mu * eye, -jte)
                trial = _unflatten(w, flat + step)
                trial_mse = _mse(trial, x, t, s.chunk)
                if trial_mse < mse:
                    w, mse, improved = trial, trial_mse, True
                    mu *= s.mu_dec
                    break
                mu *= s.mu_inc
            if not improved:
                stop = "mu_max"
                break
            entry = {"epoch": float(epoch), "mse": mse, "mu": mu, "seconds": time.perf_counter() - start}
            if have_val:
                val = _mse(w, x_val, t_val, s.chunk)  # type: ignore[arg-type]
                entry["val_mse"] = val
                if val < best_val:
                    best_val, best, best_epoch, fails = val, w, epoch, 0
                else:
                    fails += 1
            else:
                best, best_epoch = w, epoch
            history.append(entry)
            if callback is not None:
                callback(entry)
            if have_val and fails >= s.max_fail:
                stop = "max_fail"
                break
    except KeyboardInterrupt:
        stop = "interrupted"  # Ctrl-C keeps the best weights so far
    return LMResult(weights=best, stop_reason=stop, best_epoch=best_epoch, history=history)
