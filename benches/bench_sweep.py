"""Sweep throughput: hops/s on 1 and 2 threads (with the speed-up), and a sweep into Parquet with
its wall time and peak memory.

    python benches/bench_sweep.py                  # 1,000,000 hops into Parquet
    python benches/bench_sweep.py --hops 200000    # a shorter run
"""

from __future__ import annotations

import argparse
import resource
import shutil
import sys
import tempfile
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np

import hopper
from hopper import analysis, sweep

ROBOTS_CHECKED = 40
"""Robots of the batch whose apexes are compared with a run at rtol 1e-10 (the accuracy that
goes with the speed)."""


def _batch(robots: list, hops: int, threads: int, **options: float) -> list:
    return hopper.simulate_many(
        robots, hops=hops, control=0.13, initial_foot_height_m=0.05, threads=threads, **options
    )


def batch_rate(threads: int, runs: int, hops: int, repeats: int = 3) -> tuple[float, float, float]:
    """hops/s of a batch of robots +-10 % at the default tolerance, the fastest and the median of
    `repeats` timings after a warm-up batch (the first call of a process builds the thread pool
    and touches fresh memory), and the largest apex error (m) over the first ROBOTS_CHECKED
    robots against the same robots at rtol 1e-10."""
    robots = analysis.perturbed(hopper.Params.default(), runs, seed=1)
    _batch(robots[: max(runs // 10, 1)], hops, threads)
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        results = _batch(robots, hops, threads)
        times.append(time.perf_counter() - start)
    done = sum(r.hops["hop"].size for r in results)
    tight = _batch(robots[:ROBOTS_CHECKED], hops, threads, rtol=1e-10)
    error = max(
        float(np.max(np.abs(r.hops["apex_foot_height_m"] - t.hops["apex_foot_height_m"])))
        for r, t in zip(results, tight, strict=False)
    )
    return done / min(times), done / float(np.median(times)), error


def _scipy_run(args: tuple[dict, float]) -> list[float]:
    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
    from reference_model import simulate_reference

    params, control = args
    res = simulate_reference(params, 4, control, 1e-6, initial_foot_height_m=0.05)
    return [float(h) for h in res["apex_foot_height_m"]]


def scipy_pool_rate(runs: int) -> tuple[float, float]:
    """hops/s of scipy solve_ivp (LSODA, the reference model of tests/) on a pool of 2 processes,
    and its largest apex error (m) against hopper at rtol 1e-10 on the same robots."""
    robots = analysis.perturbed(hopper.Params.default(), runs, seed=1)
    jobs = [(p.to_dict(), 0.13) for p in robots]
    start = time.perf_counter()
    with ProcessPoolExecutor(2) as pool:
        apexes = list(pool.map(_scipy_run, jobs))
    rate = sum(len(a) for a in apexes) / (time.perf_counter() - start)
    tight = _batch(robots, 4, 0, rtol=1e-10)
    error = max(
        float(np.max(np.abs(np.array(a) - t.hops["apex_foot_height_m"][: len(a)])))
        for a, t in zip(apexes, tight, strict=True)
    )
    return rate, error


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--hops", type=int, default=1_000_000, help="hops in the Parquet sweep")
    ap.add_argument("--batch-runs", type=int, default=400, help="robots in the hops/s batch (400 x 25 hops)")
    args = ap.parse_args()
    r1, m1, e1 = batch_rate(1, args.batch_runs, 25)
    r2, m2, e2 = batch_rate(2, args.batch_runs, 25)
    print(
        f"batch, default tolerance (fastest of 3 after a warm-up): 1 thread {r1:,.0f} hops/s, "
        f"2 threads {r2:,.0f} hops/s, speed-up {r2 / r1:.2f}; medians {m1:,.0f} and {m2:,.0f} hops/s; "
        f"max apex error vs rtol 1e-10 {max(e1, e2):.1e} m"
    )
    scipy, scipy_error = scipy_pool_rate(8)
    print(
        f"scipy LSODA on a pool of 2 processes: {scipy:,.1f} hops/s, max apex error {scipy_error:.1e} m; "
        f"hopper on 2 threads is {r2 / scipy:,.0f}x faster"
    )
    hops_per_run = 50
    runs = args.hops // hops_per_run
    spec = {
        "base": "default",
        "hops": hops_per_run,
        "seed": 7,
        "controls": [0.12, 0.125, 0.13, 0.135, 0.14],
        "samples": max(runs // 5, 1),
        "chunk_runs": 500,
        "random": {"body_mass_kg": {"dist": "relative", "width": 0.1}},
    }
    out = Path(tempfile.mkdtemp()) / "sweep"
    start = time.perf_counter()
    report = sweep.run_sweep(spec, out, quiet=True)
    seconds = time.perf_counter() - start
    size = sum(p.stat().st_size for p in out.glob("part-*.parquet"))
    peak_mb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    print(
        f"sweep into Parquet: {report.hops_written:,} hops in {seconds:.1f} s "
        f"({report.hops_written / seconds:,.0f} hops/s, 2 threads), {size / 1e6:.1f} MB on disk, "
        f"peak memory {peak_mb:.0f} MB"
    )
    shutil.rmtree(out.parent)


if __name__ == "__main__":
    main()
