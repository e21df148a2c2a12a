"""Identification speed: a 4-parameter fit on a 20 s log of open-loop hops (500 Hz, default
sensor noise) from a plant 30 % off the start values; prints the wall time and the recovery
error of each parameter, on 1 thread and on all cores.

    python benches/bench_identify.py
    python benches/bench_identify.py --seeds 5      # recovery over several noise draws
    python benches/bench_identify.py --landscape    # the cost from start to truth, with and
                                                    # without the per-hop restarts
    python benches/bench_identify.py --recovery 20-25   # 6 free, drop / hops / both, per seed
"""

from __future__ import annotations

import argparse
import time

import numpy as np

import hopper
from hopper.identify import identify, record_log
from hopper.identify.fit import _Objective
from hopper.identify.replay import Replayer

FREE = ["dynamic_friction_n", "stop_damping_n_s_m", "ground_damping_n_s_m", "ground_stiffness_n_m"]


def landscape(start: hopper.Params, truth: hopper.Params, duration_s: float) -> None:
    """The least-squares cost (noise units) on the straight line from the start values to the
    truth, single shooting (no restarts) against per-hop multiple shooting."""
    log = record_log(truth, "hops", seed=0, duration_s=duration_s, controls=[0.13, 0.12, 0.14])
    scale = np.array([float(getattr(start, n)) for n in FREE])
    target = np.array([float(getattr(truth, n)) for n in FREE]) / scale
    costs = {}
    for restarts in (False, True):
        obj = _Objective([Replayer(log, start, restarts=restarts)], start, FREE, scale)
        points = [np.ones(len(FREE)) + lam * (target - 1.0) for lam in np.linspace(0, 1, 11)]
        costs[restarts] = [0.5 * float(np.sum(r**2)) for r in obj.evaluate(points)]
    print(f"cost along start -> truth, {duration_s:g} s of hops, free: {', '.join(FREE)}")
    print(f"{'fraction':>8} {'single shooting':>16} {'per-hop restarts':>17}")
    for k, lam in enumerate(np.linspace(0, 1, 11)):
        print(f"{lam:8.1f} {costs[False][k]:16.4g} {costs[True][k]:17.4g}")


SIX = ["static_friction_n", "dynamic_friction_n", "viscous_friction_n_s_m", *FREE[1:]]


def recovery(start: hopper.Params, seeds: range) -> None:
    """Six free parameters, friction, damping and stiffness 30 % off, from a drop test, open-loop
    hops and both; prints each error ((?): flagged) and counts flagged-identifiable misses > 5 %."""
    truth = start.replace(
        static_friction_n=5.2,
        dynamic_friction_n=3.9,
        viscous_friction_n_s_m=1.4,
        stop_damping_n_s_m=162.5,
        ground_damping_n_s_m=87.5,
        ground_stiffness_n_m=19500.0,
    )
    print("seed experiment seconds  " + "  ".join(f"{n[:16]:>16}" for n in SIX))
    misses = 0
    for seed in seeds:
        drop = record_log(truth, "drop", seed=seed, duration_s=5.0, height_m=0.3)
        hops = record_log(truth, "hops", seed=seed + 100, duration_s=20.0, controls=[0.13, 0.12, 0.14])
        for name, logs in (("drop", [drop]), ("hops", [hops]), ("both", [drop, hops])):
            result = identify(logs, SIX, start)
            errors = [v / float(getattr(truth, n)) - 1.0 for n, v in zip(SIX, result.values, strict=True)]
            misses += any(ok and abs(e) > 0.05 for e, ok in zip(errors, result.identifiable, strict=True))
            cells = [
                f"{100 * e:+7.2f}%{'' if ok else ' (?)':>4}"
                for e, ok in zip(errors, result.identifiable, strict=True)
            ]
            print(f"{seed:>4} {name:>10} {result.seconds:7.2f}  " + "  ".join(f"{c:>16}" for c in cells))
    print(f"fits with a parameter flagged identifiable but more than 5 % off: {misses}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, default=1, help="noise draws (one fit each)")
    parser.add_argument("--duration", type=float, default=20.0, help="log length (s)")
    parser.add_argument("--landscape", action="store_true", help="print the cost along start -> truth")
    parser.add_argument(
        "--recovery", metavar="A-B", help="seeds A..B: six free parameters, three experiments"
    )
    args = parser.parse_args()
    start = hopper.Params.default()
    truth = start.replace(
        static_friction_n=4.0 * 1.3,
        dynamic_friction_n=3.0 * 1.3,
        stop_damping_n_s_m=125.0 * 1.3,
        ground_damping_n_s_m=125.0 * 0.7,
        ground_stiffness_n_m=15000.0 * 1.3,
    )
    if args.landscape:
        landscape(start, truth, args.duration)
        return
    if args.recovery:
        first, _, last = args.recovery.partition("-")
        recovery(start, range(int(first), int(last or first) + 1))
        return
    print(f"{args.duration:g} s log of open-loop hops at 500 Hz; free: {', '.join(FREE)}")
    print(
        f"{'seed':>4} {'threads':>7} {'seconds':>8} {'replays':>8}  "
        + "  ".join(f"{n[:18]:>18}" for n in FREE)
    )
    for seed in range(args.seeds):
        log = record_log(truth, "hops", seed=seed, duration_s=args.duration, controls=[0.13, 0.12, 0.14])
        for threads in (1, 0):
            t0 = time.perf_counter()
            result = identify([log], FREE, start, threads=threads)
            seconds = time.perf_counter() - t0
            errors = [
                f"{100 * (v / float(getattr(truth, n)) - 1):+7.2f}%{'' if ok else ' (?)':>4}"
                for n, v, ok in zip(FREE, result.values, result.identifiable, strict=True)
            ]
            label = "all" if threads == 0 else str(threads)
            print(
                f"{seed:>4} {label:>7} {seconds:8.2f} {result.nfev:>8}  "
                + "  ".join(f"{e:>18}" for e in errors)
            )
    print("recovery error per parameter ((?): flagged not identifiable); target: under 60 s, within 5 %")


if __name__ == "__main__":
    main()
