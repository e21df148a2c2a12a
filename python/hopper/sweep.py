"""Parameter sweeps: a declarative spec, run in chunks on rayon (or Dask), streamed to Parquet, resumable.

A spec (TOML file or the equivalent dict)::

    base = "default"          # preset name or parameter file
    hops = 20                 # hops per run
    seed = 1
    timing = "stroke"         # and optionally control_variable = "duty"
    controls = [0.12, 0.13]   # fixed per-hop controls, one run per value
    # random_controls = {low = 0.12, high = 0.145}   # or: a new uniform control every hop
    initial_foot_height_m = [0.0]  # or a distribution, e.g. {dist = "uniform", low = 0, high = 0.3}
    samples = 10              # random draws per grid point
    chunk_runs = 256          # runs per Parquet part (and per task)

    [grid]                    # every combination of these values
    supply_pressure_pa = [2.0e5, 2.4e5]

    [random.body_mass_kg]     # uniform, normal, loguniform, or relative (+-fraction of the base)
    dist = "relative"
    width = 0.1

Runs are numbered grid point x control x initial height x sample; run `i` draws its random
parameters from its own counter-based stream (Philox keyed by the seed and `i`), so a run's result
does not depend on the thread count, the chunk size or the machine it ran on.
"""

from __future__ import annotations

import hashlib
import itertools
import json
import math
import os
import sys
import time
import tomllib
from collections.abc import Iterator, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from . import _core
from ._loading import load_params
from .batch import simulate_many
from .errors import InterruptedRun, ParameterError
from .simulate import METHODS, TIMINGS

SPEC_FILE = "_spec.json"
DISTRIBUTIONS = ("uniform", "normal", "loguniform", "relative")
_FIELDS = {f["name"]: f for f in _core.param_fields()}


def _bad(name: str, message: str) -> ParameterError:
    return ParameterError(f"sweep spec: {name}: {message}", name)


@dataclass(frozen=True)
class Distribution:
    """A random parameter: `uniform(low, high)`, `normal(mean, std)`, `loguniform(low, high)` or
    `relative(width)` (uniform within +-width of the base value)."""

    dist: str
    low: float = math.nan
    high: float = math.nan
    mean: float = math.nan
    std: float = math.nan
    width: float = math.nan

    def support(self, base: float) -> tuple[float, float]:
        """The range the draws can take (normal: mean +- 6 std)."""
        if self.dist in ("uniform", "loguniform"):
            return self.low, self.high
        if self.dist == "normal":
            return self.mean - 6.0 * self.std, self.mean + 6.0 * self.std
        return base * (1.0 - self.width), base * (1.0 + self.width)

    def draw(self, rng: np.random.Generator, base: float) -> float:
        if self.dist == "uniform":
            return float(rng.uniform(self.low, self.high))
        if self.dist == "normal":
            return float(np.clip(rng.normal(self.mean, self.std), *self.support(base)))
        if self.dist == "loguniform":
            return float(math.exp(rng.uniform(math.log(self.low), math.log(self.high))))
        return float(base * rng.uniform(1.0 - self.width, 1.0 + self.width))


def _in_range(name: str, lo: float, hi: float, label: str) -> None:
    spec = _FIELDS[name]
    below = lo < spec["min"] if spec["min_inclusive"] else lo <= spec["min"]
    above = hi > spec["max"] if spec["max_inclusive"] else hi >= spec["max"]
    if below or above or not (math.isfinite(lo) and math.isfinite(hi)):
        raise _bad(
            label,
            f"values from {lo:g} to {hi:g} leave the physical range [{spec['min']:g}, {spec['max']:g}] "
            f"{spec['unit']}",
        )


