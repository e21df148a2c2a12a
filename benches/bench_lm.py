"""Levenberg-Marquardt for the 3-15-1 inverse model: hopper's chunked float64 LM in torch against
scipy.optimize.least_squares(method="lm") (MINPACK) on the same data, net and start, to the same error.

    python benches/bench_lm.py                 # 1,000,000 samples for the epoch time, 200,000 for the race
    python benches/bench_lm.py --race-samples 1000000 --epochs 20

The data are hops of the `default` robot with random duty cycles (the `hopper dataset` recipe).
"""

from __future__ import annotations

import argparse
import tempfile
import time

import numpy as np
import torch
from scipy.optimize import least_squares

from hopper import neural
from hopper.neural import lm


def data(samples: int) -> tuple[torch.Tensor, torch.Tensor]:
    hops = 20
    runs = -(-samples // (hops - 1))
    with tempfile.TemporaryDirectory() as tmp:
        spec = neural.dataset_spec(runs, hops=hops, control_variable="duty", seed=7, chunk_runs=5000)
        neural.make_dataset(f"{tmp}/d", spec, quiet=True)
        d = neural.training_arrays(f"{tmp}/d")
    x = (d.x - d.x.mean(0)) / d.x.std(0)
    y = (d.y - d.y.mean()) / d.y.std()
    return torch.from_numpy(x[:samples].copy()), torch.from_numpy(y[:samples].copy())


def start() -> list[tuple[torch.Tensor, torch.Tensor]]:
    g = np.random.default_rng(0)
    b = np.sqrt(6 / 18)
    return [
        (torch.tensor(g.uniform(-b, b, (15, 3))), torch.zeros(15, dtype=torch.float64)),
        (torch.tensor(g.uniform(-b, b, (1, 15))), torch.zeros(1, dtype=torch.float64)),
    ]


def epoch_time(x: torch.Tensor, t: torch.Tensor, epochs: int) -> tuple[float, float]:
    r = lm.levenberg_marquardt(start(), x, t, settings=lm.LMSettings(epochs=epochs))
    seconds = [h["seconds"] for h in r.history]
    per_epoch = float(np.median(np.diff([0.0, *seconds])))
    return per_epoch, r.history[-1]["mse"]


class _OutOfTime(Exception):
    pass


def race(x: torch.Tensor, t: torch.Tensor, epochs: int, limit_s: float) -> None:
    t0 = time.perf_counter()
    ours = lm.levenberg_marquardt(start(), x, t, settings=lm.LMSettings(epochs=epochs))
    ours_s = time.perf_counter() - t0
    target = ours.history[-1]["mse"]
    w0 = start()
    flat0 = lm._flatten(w0).numpy()
    evals = {"n": 0, "best": np.inf, "reached_s": np.nan}
    t0 = time.perf_counter()

    def residual(p: np.ndarray) -> np.ndarray:
        if time.perf_counter() - t0 > limit_s or np.isfinite(evals["reached_s"]):
            raise _OutOfTime
        w = lm._unflatten(w0, torch.from_numpy(p))
        e = (lm.forward(w, x) - t).numpy()
        mse = float(e @ e) / e.size
        evals["n"] += 1
        if mse <= target and np.isnan(evals["reached_s"]):
            evals["reached_s"] = time.perf_counter() - t0
        evals["best"] = min(evals["best"], mse)
        return e

    def jac(p: np.ndarray) -> np.ndarray:
        _, j = lm.jacobian(lm._unflatten(w0, torch.from_numpy(p)), x)
        return j.numpy()

    budget = 30 * epochs
    try:
        least_squares(
            residual, flat0, jac=jac, method="lm", max_nfev=budget, xtol=1e-15, ftol=1e-15, gtol=1e-15
        )
    except _OutOfTime:
        pass
    scipy_s = time.perf_counter() - t0
    reached = evals["reached_s"]
    print(f"race on {x.shape[0]:,} samples from the same start to MSE {target:.4g} (normalised):")
    print(f"  hopper LM   {epochs} epochs {ours_s:8.2f} s")
    if np.isfinite(reached):
        print(f"  scipy lm    reached it after {reached:8.2f} s ({evals['n']} residual evaluations)")
        print(f"  ratio       {reached / ours_s:.1f}x")
    else:
        print(
            f"  scipy lm    did not reach it in {scipy_s:.2f} s "
            f"({evals['n']} evaluations, best {evals['best']:.4g})"
        )
        print(f"  ratio       > {scipy_s / ours_s:.1f}x")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--samples", type=int, default=1_000_000, help="samples for the epoch time")
    ap.add_argument("--race-samples", type=int, default=200_000, help="samples for the race against scipy")
    ap.add_argument("--epochs", type=int, default=20)
    ap.add_argument("--scipy-limit-s", type=float, default=300.0, help="stop scipy after this long")
    args = ap.parse_args()
    print(f"torch {torch.__version__}, {torch.get_num_threads()} threads")
    x, t = data(max(args.samples, args.race_samples))
    per_epoch, mse = epoch_time(x[: args.samples], t[: args.samples], 8)
    print(f"LM epoch, 3-15-1 net, {args.samples:,} samples: {per_epoch:.3f} s (median of 8; MSE {mse:.4g})")
    race(x[: args.race_samples], t[: args.race_samples], args.epochs, args.scipy_limit_s)


if __name__ == "__main__":
    main()
