"""The `hopper` command line: `hopper demo`, `hopper simulate`, `hopper params`."""

from __future__ import annotations

import argparse
import json
import os
import select
import sys
from pathlib import Path

import numpy as np

from . import __version__, _args, cli_bench, cli_neural, simulate
from ._core import Params, preset_names
from ._loading import load_params
from .errors import HopperError
from .hil import cli as hil_cli
from .identify import cli as identify_cli


class UserError(Exception):
    """A mistake on the command line: one line on stderr, exit status 2."""


def cmd_demo(args: argparse.Namespace) -> int:
    from . import plot
    from .control import PID, settling_hops

    params = load_params(args.params, args.set)
    law = PID(setpoint=args.setpoint, kp=3.0, ki=2.0, initial=0.8)
    result = simulate(params, hops=args.hops, control=law, control_variable="duty", record=True)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    print(
        f"hopper {__version__}: preset {args.params!r} from rest, PID on the duty cycle "
        f"(pressurising at stroke {params.pressurise_stroke_m} m) to {args.setpoint} m foot elevation"
    )
    print(result.table())
    n = settling_hops(result.hops["apex_foot_height_m"], result.hops["setpoint_m"]) if result.n_hops else None
    if n is not None:
        print(f"status: {result.status}; settled after {n} hops (+-5 % or +-1 cm)")
    elif result.status == "stalled":
        hops = f"{result.n_hops} hop{'' if result.n_hops == 1 else 's'}"
        print(f"status: stalled after {hops}: the robot stopped hopping (it never settled)")
    else:
        print(f"status: {result.status}; not settled within {result.n_hops} hops (+-5 % or +-1 cm)")
    plot.trajectory(result, out / "demo.png", title=f"hopper demo: PID to {args.setpoint} m from rest")
    plot.apex_heights(result, out / "apex.png", setpoint_m=result.hops["setpoint_m"])
    print(f"plots saved to {out / 'demo.png'} and {out / 'apex.png'}")
    return 0


def cmd_simulate(args: argparse.Namespace) -> int:
    params = load_params(args.params, args.set)
    if args.timing == "closed" and args.control is not None:
        raise UserError("--timing closed keeps the valve shut: it takes no --control")
    control = {"stroke": 0.14, "touchdown": 1.0, "closed": None}[args.timing]
    control = control if args.control is None else args.control
    result = simulate(
        params,
        hops=args.hops,
        control=control,
        timing=args.timing,
        rtol=args.rtol,
        initial_foot_height_m=args.height,
        record=args.plot is not None,
    )
    if args.json:
        rows = {k: _json_column(v) for k, v in result.hops.items()}
        print(json.dumps({"status": result.status, "stats": result.stats, "hops": rows}, allow_nan=False))
    else:
        print(result.table())
        print(f"status: {result.status}")
    if args.plot is not None:
        from . import plot

        plot.trajectory(result, args.plot)
        print(f"plot saved to {args.plot}", file=sys.stderr if args.json else sys.stdout)
    return 0


def cmd_reproduce(args: argparse.Namespace) -> int:
    from . import reproduce

    if args.runs < 1:
        raise UserError(f"--runs must be at least 1, got {args.runs}")
    report = reproduce.run(Path(args.out), runs=args.runs, seed=args.seed)
    print(report.read_text())
    print(f"figures and report written to {report.parent}")
    return 0


def cmd_sweep(args: argparse.Namespace) -> int:
    from . import sweep

    spec = sweep.SweepSpec.from_toml(args.spec)
    report = sweep.run_sweep(
        spec, args.out, threads=args.threads, resume=args.resume, scheduler=args.scheduler, quiet=args.quiet
    )
    summary = {
        "out": str(report.out),
        "runs": report.runs,
        "chunks_run": report.chunks_run,
        "chunks_skipped": report.chunks_skipped,
        "hops_written": report.hops_written,
        "seconds": round(report.seconds, 3),
        "hops_per_second": round(report.hops_written / max(report.seconds, 1e-9)),
    }
    print(json.dumps(summary) if args.json else "\n".join(f"{k}: {v}" for k, v in summary.items()))
    return 0


def _json_column(values: np.ndarray) -> list[int] | list[float | None]:
    """A per-hop column for JSON: integers as integers (the hop index), floats as `_json_number`."""
    if values.dtype.kind in "iub":
        return [int(x) for x in values]
    return [_json_number(x) for x in np.asarray(values, dtype=float)]