@dataclass(frozen=True)
class SweepSpec:
    """A validated sweep; build it with `SweepSpec.from_dict` or `SweepSpec.from_toml`."""

    base: str
    hops: int
    seed: int
    timing: str
    control_variable: str | None
    controls: tuple[float, ...]
    initial_foot_height_m: tuple[float, ...]
    grid: tuple[tuple[str, tuple[float, ...]], ...]
    random: tuple[tuple[str, Distribution], ...]
    samples: int
    chunk_runs: int
    rtol: float
    random_controls: tuple[float, float] | None = None
    method: str = "auto"
    random_initial_height: Distribution | None = None
    raw: dict[str, Any] = field(compare=False, repr=False, default_factory=dict)

    @staticmethod
    def from_toml(path: str | os.PathLike[str]) -> SweepSpec:
        with open(path, "rb") as f:
            data = tomllib.load(f)
        base = data.get("base", "default")
        if isinstance(base, str) and base.endswith(".toml") and not os.path.isabs(base):
            data["base"] = str(Path(path).resolve().parent / base)
        return SweepSpec.from_dict(data)

    @staticmethod
    def from_dict(data: Mapping[str, Any]) -> SweepSpec:
        """Validates everything before any work starts; a bad field is a `ParameterError` naming it."""
        known = {
            "base", "hops", "seed", "timing", "control_variable", "controls", "initial_foot_height_m",
            "grid", "random", "samples", "chunk_runs", "rtol", "random_controls", "method",
        }  # fmt: skip
        for key in data:
            if key not in known:
                raise _bad(key, f"unknown key (known: {sorted(known)})")
        base = str(data.get("base", "default"))
        params = _base_params(base)
        hops = _integer(data, "hops", 10, 1)
        seed = _integer(data, "seed", 0, 0)
        samples = _integer(data, "samples", 1, 1)
        chunk_runs = _integer(data, "chunk_runs", 256, 1)
        timing = str(data.get("timing", "stroke"))
        if timing not in TIMINGS:
            raise _bad("timing", f"{timing!r} is not stroke, touchdown or closed")
        variable = data.get("control_variable")
        if variable not in (None, "stroke", "duty"):
            raise _bad("control_variable", f"{variable!r} is not stroke or duty")
        random_controls = _random_controls(data.get("random_controls"))
        if random_controls is not None and "controls" in data:
            raise _bad("random_controls", "give either controls or random_controls")
        controls = (float("nan"),) if random_controls else _values(data, "controls", [0.13])
        random_height = None
        if isinstance(data.get("initial_foot_height_m"), Mapping):
            random_height = _distribution("initial_foot_height_m", data["initial_foot_height_m"])
            heights: tuple[float, ...] = (float("nan"),)
            if random_height.dist == "relative" or random_height.support(0.0)[0] < 0:
                raise _bad("initial_foot_height_m", "a height distribution must stay >= 0 (not relative)")
        else:
            heights = _values(data, "initial_foot_height_m", [0.0])
        if any(h < 0 for h in heights):
            raise _bad("initial_foot_height_m", "heights must be >= 0")
        rtol = float(data.get("rtol", 1e-6))
        if not (1e-14 <= rtol <= 0.1):
            raise _bad("rtol", f"must lie in [1e-14, 0.1], got {rtol}")
        method = str(data.get("method", "auto"))
        if method not in METHODS:
            raise _bad("method", f"{method!r} is not one of {METHODS}")
        grid_in = data.get("grid", {})
        if not isinstance(grid_in, Mapping):
            raise _bad("grid", "must be a table of name = [values]")
        grid = []
        for name in grid_in:
            if name not in _FIELDS:
                raise _bad(f"grid.{name}", "unknown parameter")
            vals = _values(grid_in, name, None, label=f"grid.{name}")
            _in_range(name, min(vals), max(vals), f"grid.{name}")
            grid.append((name, vals))
        random_in = data.get("random", {})
        if not isinstance(random_in, Mapping):
            raise _bad("random", "must be a table of name = {dist = ...}")
        random = []
        for name, d in random_in.items():
            label = f"random.{name}"
            if name not in _FIELDS:
                raise _bad(label, "unknown parameter")
            if name in grid_in:
                raise _bad(label, "is also on the grid")
            dist = _distribution(label, d)
            _in_range(name, *dist.support(float(getattr(params, name))), label)
            random.append((name, dist))
        spec = SweepSpec(
            base=base,
            hops=hops,
            seed=seed,
            timing=timing,
            control_variable=variable,
            controls=controls,
            initial_foot_height_m=heights,
            grid=tuple(grid),
            random=tuple(random),
            samples=samples,
            chunk_runs=chunk_runs,
            rtol=rtol,
            method=method,
            random_controls=random_controls,
            random_initial_height=random_height,
            raw=json.loads(json.dumps(dict(data))),
        )
        # One draw of the corner runs through Params.replace catches relations between fields.
        for i in (0, spec.n_runs - 1):
            spec.run(i)
        return spec

    @property
    def n_grid(self) -> int:
        return math.prod(len(v) for _, v in self.grid)

    @property
    def n_runs(self) -> int:
        return self.n_grid * len(self.controls) * len(self.initial_foot_height_m) * self.samples

    @property
    def n_chunks(self) -> int:
        return -(-self.n_runs // self.chunk_runs)

    def digest(self) -> str:
        """A stable hash of what determines the results (not the chunk size) and the version."""
        key = {k: v for k, v in self.raw.items() if k != "chunk_runs"}
        text = json.dumps({"spec": key, "version": _core.__version__}, sort_keys=True)
        return hashlib.sha256(text.encode()).hexdigest()[:16]

    def run(self, index: int) -> tuple[_core.Params, float, float, dict[str, float]]:
        """Run `index`: its parameters, control (NaN with `random_controls`: see
        `run_controls`), initial height and the sampled values."""
        rest, sample = divmod(index, self.samples)
        rest, h_index = divmod(rest, len(self.initial_foot_height_m))
        g_index, c_index = divmod(rest, len(self.controls))
        values: dict[str, float] = {}
        for name, vals in reversed(self.grid):
            g_index, k = divmod(g_index, len(vals))
            values[name] = vals[k]
        base = _base_params(self.base)
        rng = self._rng(index)
        for name, dist in self.random:
            values[name] = dist.draw(rng, float(getattr(base, name)))
        height = self.initial_foot_height_m[h_index]
        if self.random_initial_height is not None:
            height = self.random_initial_height.draw(rng, 0.0)
        try:
            params = base.replace(**values) if values else base
        except ParameterError as err:
            raise _bad(err.name or "random", f"run {index} draws an invalid set: {err}") from err
        return params, self.controls[c_index], height, values

    def _rng(self, index: int) -> np.random.Generator:
        return np.random.Generator(np.random.Philox(key=[self.seed, index]))

    def run_controls(self, index: int) -> list[float]:
        """The per-hop controls of run `index`: its fixed control, or with `random_controls` one
        uniform draw per hop from the run's own stream (independent of the parameter draws)."""
        if self.random_controls is None:
            return [self.run(index)[1]]
        low, high = self.random_controls
        rng = np.random.Generator(np.random.Philox(key=[self.seed, index]).jumped())
        return [float(v) for v in rng.uniform(low, high, self.hops)]


_BASES: dict[str, _core.Params] = {}


def _base_params(base: str) -> _core.Params:
    if base not in _BASES:
        try:
            _BASES[base] = load_params(base)
        except ParameterError as err:
            raise _bad("base", str(err)) from err
    return _BASES[base]


def _integer(data: Mapping[str, Any], name: str, default: int, minimum: int) -> int:
    value = data.get(name, default)
    if isinstance(value, bool) or not isinstance(value, int) or value < minimum:
        raise _bad(name, f"must be an integer >= {minimum}, got {value!r}")
    return value


def _values(data: Mapping[str, Any], name: str, default: Any, label: str | None = None) -> tuple[float, ...]:
    label = label or name
    raw = data.get(name, default)
    if isinstance(raw, (int, float)) and not isinstance(raw, bool):
        raw = [raw]
    if not isinstance(raw, list) or not raw:
        raise _bad(label, "must be a non-empty list of numbers")
    try:
        values = tuple(float(v) for v in raw)
    except (TypeError, ValueError) as err:
        raise _bad(label, f"must hold numbers: {err}") from err
    if not all(math.isfinite(v) for v in values):
        raise _bad(label, "values must be finite")
    return values


def _random_controls(d: Any) -> tuple[float, float] | None:
    if d is None:
        return None
    if not isinstance(d, Mapping) or set(d) != {"low", "high"}:
        raise _bad("random_controls", "must be a table {low = .., high = ..}")
    try:
        low, high = float(d["low"]), float(d["high"])
    except (TypeError, ValueError) as err:
        raise _bad("random_controls", f"low and high must be numbers: {err}") from err
    if not (math.isfinite(low) and math.isfinite(high) and low < high):
        raise _bad("random_controls", f"need finite low < high, got {low} and {high}")
    return low, high


def _distribution(label: str, d: Any) -> Distribution:
    if not isinstance(d, Mapping) or d.get("dist") not in DISTRIBUTIONS:
        raise _bad(label, f"needs dist = one of {DISTRIBUTIONS}")
    allowed = {"uniform": ("low", "high"), "loguniform": ("low", "high"), "normal": ("mean", "std")}
    keys = allowed.get(d["dist"], ("width",))
    extra = set(d) - {"dist", *keys}
    if extra:
        raise _bad(label, f"unknown keys {sorted(extra)} for {d['dist']}")
    try:
        args = {k: float(d[k]) for k in keys}
    except KeyError as err:
        raise _bad(label, f"{d['dist']} needs {keys}") from err
    if not all(math.isfinite(v) for v in args.values()):
        raise _bad(label, "values must be finite")
    if "low" in args and not args["low"] < args["high"]:
        raise _bad(label, f"low must be below high, got {args['low']} and {args['high']}")
    if d["dist"] == "loguniform" and args["low"] <= 0:
        raise _bad(label, "loguniform needs low > 0")
    if "std" in args and args["std"] <= 0:
        raise _bad(label, f"std must be > 0, got {args['std']}")
    if "width" in args and not 0 < args["width"] < 1:
        raise _bad(label, f"width must lie in (0, 1), got {args['width']}")
    return Distribution(dist=str(d["dist"]), **args)


def _chunk_table(spec: SweepSpec, chunk: int, threads: int) -> Any:
    import pyarrow as pa

    start = chunk * spec.chunk_runs
    stop = min(start + spec.chunk_runs, spec.n_runs)
    runs = [spec.run(i) for i in range(start, stop)]
    results = simulate_many(
        [r[0] for r in runs],
        hops=spec.hops,
        control=[
            [run[1]] if spec.random_controls is None else spec.run_controls(i)
            for i, run in enumerate(runs, start)
        ],
        timing=spec.timing,
        control_variable=spec.control_variable,
        rtol=spec.rtol,
        method=spec.method,
        initial_foot_height_m=[r[2] for r in runs],
        threads=threads,
    )
    sampled = [name for name, _ in spec.grid] + [name for name, _ in spec.random]
    columns: dict[str, list[Any]] = {"run": [], "status": []}
    columns.update({"run_control": [], "initial_foot_height_m": []})
    columns.update({name: [] for name in sampled})
    hop_keys = list(results[0].hops) if results else []
    pieces: dict[str, list[np.ndarray]] = {k: [] for k in hop_keys}
    for i, (run, res) in enumerate(zip(runs, results, strict=True)):
        n = res.hops["hop"].size
        columns["run"].append(np.full(n, start + i, dtype=np.int64))
        columns["status"].extend([res.status] * n)
        columns["run_control"].append(np.full(n, run[1]))
        columns["initial_foot_height_m"].append(np.full(n, run[2]))
        for name in sampled:
            columns[name].append(np.full(n, run[3][name]))
        for k in hop_keys:
            pieces[k].append(res.hops[k])
    arrays: dict[str, Any] = {}
    for name, parts in columns.items():
        if name == "status":
            arrays[name] = pa.array(parts, type=pa.string())
        else:
            arrays[name] = pa.array(np.concatenate(parts) if parts else np.zeros(0))
    for k in hop_keys:
        arrays[k] = pa.array(np.concatenate(pieces[k]))
    return pa.table(arrays)


def _part(out: Path, chunk: int) -> Path:
    return out / f"part-{chunk:06d}.parquet"


def run_chunk(spec_dict: dict[str, Any], out: str, chunk: int, threads: int = 0) -> int:
    """Runs one chunk and writes its Parquet part atomically; returns the hops written. This is
    the task a Dask worker runs."""
    import pyarrow.parquet as pq

    spec = SweepSpec.from_dict(spec_dict)
    table = _chunk_table(spec, chunk, threads)
    final = _part(Path(out), chunk)
    tmp = final.with_name(f"{final.name}.tmp-{os.getpid()}")
    pq.write_table(table, tmp)
    os.replace(tmp, final)
    return int(table.num_rows)


def _prepare(spec: SweepSpec, out: Path, resume: bool) -> list[int]:
    """Creates or checks the output folder; returns the chunks still to run."""
    meta = {"digest": spec.digest(), "chunk_runs": spec.chunk_runs, "spec": spec.raw, "n_runs": spec.n_runs}
    marker = out / SPEC_FILE
    if marker.exists():
        old = json.loads(marker.read_text())
        if old.get("digest") != meta["digest"] or old.get("chunk_runs") != spec.chunk_runs:
            raise _bad("out", f"{out} holds a different sweep (spec or chunk size differs)")
        if not resume:
            raise _bad("out", f"{out} already holds this sweep; pass resume=True (--resume) to finish it")
    else:
        if out.exists() and any(out.iterdir()):
            raise _bad("out", f"{out} exists and is not a sweep output folder")
        out.mkdir(parents=True, exist_ok=True)
        marker.write_text(json.dumps(meta, indent=1, sort_keys=True))
    for stale in out.glob("*.tmp-*"):
        stale.unlink()
    return [c for c in range(spec.n_chunks) if not _part(out, c).exists()]


class _Progress:
    """A tqdm bar of hops with the rate and the ETA; silent when stderr is not a terminal or when
    `quiet`."""

    def __init__(self, total_hops: int, quiet: bool) -> None:
        from tqdm import tqdm

        self.bar = tqdm(
            total=total_hops,
            unit="hop",
            unit_scale=True,
            disable=quiet or not sys.stderr.isatty(),
            dynamic_ncols=True,
            leave=False,
        )

    def add(self, hops: int) -> None:
        self.bar.update(hops)

    def close(self) -> None:
        self.bar.close()


@dataclass(frozen=True)
class SweepReport:
    """What a sweep call did."""

    out: Path
    runs: int
    chunks_run: int
    chunks_skipped: int
    hops_written: int
    seconds: float


def run_sweep(
    spec: SweepSpec | Mapping[str, Any],
    out: str | os.PathLike[str],
    *,
    threads: int = 0,
    resume: bool = False,
    scheduler: str | None = None,
    quiet: bool = False,
    max_in_flight: int = 4,
) -> SweepReport:
    """Runs a sweep into a Parquet dataset folder (`part-NNNNNN.parquet`, one per chunk, plus
    `_spec.json`). Each chunk is written atomically, so an interrupted sweep (Ctrl-C, a killed
    process) leaves only complete parts, and `resume=True` runs the missing ones: the result has
    exactly the rows of an uninterrupted run. With `scheduler` (a Dask address such as
    `tcp://host:8786`, or a `distributed.Client`), chunks run as Dask tasks on the workers,
    at most `max_in_flight` per worker at a time."""
    spec = spec if isinstance(spec, SweepSpec) else SweepSpec.from_dict(spec)
    if isinstance(threads, bool) or not isinstance(threads, int) or threads < 0:
        raise _bad("threads", f"must be a non-negative integer, got {threads!r}")
    if scheduler is not None and threads == 0:
        threads = 1  # one thread per task: the workers' own thread count sets the parallelism
    out_path = Path(out)
    todo = _prepare(spec, out_path, resume)
    skipped = spec.n_chunks - len(todo)
    progress = _Progress(len(todo) * spec.chunk_runs * spec.hops, quiet)
    start = time.monotonic()
    written = 0
    try:
        if scheduler is None:
            for chunk in todo:
                n = run_chunk(spec.raw, str(out_path), chunk, threads)
                written += n
                progress.add(n)
        else:
            written = _run_dask(spec, out_path, todo, scheduler, threads, max_in_flight, progress)
    except InterruptedRun:
        progress.close()
        raise
    progress.close()
    return SweepReport(out_path, spec.n_runs, len(todo), skipped, written, time.monotonic() - start)


def _run_dask(
    spec: SweepSpec,
    out: Path,
    todo: list[int],
    scheduler: Any,
    threads: int,
    max_in_flight: int,
    progress: _Progress,
) -> int:
    from distributed import Client, as_completed

    client = scheduler if isinstance(scheduler, Client) else Client(scheduler)
    try:
        workers = max(len(client.scheduler_info().get("workers", {})), 1)
        limit = max_in_flight * workers
        pending = iter(todo)
        written = 0
        futures = as_completed()
        for chunk in itertools.islice(pending, limit):
            futures.add(
                client.submit(
                    run_chunk, spec.raw, str(out), chunk, threads, key=f"hopper-{spec.digest()}-{chunk}"
                )
            )
        for future in futures:
            n = future.result()
            written += n
            progress.add(n)
            nxt = next(pending, None)
            if nxt is not None:
                futures.add(
                    client.submit(
                        run_chunk, spec.raw, str(out), nxt, threads, key=f"hopper-{spec.digest()}-{nxt}"
                    )
                )
        return written
    finally:
        if not isinstance(scheduler, Client):
            client.close()


def read(out: str | os.PathLike[str]) -> Any:
    """The sweep's rows as one `pyarrow.Table`, ordered by run and hop."""
    import pyarrow.parquet as pq

    parts = sorted(Path(out).glob("part-*.parquet"))
    if not parts:
        raise FileNotFoundError(f"no sweep parts in {out}")
    table = pq.read_table(parts[0]) if len(parts) == 1 else _concat([pq.read_table(p) for p in parts])
    return table.sort_by([("run", "ascending"), ("hop", "ascending")])


def _concat(tables: list[Any]) -> Any:
    import pyarrow as pa

    return pa.concat_tables(tables)


def iter_runs(spec: SweepSpec) -> Iterator[tuple[_core.Params, float, float, dict[str, float]]]:
    """Every run of a spec, in order (for inspection; sweeps run them in chunks)."""
    for i in range(spec.n_runs):
        yield spec.run(i)
