"""The `hopper bench` subcommand: simulator speed beside its accuracy, on this machine."""

from __future__ import annotations

import argparse
import json
import os
import time
from typing import Any

import numpy as np

from . import _args


def measure(
    runs: int, hops: int, rtol: float, threads: int, method: str = "auto", repeats: int = 3
) -> dict[str, Any]:
    """Hops/s of `runs` robots of the `default` preset (stroke controls 0.12-0.145 m) at `rtol`
    with `method`, the fastest of `repeats` timings (other work on a shared machine only ever
    slows a run down), and the largest apex error against the same runs by Rodas5P at rtol
    1e-10."""
    from . import Params, simulate_many

    params = Params.default()
    controls = np.linspace(0.12, 0.145, runs)[:, None]
    robots = [params] * runs
    simulate_many(robots[:2], hops=2, control=controls[:2])  # warm-up
    seconds = float("inf")
    for _ in range(repeats):
        start = time.perf_counter()
        fast = simulate_many(robots, hops=hops, control=controls, rtol=rtol, threads=threads, method=method)
        seconds = min(seconds, time.perf_counter() - start)
    tight = simulate_many(robots, hops=hops, control=controls, rtol=1e-10, threads=threads, method="rodas5p")
    error = max(
        float(np.max(np.abs(a.hops["apex_foot_height_m"] - b.hops["apex_foot_height_m"])))
        for a, b in zip(fast, tight, strict=True)
    )
    from ._core import stepping_loop

    return {
        "threads": threads or os.cpu_count(),
        "stepping_loop": stepping_loop,
        "method": method,
        "rtol": rtol,
        "hops": runs * hops,
        "seconds": seconds,
        "repeats": repeats,
        "hops_per_s": runs * hops / seconds,
        "max_apex_error_m": error,
    }


def cmd_bench(args: argparse.Namespace) -> int:
    from .errors import ParameterError

    for name in ("runs", "hops", "repeats"):
        if getattr(args, name) < 1:
            raise ParameterError(f"--{name} must be at least 1, got {getattr(args, name)}", name)
    if any(t < 0 for t in args.threads):
        raise ParameterError(f"--threads must be >= 0 (0: one per core), got {args.threads}", "threads")
    from .simulate import METHODS

    for method in args.method:
        if method not in METHODS:
            raise ParameterError(f"--method must be among {METHODS}, got {method!r}", "method")
    rows = [
        measure(args.runs, args.hops, rtol, threads, method, args.repeats)
        for method in args.method
        for rtol in args.rtol
        for threads in args.threads
    ]
    if args.json:
        print(json.dumps(rows))
        return 0
    print(
        f"default preset, {args.runs} run{'' if args.runs == 1 else 's'} x {args.hops} hops, best of "
        f"{args.repeats}; error against "
        f"Rodas5P at rtol 1e-10; stepping loop {rows[0]['stepping_loop']}"
    )
    print("| method | threads | rtol | hops/s | max apex error |")
    print("|---|---|---|---|---|")
    for r in rows:
        print(
            f"| {r['method']} | {r['threads']} | {r['rtol']:g} | {r['hops_per_s']:,.0f} "
            f"| {r['max_apex_error_m']:.1e} m |"
        )
    return 0


def add_subcommands(sub: Any) -> None:
    """Registers `bench` on the `hopper` parser."""
    b = sub.add_parser(
        "bench",
        help="simulator speed (hops/s) beside its accuracy, on this machine",
        epilog="example: hopper bench --threads 1 2 --rtol 1e-6 1e-5 --method auto rodas5p --json",
    )
    b.add_argument("--runs", type=_args.count, default=200, help="robots (default 200)")
    b.add_argument("--hops", type=_args.count, default=20, help="hops per robot (default 20)")
    b.add_argument(
        "--rtol", type=_args.positive, nargs="+", default=[1e-6], help="tolerances to time (default 1e-6)"
    )
    b.add_argument(
        "--threads", type=_args.threads, nargs="+", default=[1, 0], help="thread counts (0: one per core)"
    )
    b.add_argument(
        "--method",
        nargs="+",
        default=["auto"],
        help="integration methods to time (default auto; docs/solver.md)",
    )
    b.add_argument(
        "--repeats", type=_args.count, default=3, help="timings per row, the fastest kept (default 3)"
    )
    b.add_argument("--json", action="store_true", help="print the rows as JSON")
    b.set_defaults(func=cmd_bench)
