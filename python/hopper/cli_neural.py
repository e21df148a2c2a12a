"""The `hopper dataset` and `hopper train` subcommands (the inverse-dynamics net)."""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

from . import _args
from ._checks import writable_folder
from .errors import ParameterError


def cmd_dataset(args: argparse.Namespace) -> int:
    from . import neural

    spec = neural.dataset_spec(
        args.runs,
        hops=args.hops,
        base=args.params,
        seed=args.seed,
        randomise=args.randomise,
        control_variable=args.control_variable,
        control_range=_range(args.control_range),
    )
    report = neural.make_dataset(args.out, spec, threads=args.threads, resume=args.resume, quiet=args.quiet)
    summary = {
        "out": str(report.out),
        "runs": report.runs,
        "hops": report.hops_written,
        "seconds": report.seconds,
    }
    if args.json:
        print(json.dumps(summary))
    else:
        rate = report.hops_written / max(report.seconds, 1e-9)
        print(
            f"{report.hops_written} hops of {report.runs} runs in {report.seconds:.1f} s ({rate:,.0f} hops/s)"
        )
        print(f"dataset in {report.out}; train with: hopper train {report.out} --out model.safetensors")
    return 0


def _range(text: str | None) -> tuple[float, float] | None:
    if text is None:
        return None
    try:
        low, high = (float(v) for v in text.split(","))
    except ValueError:
        raise ValueError(f"--control-range expects LOW,HIGH, got {text!r}") from None
    return low, high


def _hidden(text: str) -> tuple[int, ...]:
    """The argparse type of `--hidden`: comma-separated widths, each a whole number >= 1."""
    try:
        widths = tuple(int(part) for part in text.split(","))
    except ValueError:
        widths = ()
    if not widths or any(w < 1 for w in widths):
        raise argparse.ArgumentTypeError(
            f"expects comma-separated widths >= 1 such as 15 or 32,32, got {text!r}"
        )
    return widths


def _check_writable(out: str) -> None:
    """Fails before training, naming `--out`, when the weights file could not be written there."""
    path = Path(out)
    folder = path.parent
    if path.is_dir():
        raise ParameterError(f"--out: {out} is a folder; name the .safetensors file to write", "out")
    if path.suffix != ".safetensors":
        # The file is safetensors whatever its name; a .pt name would send a reader to torch.load.
        raise ParameterError(f"--out: {out} must end in .safetensors (the weights' format)", "out")
    if not folder.is_dir():
        raise ParameterError(f"--out: the folder {folder} of {out} does not exist", "out")
    writable_folder(folder, "out", "--out")


def cmd_train(args: argparse.Namespace) -> int:
    from . import neural
    from .neural.evaluate import HOLD_INPUTS, closed_loop_error
    from .neural.trainer import TrainSettings

    _check_writable(args.out)
    given = args.inputs is not None
    inputs = tuple(s.strip() for s in args.inputs.split(",")) if given else neural.DEFAULT_INPUTS
    data = neural.training_arrays(args.data, inputs)
    params = None
    if set(inputs) <= HOLD_INPUTS:
        # Loaded before the training, so that a base that cannot be found fails at once.
        try:
            params = data.params()
        except (OSError, ValueError) as err:
            message = f"the base parameters {data.base!r} of the dataset {args.data} cannot be loaded: {err}"
            raise ParameterError(message, "base") from None
    settings = TrainSettings(
        hidden=args.hidden,
        method=args.method,
        epochs=args.epochs,
        seed=args.seed,
        scaling=args.scaling,
    )
    model = neural.train(data, settings, progress=not args.quiet)
    metrics: dict[str, Any] = dict(model.metrics)
    if params is not None:
        metrics["closed_loop"] = closed_loop_error(model.network, params).summary()
    model.save(args.out)
    if args.json:
        print(json.dumps({"out": args.out, **metrics}))
    else:
        net = model.network
        sizes = "-".join(str(n) for n in net.layer_sizes)
        print(f"net {sizes}, inputs {', '.join(net.inputs)}, control {net.control_variable}")
        print(
            f"{metrics['method']}: {metrics['epochs']} epochs in {metrics['seconds']:.1f} s, "
            f"stopped by {metrics['stop_reason']}; control RMSE train {metrics['rmse_train']:.4g}, "
            f"validation {metrics['rmse_validation']:.4g}, test {metrics['rmse_test']:.4g}"
        )
        if "closed_loop" in metrics:
            c = metrics["closed_loop"]
            print(
                "closed loop (one hop, simulator): |apex - target| median "
                f"{c['median_abs_m'] * 1000:.2f} mm, "
                f"95th percentile {c['p95_abs_m'] * 1000:.2f} mm over {c['reachable']:.0%} reachable pairs"
            )
        print(f"saved {args.out}")
    return 0


def add_subcommands(sub: Any) -> None:
    """Registers `dataset` and `train` on the `hopper` parser."""
    ds = sub.add_parser(
        "dataset",
        help="training data for the inverse model: hops with random controls, to Parquet",
        epilog="example: hopper dataset --out hops-data --runs 50000 --control-variable duty --randomise 0.1",
    )
    ds.add_argument("--out", required=True, help="output folder (a Parquet dataset, resumable)")
    ds.add_argument("--runs", type=_args.count, default=10000, help="runs (default 10000)")
    ds.add_argument("--hops", type=_args.count, default=20, help="hops per run (default 20)")
    ds.add_argument("--params", default="default", help="preset or parameter file")
    ds.add_argument("--control-variable", choices=["stroke", "duty"], default=None)
    ds.add_argument(
        "--control-range", metavar="LOW,HIGH", help="controls drawn in this range (default: limits)"
    )
    ds.add_argument(
        "--randomise", type=_args.fraction, default=0.0, help="domain randomisation, e.g. 0.1 = +-10 %%"
    )
    ds.add_argument("--seed", type=_args.seed, default=0)
    ds.add_argument("--threads", type=_args.threads, default=0, help="threads (0: one per core)")
    ds.add_argument("--resume", action="store_true", help="finish an interrupted dataset in --out")
    ds.add_argument("--quiet", action="store_true", help="no progress bar")
    ds.add_argument("--json", action="store_true", help="print the summary as JSON")
    ds.set_defaults(func=cmd_dataset)

    tr = sub.add_parser(
        "train",
        help="train the inverse-dynamics net on a dataset; writes safetensors",
        epilog="example: hopper train hops-data --out model.safetensors --method lm --hidden 15",
    )
    tr.add_argument("data", help="dataset folder written by hopper dataset")
    tr.add_argument("--out", required=True, help="weights file to write (.safetensors)")
    tr.add_argument("--inputs", help="comma-separated inputs (default apex_m,apex_change_m,target_apex_m)")
    tr.add_argument(
        "--hidden", type=_hidden, default="15", help="hidden widths, e.g. 15 or 32,32 (default 15)"
    )
    tr.add_argument("--method", choices=["lm", "adam", "lbfgs"], default="lm")
    tr.add_argument("--epochs", type=_args.count, default=None, help="epoch limit (default: 1750 for lm)")
    tr.add_argument("--seed", type=_args.seed, default=0, help="seed of the split and the initial weights")
    tr.add_argument(
        "--scaling",
        choices=["standard", "minmax"],
        default="standard",
        help="normalisation of inputs and output: mean/std, or onto [-1, 1] as MATLAB's mapminmax",
    )
    tr.add_argument("--quiet", action="store_true", help="no progress bar")
    tr.add_argument("--json", action="store_true", help="print the metrics as JSON")
    tr.set_defaults(func=cmd_train)