def _json_number(value: float) -> float | None:
    """A float for JSON: NaN (a stalled robot) becomes null, which JSON has; NaN it has not."""
    return float(value) if np.isfinite(value) else None


def cmd_analyze(args: argparse.Namespace) -> int:
    from . import analysis, plot

    params = load_params(args.params, args.set)
    if args.kind == "sizing":
        # Gauge supply pressures from 0.57 to 1.44 times the robot's (180-300 kPa absolute for
        # the default robot), so that --set supply_pressure_pa=... moves the grid with it.
        gauge_pa = params.supply_pressure_pa - params.atmospheric_pressure_pa
        result = analysis.actuator_sizing(
            params,
            params.atmospheric_pressure_pa + gauge_pa * np.linspace(0.57, 1.44, 7),
            np.linspace(params.control_stroke_min_m, params.control_stroke_max_m, 6),
        )
        x, y, h = result.best()  # an error, before any plot, if the robot never hops
        plot.map2d(result, args.plot, title="actuator sizing: steady apex vs supply pressure and stroke")
        summary: dict[str, object] = {"best_supply_pressure_pa": x, "best_control": y, "best_apex_m": h}
    elif args.kind == "timing":
        result = analysis.timing_map(params, np.linspace(0.09, 0.145, 12), np.linspace(0.0, 0.06, 7))
        x, y, h = result.best()
        plot.map2d(result, args.plot, title="timing: steady apex vs pressurisation stroke and exhaust delay")
        summary = {"best_pressurise_stroke_m": x, "best_exhaust_delay_s": y, "best_apex_m": h}
    else:
        sens = analysis.sensitivity(params, control=args.control)
        if not np.isfinite(sens.apex_m):
            raise HopperError("the robot does not hop steadily at this control: no sensitivity to measure")
        plot.sensitivity(sens, args.plot)
        summary = {
            "apex_m": _json_number(sens.apex_m),
            "elasticities": {n: _json_number(e) for n, e in zip(sens.names, sens.elasticities, strict=True)},
        }
    print(json.dumps(summary, indent=None if args.json else 1, allow_nan=False))
    print(f"plot saved to {args.plot}", file=sys.stderr)
    return 0


