"""The `hopper identify` subcommand: fit parameters to logs, print the experiment plan, or make a
log from the simulator."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

from .. import _args
from .._checks import writable_folder
from .._core import Params
from .._loading import load_params
from ..errors import ParameterError

EPILOG = """examples:
  hopper identify --plan
  hopper identify --make-log drop.parquet --experiment drop --height 0.3 --duration 5 \\
      --perturb dynamic_friction_n=+30%,ground_damping_n_s_m=-30%
  hopper identify drop.parquet --free dynamic_friction_n,viscous_friction_n_s_m,ground_damping_n_s_m \\
      --params default --out fitted.toml --plot fit.png
"""


def parse_perturb(params: Params, specs: list[str]) -> Params:
    """`NAME=+30%` (relative) or `NAME=VALUE` (absolute) items, comma-separated, applied at once."""
    changes: dict[str, float | str] = {}
    current = params.to_dict()
    for spec in specs:
        for item in filter(None, (s.strip() for s in spec.split(","))):
            if "=" not in item:
                raise ValueError(f"--perturb expects NAME=+30% or NAME=VALUE, got {item!r}")
            name, value = (s.strip() for s in item.split("=", 1))
            if name not in current:
                raise ValueError(f"--perturb: unknown parameter {name!r}")
            if isinstance(current[name], str):
                # A choice (hose_flow_regime, pwm_off_state) is set by its name, not scaled.
                if value.endswith("%"):
                    raise ValueError(f"--perturb {name}: a choice, set it by name (now {current[name]!r})")
                changes[name] = value
                continue
            base = float(current[name])
            try:
                changes[name] = (
                    base * (1.0 + float(value[:-1]) / 100.0) if value.endswith("%") else float(value)
                )
            except ValueError:
                raise ValueError(f"--perturb {name}: {value!r} is not a number or a percentage") from None
    return params.replace(**changes)


def _floats(text: str, name: str) -> list[float]:
    try:
        return [float(v) for v in text.split(",") if v.strip()]
    except ValueError:
        raise ValueError(f"{name} expects comma-separated numbers, got {text!r}") from None


def _check_fit_options(args: argparse.Namespace) -> None:
    """Rejects fit options out of range before any log is read, naming the option."""
    if args.threads < 0:
        raise ParameterError(f"--threads: must be >= 0 (0: one per core), got {args.threads}", "threads")
    if not args.ir_cutoff_hz >= 0.0:
        raise ParameterError(
            f"--ir-cutoff-hz: the IR low-pass cutoff must be >= 0 Hz (0: no filter), got {args.ir_cutoff_hz}",
            "ir_cutoff_hz",
        )
    if not args.max_rse > 0.0:
        raise ParameterError(
            f"--max-rse: the relative standard error above which a parameter is flagged must be > 0 "
            f"(0.02: 2 %), got {args.max_rse}",
            "max_rse",
        )


def _check_out(out: str, option: str = "--out", suffixes: tuple[str, ...] = (".toml",)) -> None:
    """Rejects an output path that cannot be written (a folder, in a missing folder or one this
    process may not write in, another format's suffix) before the work."""
    p = Path(out)
    name = option.lstrip("-").replace("-", "_")
    if p.is_dir():
        raise ParameterError(
            f"{option}: {p} is a folder, not a file: give a file name such as {p / ('fit' + suffixes[0])}",
            name,
        )
    if p.suffix.lower() not in suffixes:
        raise ParameterError(f"{option}: {p} must end in {' or '.join(suffixes)}", name)
    if not p.parent.is_dir():
        raise ParameterError(f"{option}: the folder of {p} ({p.parent}) does not exist", name)
    writable_folder(p.parent, name, option)


def cmd_identify(args: argparse.Namespace) -> int:
    """Dispatches `hopper identify`: --plan, --make-log, or a fit of LOG..."""
    from . import plan_text, read_log, record_log

    if args.plan:
        from .plan import PLAN

        print(json.dumps(PLAN) if args.json else plan_text())
        return 0
    params = load_params(args.params, args.set)
    if args.make_log:
        _check_out(args.make_log, "--make-log", (".parquet", ".csv"))
        plant = parse_perturb(params, args.perturb)
        log = record_log(
            plant,
            args.experiment,
            seed=args.seed,
            path=args.make_log,
            duration_s=args.duration,
            height_m=args.height,
            controls=_floats(args.controls, "--controls"),
            dropout=args.dropout,
        )
        summary = {"log": args.make_log, "samples": len(log), "duration_s": log.duration_s}
        made, base = plant.to_dict(), params.to_dict()
        summary["perturbed"] = {n: v for n, v in made.items() if v != base[n]}
        print(json.dumps(summary) if args.json else "\n".join(f"{k}: {v}" for k, v in summary.items()))
        return 0
    if not args.logs:
        raise ValueError("give a LOG to fit (or --plan, or --make-log PATH)")
    if not args.free:
        raise ValueError(
            "--free: name the parameters to fit, e.g. --free dynamic_friction_n,ground_damping_n_s_m"
        )
    if not args.out:
        raise ValueError("--out: name the TOML file for the fitted parameter set")
    _check_fit_options(args)
    _check_out(args.out)
    if args.plot:
        from ..plot import output_path

        output_path(args.plot)  # a bad plot path fails before the fit, not after it
    from .fit import identify

    logs = [read_log(p) for p in args.logs]
    free = [s.strip() for s in args.free.split(",") if s.strip()]
    result = identify(
        logs,
        free,
        params,
        ir_cutoff_hz=args.ir_cutoff_hz,
        threads=args.threads,
        max_rse=args.max_rse,
        valve=args.valve,
    )
    Path(args.out).write_text(result.to_toml())
    if args.plot:
        from .plot import fit_response

        fit_response(result, args.plot)
    if args.json:
        print(json.dumps({**result.to_dict(), "out": args.out, "plot": args.plot}))
    else:
        print(result.table())
        print(
            f"cost {result.start_cost:.4g} -> {result.cost:.4g} in {result.seconds:.2f} s "
            f"({result.nfev} replays); fitted set written to {args.out}"
        )
        print(f"solver: {result.message}")
        if args.plot:
            print(f"plot saved to {args.plot}")
    return 0


def add_subcommands(sub: Any) -> None:
    """Registers `hopper identify` on the CLI's subparsers."""
    p = sub.add_parser(
        "identify",
        help="fit model parameters to logged runs (system identification); --plan, --make-log",
        description=__doc__,
        epilog=EPILOG,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument(
        "logs", nargs="*", metavar="LOG", help="run logs (.parquet or .csv, format v1), fitted together"
    )
    p.add_argument("--free", help="comma-separated parameter names to fit (names as in `hopper params`)")
    p.add_argument("--params", default="default", help="start: preset name or TOML file (default: default)")
    p.add_argument(
        "--set", action="append", default=[], metavar="NAME=VALUE", help="change a start parameter"
    )
    p.add_argument("--out", help="TOML file for the fitted parameter set (required with a LOG to fit)")
    p.add_argument("--plot", metavar="PNG", help="save measured versus simulated responses")
    p.add_argument("--json", action="store_true", help="print the result as one JSON object")
    p.add_argument(
        "--ir-cutoff-hz", type=_args.non_negative, default=30.0, help="the IR sensor's low-pass (Hz, 0: none)"
    )
    p.add_argument(
        "--max-rse", type=float, default=0.02, help="relative std error above which a parameter is flagged"
    )
    p.add_argument(
        "--valve",
        choices=["commanded", "physical"],
        default="commanded",
        help="what the log's valve column holds: the command (replayed with the valve delay, the "
        "default, log format v1) or the valve's physical state (replayed without delay)",
    )
    p.add_argument(
        "--threads", type=_args.threads, default=0, help="threads of the parallel replays (0: one per core)"
    )
    p.add_argument("--plan", action="store_true", help="print the recommended experiments and exit")
    p.add_argument(
        "--make-log", metavar="PATH", help="write a log of an experiment on the simulator and exit"
    )
    p.add_argument("--experiment", choices=["drop", "hops"], default="drop", help="for --make-log")
    p.add_argument(
        "--perturb", action="append", default=[], metavar="NAME=+30%", help="plant changes for --make-log"
    )
    p.add_argument(
        "--height", type=_args.non_negative, default=0.3, help="drop height of the foot (m), --make-log drop"
    )
    p.add_argument("--controls", default="0.13", help="comma-separated strokes per hop (m), --make-log hops")
    p.add_argument("--duration", type=_args.positive, default=5.0, help="log length (s), --make-log")
    p.add_argument("--seed", type=_args.seed, default=0, help="sensor noise seed, --make-log")
    p.add_argument(
        "--dropout", type=_args.non_negative, default=0.0, help="fraction of readings lost (NaN), --make-log"
    )
    p.set_defaults(func=cmd_identify)


if __name__ == "__main__":  # pragma: no cover
    parser = argparse.ArgumentParser(prog="hopper")
    add_subcommands(parser.add_subparsers(dest="command", required=True))
    ns = parser.parse_args()
    sys.exit(ns.func(ns))
