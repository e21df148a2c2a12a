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
        checks = [
            ("epochs", self.epochs >= 1, ">= 1"),
            ("mu", math.isfinite(self.mu) and self.mu > 0, "> 0 and finite (mu_inc could never raise 0)"),
            ("mu_dec", 0 < self.mu_dec < 1, "in (0, 1)"),
            ("mu_inc", math.isfinite(self.mu_inc) and self.mu_inc > 1, "> 1 and finite"),
            ("mu_max", math.isfinite(self.mu_max) and self.mu_max > self.mu, "finite and above mu"),
            ("max_fail", self.max_fail >= 1, ">= 1"),
            ("min_grad", self.min_grad >= 0, ">= 0"),
            ("goal", self.goal >= 0, ">= 0"),
            ("chunk", self.chunk >= 1, ">= 1"),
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
    weights so far (``stop_reason == "interrupted"``)."""
    s = settings
    if x.shape[0] == 0 or x.shape[0] != t.shape[0]:
        raise ParameterError(
            f"x, t: need as many targets as samples, at least one; got {x.shape[0]} and {t.shape[0]}", "x"
        )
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