def cmd_params(args: argparse.Namespace) -> int:
    params = load_params(args.params, args.set)
    if args.json:
        print(json.dumps(params.to_dict()))
    elif not args.set and args.params in preset_names():
        print(Params.preset_toml(args.params), end="")  # the shipped file, with its comments
    else:
        print(params.to_toml(), end="")
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="hopper", description=__doc__)
    parser.add_argument("--version", action="version", version=f"hopper {__version__}")
    sub = parser.add_subparsers(dest="command", required=True)

    def common(p: argparse.ArgumentParser) -> None:
        p.add_argument("--params", default="default", help="preset name or TOML file (default: default)")
        p.add_argument("--set", action="append", default=[], metavar="NAME=VALUE", help="change a parameter")

    demo = sub.add_parser(
        "demo",
        help="the default robot hopping from rest to a set-point: per-hop table and plots",
        epilog="example: hopper demo --hops 12 --setpoint 0.15 --out hopper-demo",
    )
    common(demo)
    demo.add_argument("--hops", type=_args.count, default=12)
    demo.add_argument(
        "--setpoint", type=_args.positive, default=0.2, help="foot elevation at apex (m), default 0.2"
    )
    demo.add_argument("--out", default="hopper-demo", help="folder for the plots (default: hopper-demo)")
    demo.set_defaults(func=cmd_demo)

    simp = sub.add_parser(
        "simulate",
        help="one run with a fixed control per hop",
        epilog="example: hopper simulate --hops 20 --control 0.12 --json",
    )
    common(simp)
    simp.add_argument("--hops", type=_args.count, default=10)
    simp.add_argument(
        "--control",
        type=_args.finite,
        help="stroke timing: the stroke (m) at which pressurisation starts (default 0.14); touchdown "
        "timing: the PWM duty cycle from touchdown to lift-off (default 1.0); none with closed timing",
    )
    simp.add_argument(
        "--timing",
        choices=["stroke", "touchdown", "closed"],
        default="stroke",
        help="when the valve opens: at a stroke (default), at touchdown, or never (a drop test)",
    )
    simp.add_argument("--rtol", type=_args.positive, default=1e-6)
    simp.add_argument("--height", type=_args.non_negative, default=0.0, help="initial foot height (m)")
    simp.add_argument("--plot", metavar="PNG", help="save a trajectory plot")
    simp.add_argument("--json", action="store_true", help="print the per-hop rows as JSON")
    simp.set_defaults(func=cmd_simulate)

    swp = sub.add_parser(
        "sweep",
        help="a parameter sweep from a TOML spec into a Parquet dataset (resumable)",
        epilog="example: hopper sweep examples/sweep.toml --out sweep-out --threads 2",
    )
    swp.add_argument("spec", help="sweep spec (TOML), see examples/sweep.toml")
    swp.add_argument("--out", required=True, help="output folder (a Parquet dataset)")
    swp.add_argument("--threads", type=_args.threads, default=0, help="threads (0: one per core)")
    swp.add_argument("--resume", action="store_true", help="finish an interrupted sweep in --out")
    swp.add_argument("--scheduler", help="run on a Dask cluster, e.g. tcp://host:8786")
    swp.add_argument("--quiet", action="store_true", help="no progress bar")
    swp.add_argument("--json", action="store_true", help="print the summary as JSON")
    swp.set_defaults(func=cmd_sweep)

    ana = sub.add_parser(
        "analyze",
        help="actuator sizing, timing or sensitivity of the apex height, with a plot",
        epilog="example: hopper analyze sensitivity --plot sensitivity.png",
    )
    ana.add_argument(
        "kind",
        choices=["sizing", "timing", "sensitivity"],
        help="sizing: supply pressure (0.57-1.44 times the robot's gauge pressure) against the "
        "pressurisation stroke; timing: pressurisation stroke against exhaust delay; sensitivity: "
        "elasticities of the apex at --control",
    )
    common(ana)
    ana.add_argument("--control", type=_args.finite, default=0.13, help="stroke for the sensitivity (m)")
    ana.add_argument("--plot", default="analysis.png", help="PNG to write (default: analysis.png)")
    ana.add_argument("--json", action="store_true", help="one-line JSON summary")
    ana.set_defaults(func=cmd_analyze)

    rep = sub.add_parser(
        "reproduce",
        help="the paper's experiments in simulation: PNG figures and a Markdown report",
        epilog="example: hopper reproduce --out paper-figures --runs 1000",
    )
    rep.add_argument("--out", default="hopper-reproduce", help="output folder (default: hopper-reproduce)")
    rep.add_argument("--runs", type=_args.count, default=1000, help="robots in the closed-loop Monte-Carlo")
    rep.add_argument("--seed", type=_args.seed, default=0, help="seed of the Monte-Carlo draws")
    rep.set_defaults(func=cmd_reproduce)

    cli_neural.add_subcommands(sub)
    cli_bench.add_subcommands(sub)

    par = sub.add_parser(
        "params", help="print a parameter set as TOML", epilog="example: hopper params paper"
    )
    par.add_argument(
        "params", nargs="?", default="default", help="preset name or TOML file (default: default)"
    )
    par.add_argument("--set", action="append", default=[], metavar="NAME=VALUE", help="change a parameter")
    par.add_argument("--json", action="store_true", help="print the values as one JSON object")
    par.set_defaults(func=cmd_params)
    hil_cli.add_subcommands(sub)
    identify_cli.add_subcommands(sub)
    return parser


def _stdout_closed() -> bool:
    """Whether stdout is a pipe whose reader has gone (poll reports an error on it)."""
    try:
        poller = select.poll()
        poller.register(sys.stdout.fileno(), select.POLLOUT)
        return any(events & select.POLLERR for _, events in poller.poll(0))
    except (OSError, ValueError, AttributeError):  # no fileno, or no poll (Windows)
        return False


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        if getattr(args, "plot", None) is not None:
            from .plot import output_path

            output_path(args.plot)  # a bad plot path fails before the work, not after it
        return int(args.func(args))
    except BrokenPipeError as err:
        if not _stdout_closed():
            print(f"hopper: error: {err}", file=sys.stderr)  # another pipe (a socket) broke
            return 2
        # The reader went away (`hopper params | head -1`): stop quietly, and keep Python from
        # complaining again when it flushes stdout at exit.
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
        os.close(devnull)
        return 1
    except KeyboardInterrupt as err:  # InterruptedRun too: Ctrl-C is not a user mistake
        detail = f": {err}" if str(err) else ""
        print(f"hopper: interrupted{detail}", file=sys.stderr)
        return 130  # the shell's code for SIGINT
    except (UserError, HopperError, ValueError, OSError) as err:
        print(f"hopper: error: {err}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
