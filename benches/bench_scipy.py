"""Hops per second of hopper (Rust, one thread) beside scipy's solve_ivp on the same model.

The scipy side is the independent reference implementation in tests/reference_model.py
(the same equations and hybrid hop cycle, integrated mode by mode with solve_ivp events).
All solvers run at the same rtol (atol = rtol * [1e-2, 10, 1e-2, 10, 1e4]); each one's
apex-height error is measured against a tight-tolerance scipy LSODA run made here.

    python benches/bench_scipy.py                 # defaults: 200 hopper hops, 8 scipy hops
    python benches/bench_scipy.py --hops 500 --scipy-hops 8 --rtol 1e-8
    python benches/bench_scipy.py --work-precision 1e-4,1e-5,1e-6,1e-7,1e-8 --plot wp.png

`--work-precision` runs every solver at each listed rtol and prints hops/s against apex error,
then each scipy run's ratio at equal accuracy: hopper's rate at the same error, interpolated on
its own curve (log-log), divided by that run's rate.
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
    ap.add_argument(
        "--work-precision",
        metavar="RTOLS",
        help="comma-separated rtols: rate against error for every solver, and ratios at equal error",
    )
    ap.add_argument("--plot", type=Path, help="with --work-precision: save the diagram as this PNG")
    args = ap.parse_args(argv)
    if args.plot is not None and not args.work_precision:
        ap.error("--plot needs --work-precision")
    if args.work_precision:
        return work_precision(args)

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


def work_precision(args: argparse.Namespace) -> int:
    """Every solver at every rtol: hops/s beside apex error, and scipy's runs against hopper's
    rate at the same error."""
    import hopper

    rtols = sorted({float(v) for v in args.work_precision.split(",") if v.strip()}, reverse=True)
    if not rtols or not all(0 < r < 1 for r in rtols):
        raise SystemExit("--work-precision: rtols must be numbers in (0, 1)")
    params = hopper.Params.default()
    pdict = params.to_dict()
    n_err = args.scipy_hops
    tight = simulate_reference(pdict, n_err, args.control, args.ref_rtol, method="LSODA")
    methods = [m.strip() for m in args.methods.split(",") if m.strip()]
    curves: dict[str, list[tuple[float, float, float]]] = {}  # solver -> [(rtol, rate, foot error)]
    # hopper also runs a decade looser than the loosest rtol: at equal rtol its error is smaller
    # than scipy's, and its curve must reach scipy's loosest errors to compare at equal error.
    hopper_rtols = sorted({*rtols, min(0.1, 10 * rtols[0])}, reverse=True)
    for rtol in hopper_rtols:
        for method in ("auto", "rodas5p"):

            def run_hopper(rtol=rtol, method=method):
                return hopper.simulate(
                    params,
                    hops=args.hops,
                    control=args.control,
                    rtol=rtol,
                    method=method,
                    initial_foot_height_m=FOOT,
                )

            run_hopper()  # warm up
            secs, res = best_of(run_hopper, args.repeats, budget_s=10.0)
            rate = len(res.hops["apex_time_s"]) / secs
            error = apex_errors(res.hops, tight, n_err)[0]
            curves.setdefault(f"hopper {method}", []).append((rtol, rate, error))
    for rtol in rtols:
        for method in methods:

            def run_scipy(rtol=rtol, method=method):
                return simulate_reference(pdict, args.scipy_hops, args.control, rtol, method=method)

            secs, res = best_of(run_scipy, max(1, args.repeats // 2), budget_s=30.0)
            rate = len(res["apex_time_s"]) / secs
            curves.setdefault(f"scipy {method}", []).append((rtol, rate, apex_errors(res, tight, n_err)[0]))

    print(
        f"hopper {hopper.__version__}, default preset, stroke timing, control {args.control} m, foot starts "
        f"at {FOOT} m, stepping loop {hopper._core.stepping_loop}; foot apex errors over the first {n_err} "
        f"hops against scipy LSODA at rtol {args.ref_rtol:g}"
    )
    header = f"{'solver':<16} {'rtol':>7} {'hops/s':>10} {'apex err [m]':>12} {'hopper x at equal error':>24}"
    print(header)
    print("-" * len(header))
    # hopper's best rate at a given error: the faster of its methods, interpolated in log-log.
    hopper_points = sorted(
        (err, rate)
        for name, pts in curves.items()
        if name.startswith("hopper")
        for _, rate, err in pts
        if err > 0
    )
    for name, pts in curves.items():
        for rtol, rate, err in pts:
            ratio = "-"
            if name.startswith("scipy"):
                at = equal_error_rate(hopper_points, err)
                ratio = f"{at / rate:,.0f}" if at is not None else "outside hopper's range"
            print(f"{name:<16} {rtol:>7.0e} {rate:>10,.1f} {err:>12.2e} {ratio:>24}")
    print(
        "hopper x at equal error: hopper's hops/s at that run's apex error (the faster hopper method, "
        "interpolated log-log between its rtols) over that run's hops/s."
    )
    if args.plot is not None:
        plot_work_precision(curves, args.plot)
        print(f"diagram saved to {args.plot}")
    return 0


def equal_error_rate(points: list[tuple[float, float]], error: float) -> float | None:
    """The best rate among `points` (error, rate) reaching `error`, interpolated in log-log on
    the upper envelope; None when `error` is outside the points' errors."""
    if not points or not (points[0][0] <= error <= points[-1][0]):
        return None
    # Upper envelope: for each error, the fastest rate reaching an error at most that large.
    env: list[tuple[float, float]] = []
    for err, rate in points:
        if env and err == env[-1][0]:
            env[-1] = (err, max(rate, env[-1][1]))
        elif not env or rate > env[-1][1]:
            env.append((err, rate))
    errs = np.log10([e for e, _ in env])
    rates = np.log10([r for _, r in env])
    return float(10 ** np.interp(np.log10(error), errs, rates))


def plot_work_precision(curves: dict[str, list[tuple[float, float, float]]], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6.4, 4.6))
    for name, pts in curves.items():
        errs = [max(e, 1e-16) for _, _, e in pts]
        rates = [r for _, r, _ in pts]
        ax.loglog(errs, rates, "o-" if name.startswith("hopper") else "s--", label=name)
        for (rtol, rate, _), err in zip(pts, errs, strict=True):
            ax.annotate(f"{rtol:.0e}", (err, rate), textcoords="offset points", xytext=(4, 4), fontsize=7)
    ax.set_xlabel("max apex foot height error [m]")
    ax.set_ylabel("hops per second (one thread)")
    ax.set_title("Work-precision: default robot, labels are rtol")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


if __name__ == "__main__":
    raise SystemExit(main())
