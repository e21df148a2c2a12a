"""Hops per second of hopper (Rust, one thread) beside scipy's solve_ivp on the same model.

The scipy side is the independent reference implementation in tests/reference_model.py
(the same equations and hybrid hop cycle, integrated mode by mode with solve_ivp events).
All solvers run at the same rtol (atol = rtol * [1e-2, 10, 1e-2, 10, 1e4]); each one's
apex-height error is measured against a tight-tolerance scipy LSODA run made here.

    python benches/bench_scipy.py                 # defaults: 200 hopper hops, 8 scipy hops
    python benches/bench_scipy.py --hops 500 --scipy-hops 8 --rtol 1e-8
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))

from reference_model import simulate_reference  # noqa: E402

FOOT = 0.05


def best_of(fn, repeats: int, budget_s: float):
    """Runs fn until `repeats` runs or `budget_s` seconds; returns (best seconds, last result)."""
    best = float("inf")
    result = None
    start = time.perf_counter()
    for _ in range(repeats):
        t0 = time.perf_counter()
        result = fn()
        best = min(best, time.perf_counter() - t0)
        if time.perf_counter() - start > budget_s:
            break
    return best, result


def apex_errors(hops: dict, reference: dict, n: int) -> tuple[float, float]:
    m = min(n, len(hops["apex_foot_height_m"]), len(reference["apex_foot_height_m"]))
    if m == 0:
        return float("nan"), float("nan")
    foot = np.max(np.abs(hops["apex_foot_height_m"][:m] - reference["apex_foot_height_m"][:m]))
    body = np.max(np.abs(hops["apex_body_height_m"][:m] - reference["apex_body_height_m"][:m]))
    return float(foot), float(body)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--hops", type=int, default=200, help="hops per hopper run (default 200)")
    ap.add_argument("--scipy-hops", type=int, default=8, help="hops per scipy run (default 8)")
    ap.add_argument("--rtol", type=float, default=1e-6, help="relative tolerance of every solver (1e-6)")
    ap.add_argument("--ref-rtol", type=float, default=1e-11, help="rtol of the tight LSODA reference (1e-11)")
    ap.add_argument("--control", type=float, default=0.14, help="commanded stroke, m (default 0.14)")
    ap.add_argument("--methods", default="LSODA,Radau", help="scipy methods, comma separated (LSODA,Radau)")
    ap.add_argument("--repeats", type=int, default=5, help="timing repeats; the best is kept (5)")
    args = ap.parse_args(argv)

    import hopper

    params = hopper.Params.default()
    pdict = params.to_dict()
    n_err = args.scipy_hops

    t0 = time.perf_counter()
    tight = simulate_reference(pdict, n_err, args.control, args.ref_rtol, method="LSODA")
    tight_s = time.perf_counter() - t0

    def run_hopper():
        return hopper.simulate(
            params, hops=args.hops, control=args.control, rtol=args.rtol, initial_foot_height_m=FOOT
        )

    run_hopper()  # warm up
    h_time, h_res = best_of(run_hopper, args.repeats, budget_s=20.0)
    h_hops = len(h_res.hops["apex_time_s"])
    rows = [("hopper (Rust, auto)", h_hops, h_time, *apex_errors(h_res.hops, tight, n_err), None)]

    for method in [m.strip() for m in args.methods.split(",") if m.strip()]:

        def run_scipy(method=method):
            return simulate_reference(pdict, args.scipy_hops, args.control, args.rtol, method=method)

        s_time, s_res = best_of(run_scipy, max(1, args.repeats // 2), budget_s=30.0)
        n = len(s_res["apex_time_s"])
        evals = float(s_res["rhs_evaluations"]) / max(n, 1)
        rows.append((f"scipy solve_ivp {method}", n, s_time, *apex_errors(s_res, tight, n_err), evals))

    h_rate = h_hops / h_time
    print(
        f"hopper {hopper.__version__}, default preset, stroke timing, control {args.control} m, "
        f"rtol {args.rtol:g}, foot starts at {FOOT} m, stepping loop {hopper._core.stepping_loop}"
    )
    print(
        f"apex errors against scipy LSODA at rtol {args.ref_rtol:g} over the first {n_err} hops "
        f"(computed in {tight_s:.1f} s)"
    )
    header = (
        f"{'solver':<24} {'hops':>5} {'time [s]':>9} {'hops/s':>10} {'hopper x':>9} "
        f"{'foot err [m]':>12} {'body err [m]':>12} {'rhs/hop':>8}"
    )
    print(header)
    print("-" * len(header))
    for name, n, secs, foot_err, body_err, evals in rows:
        rate = n / secs
        ratio = h_rate / rate
        evals_s = f"{evals:8.0f}" if evals is not None else f"{'-':>8}"
        print(
            f"{name:<24} {n:>5} {secs:>9.4f} {rate:>10.1f} {ratio:>9.1f} "
            f"{foot_err:>12.2e} {body_err:>12.2e} {evals_s}"
        )
    print("hopper x: how many times more hops per second hopper runs than that solver.")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
