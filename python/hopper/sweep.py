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

import dataclasses
import hashlib
import itertools
import json
import math
import os
import sys
import time
import tomllib
import uuid
from collections import Counter
from collections.abc import Iterator, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from . import _core
from ._checks import MAX_THREADS, flag, integer, real
from ._loading import load_params
from .batch import simulate_many
from .errors import HopperError, InterruptedRun, ParameterError
from .simulate import METHODS, TIMINGS

SPEC_FILE = "_spec.json"
#: Hops one run may ask for, and hops one chunk may hold (a chunk's rows are in memory at once:
#: about 150 bytes a hop).
MAX_HOPS_PER_RUN = 10_000_000
MAX_CHUNK_HOPS = 20_000_000
#: The most Parquet parts a sweep writes (a folder of more is unwieldy, and checking which are
#: done takes seconds a million).
MAX_CHUNKS = 1_000_000
#: The highest release height `simulate` accepts (m).
MAX_INITIAL_HEIGHT_M = 100.0
#: How long a sweep waits for a Dask scheduler to answer.
CONNECT_TIMEOUT = "10s"
DISTRIBUTIONS = ("uniform", "normal", "loguniform", "relative")
#: The parameters each distribution takes.
_DIST_KEYS = {
    "uniform": ("low", "high"),
    "loguniform": ("low", "high"),
    "normal": ("mean", "std"),
    "relative": ("width",),
}
_FIELDS = {f["name"]: f for f in _core.param_fields()}


def _bad(name: str, message: str) -> ParameterError:
    return ParameterError(f"sweep spec: {name}: {message}", name)


def _bad_option(name: str, message: str) -> ParameterError:
    """An option of the run (`out`, `scheduler`), not a key of the spec."""
    return ParameterError(f"{name}: {message}", name)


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

    def __post_init__(self) -> None:
        """Checks the parameters the distribution uses (finite, low < high, loguniform low > 0,
        std > 0, width in (0, 1)); a bad one is a `ParameterError` naming it."""
        if not isinstance(self.dist, str) or self.dist not in DISTRIBUTIONS:
            raise ParameterError(f"dist must be one of {DISTRIBUTIONS}, got {self.dist!r}", "dist")
        for key in _DIST_KEYS[self.dist]:
            object.__setattr__(self, key, real(key, getattr(self, key), finite=True))
        if self.dist in ("uniform", "loguniform") and not self.low < self.high:
            raise ParameterError(f"low must be below high, got {self.low} and {self.high}", "low")
        if self.dist == "loguniform" and self.low <= 0:
            raise ParameterError(f"loguniform needs low > 0, got {self.low}", "low")
        if self.dist == "normal" and self.std <= 0:
            raise ParameterError(f"std must be > 0, got {self.std}", "std")
        if self.dist == "relative" and not 0 < self.width < 1:
            raise ParameterError(f"width must lie in (0, 1), got {self.width}", "width")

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

    def to_dict(self) -> dict[str, Any]:
        """The table `dist = ...` it was read from."""
        return {"dist": self.dist, **{k: getattr(self, k) for k in _DIST_KEYS[self.dist]}}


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
    #: The base parameter set, loaded once (from `base`, when not given).
    base_params: _core.Params | None = field(default=None, compare=False, repr=False)

    def __post_init__(self) -> None:
        if self.base_params is None:
            object.__setattr__(self, "base_params", _base_params(self.base))

    @staticmethod
    def from_toml(path: str | os.PathLike[str]) -> SweepSpec:
        """Reads a spec file; a relative `base` file is found next to it."""
        if not isinstance(path, (str, os.PathLike)):
            raise ParameterError(f"path must be a spec file's path, got {path!r:.80}", "path")
        with open(path, "rb") as f:
            try:
                data = tomllib.load(f)
            except tomllib.TOMLDecodeError as err:
                raise ParameterError(f"sweep spec {path}: {err}", "path") from err
        base = data.get("base", "default")
        if isinstance(base, str) and not os.path.isabs(base):
            beside = Path(path).resolve().parent / base
            if base.endswith(".toml") or beside.is_file():
                data["base"] = str(beside)
        return SweepSpec.from_dict(data)

    @staticmethod
    def from_dict(data: Mapping[str, Any], *, check_relations: bool = True) -> SweepSpec:
        """Validates everything before any work starts; a bad field is a `ParameterError` naming it.
        (`check_relations=False` skips the check of every grid point, for the tasks of a spec
        already checked.)"""
        if not isinstance(data, Mapping):
            raise ParameterError(
                f"spec must be a SweepSpec or a table (dict) of its fields, got {data!r:.80}", "spec"
            )
        known = {
            "base", "hops", "seed", "timing", "control_variable", "controls", "initial_foot_height_m",
            "grid", "random", "samples", "chunk_runs", "rtol", "random_controls", "method",
        }  # fmt: skip
        for key in data:
            if key not in known:
                raise _bad(key, f"unknown key (known: {sorted(known)})")
        base_in = data.get("base", "default")
        if isinstance(base_in, Mapping):
            # A table of parameter values: what the tasks of a cluster sweep carry, so that
            # the workers need no access to the base file.
            base = "<table>"
            try:
                params = _core.Params.default().replace(**base_in)
            except (ParameterError, TypeError) as err:
                raise _bad("base", str(err)) from err
        elif isinstance(base_in, str):
            base = base_in
            params = _base_params(base)
        else:
            raise _bad("base", f"must be a preset name or a parameter file, got {base_in!r}")
        hops = _integer(data, "hops", 10, 1, MAX_HOPS_PER_RUN)
        seed = _integer(data, "seed", 0, 0, 2**64 - 1)
        samples = _integer(data, "samples", 1, 1)
        chunk_runs = _integer(data, "chunk_runs", 256, 1)
        if hops * chunk_runs > MAX_CHUNK_HOPS:
            raise _bad(
                "chunk_runs",
                f"hops x chunk_runs = {hops * chunk_runs:,} hops in one chunk exceeds {MAX_CHUNK_HOPS:,} "
                "(one chunk is held in memory): use fewer runs per chunk",
            )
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
            low, high = random_height.support(0.0)
            if random_height.dist == "relative" or low < 0 or high > MAX_INITIAL_HEIGHT_M:
                raise _bad(
                    "initial_foot_height_m",
                    f"a height distribution must stay in [0, {MAX_INITIAL_HEIGHT_M:g}] m (not relative)",
                )
        else:
            heights = _values(data, "initial_foot_height_m", [0.0])
            if any(not 0 <= h <= MAX_INITIAL_HEIGHT_M for h in heights):
                raise _bad("initial_foot_height_m", f"heights must lie in [0, {MAX_INITIAL_HEIGHT_M:g}] m")
        rtol = _number("rtol", data.get("rtol", 1e-6))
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
            base_value = float(getattr(params, name))
            if dist.dist == "relative" and base_value == 0.0:
                raise _bad(label, "is 0 in the base: a relative spread of it is 0 for every run")
            _in_range(name, *dist.support(base_value), label)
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
            base_params=params,
        )
        if spec.n_chunks > MAX_CHUNKS:
            raise _bad(
                "samples",
                f"{spec.n_runs:,} runs in chunks of {chunk_runs:,} make {spec.n_chunks:,} parts, more than "
                f"{MAX_CHUNKS:,}: use fewer samples or grid points, or more chunk_runs",
            )
        if check_relations:
            spec._check_relations()
        return spec

    def _check_relations(self) -> None:
        """Relations between fields (static friction at least the sliding level, ...) are
        checked by building the parameter set of every grid point, with each random parameter
        at both ends of its support, alone and in pairs (a relation ties two fields), so no run
        can fail on them after the work has started."""
        base = self.base_params
        assert base is not None
        ends = [(name, dist.support(float(getattr(base, name)))) for name, dist in self.random]
        corners: list[dict[str, float]] = [{}]
        corners += [{name: v} for name, support in ends for v in support]
        for (a, sa), (b, sb) in itertools.combinations(ends, 2):
            corners += [{a: va, b: vb} for va in sa for vb in sb]
        names = [name for name, _ in self.grid]
        for point in itertools.product(*(vals for _, vals in self.grid)):
            gridded = dict(zip(names, point, strict=True))
            for corner in corners:
                try:
                    base.replace(**gridded, **corner)
                except ParameterError as err:
                    where = [f"grid.{n} = {v:g}" for n, v in gridded.items()]
                    where += [f"random.{n} = {v:g}" for n, v in corner.items()]
                    label = f"random.{next(iter(corner))}" if corner else f"grid.{names[0]}"
                    raise _bad(label, f"{', '.join(where)} gives an invalid parameter set: {err}") from err

    def to_dict(self, *, inline_base: bool = False) -> dict[str, Any]:
        """The spec as the dict `from_dict` reads (JSON-ready). With `inline_base` the base is
        the table of its parameter values rather than its name or file, as cluster tasks
        carry it."""
        assert self.base_params is not None
        out: dict[str, Any] = {
            "base": self.base_params.to_dict() if inline_base else self.base,
            "hops": self.hops,
            "seed": self.seed,
            "timing": self.timing,
            "samples": self.samples,
            "chunk_runs": self.chunk_runs,
            "rtol": self.rtol,
            "method": self.method,
        }
        if self.control_variable is not None:
            out["control_variable"] = self.control_variable
        if self.random_controls is None:
            out["controls"] = list(self.controls)
        else:
            out["random_controls"] = {"low": self.random_controls[0], "high": self.random_controls[1]}
        if self.random_initial_height is None:
            out["initial_foot_height_m"] = list(self.initial_foot_height_m)
        else:
            out["initial_foot_height_m"] = self.random_initial_height.to_dict()
        out["grid"] = {name: list(vals) for name, vals in self.grid}
        out["random"] = {name: dist.to_dict() for name, dist in self.random}
        return out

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
        """A stable hash of what determines the results and the hopper version: the base's
        parameter values (not its file's name), not the chunk size."""
        key = {k: v for k, v in self.to_dict(inline_base=True).items() if k != "chunk_runs"}
        text = json.dumps({"spec": key, "version": _core.__version__}, sort_keys=True)
        return hashlib.sha256(text.encode()).hexdigest()[:16]

    def run(self, index: int) -> tuple[_core.Params, float, float, dict[str, float]]:
        """Run `index`: its parameters, control (NaN with `random_controls`: see
        `run_controls`), initial height and the sampled values. `index` lies in [0, n_runs)."""
        index = self._index(index)
        rest, sample = divmod(index, self.samples)
        rest, h_index = divmod(rest, len(self.initial_foot_height_m))
        g_index, c_index = divmod(rest, len(self.controls))
        values: dict[str, float] = {}
        for name, vals in reversed(self.grid):
            g_index, k = divmod(g_index, len(vals))
            values[name] = vals[k]
        base = self.base_params
        assert base is not None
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

    def _index(self, index: Any) -> int:
        """A run's index, checked: an integer in [0, n_runs)."""
        return integer("index", index, 0, self.n_runs - 1)

    def _rng(self, index: int) -> np.random.Generator:
        return np.random.Generator(np.random.Philox(key=[self.seed, index]))

    def run_controls(self, index: int) -> list[float]:
        """The per-hop controls of run `index`: its fixed control, or with `random_controls` one
        uniform draw per hop from the run's own stream (independent of the parameter draws).
        `index` lies in [0, n_runs)."""
        index = self._index(index)
        if self.random_controls is None:
            return [self.run(index)[1]]
        low, high = self.random_controls
        rng = np.random.Generator(np.random.Philox(key=[self.seed, index]).jumped())
        return [float(v) for v in rng.uniform(low, high, self.hops)]


def _base_params(base: str) -> _core.Params:
    """The base preset or file, read anew (a file edited between two sweeps is seen)."""
    try:
        return load_params(base)
    except (ParameterError, OSError) as err:  # a bad preset or file, or one that cannot be read
        raise _bad("base", str(err)) from err


def _integer(data: Mapping[str, Any], name: str, default: int, minimum: int, maximum: int = 2**63 - 1) -> int:
    try:
        return integer(name, data.get(name, default), minimum, maximum)
    except ParameterError as err:
        raise _bad(name, str(err)) from None


def _number(label: str, value: Any) -> float:
    """A finite real number (a string, a bool or a list is a mistake, not a number)."""
    try:
        return real(label, value, finite=True)
    except ParameterError as err:
        raise _bad(label, str(err)) from None


def _values(data: Mapping[str, Any], name: str, default: Any, label: str | None = None) -> tuple[float, ...]:
    label = label or name
    raw = data.get(name, default)
    if isinstance(raw, (int, float)) and not isinstance(raw, bool):
        raw = [raw]
    if not isinstance(raw, (list, tuple)) or not raw:
        raise _bad(label, "must be a non-empty list of numbers")
    values = tuple(_number(label, v) for v in raw)
    twice = sorted(v for v, n in Counter(values).items() if n > 1)
    if twice:
        # The runs are deterministic: a value listed twice would only run the same runs again.
        raise _bad(label, f"lists {', '.join(f'{v:g}' for v in twice)} more than once")
    return values


def _random_controls(d: Any) -> tuple[float, float] | None:
    if d is None:
        return None
    if not isinstance(d, Mapping) or set(d) != {"low", "high"}:
        raise _bad("random_controls", "must be a table {low = .., high = ..}")
    low, high = _number("random_controls", d["low"]), _number("random_controls", d["high"])
    if not low < high:
        raise _bad("random_controls", f"need finite low < high, got {low} and {high}")
    return low, high


def _distribution(label: str, d: Any) -> Distribution:
    if not isinstance(d, Mapping) or d.get("dist") not in DISTRIBUTIONS:
        raise _bad(label, f"needs dist = one of {DISTRIBUTIONS}")
    keys = _DIST_KEYS[d["dist"]]
    extra = set(d) - {"dist", *keys}
    if extra:
        raise _bad(label, f"unknown keys {sorted(extra)} for {d['dist']}")
    missing = [k for k in keys if k not in d]
    if missing:
        raise _bad(label, f"{d['dist']} needs {keys}")
    args = {k: _number(f"{label}.{k}", d[k]) for k in keys}
    try:
        return Distribution(dist=str(d["dist"]), **args)
    except ParameterError as err:  # the distribution's own checks, in one place
        raise _bad(label, str(err)) from None


def _chunk_runs(spec: SweepSpec, chunk: int) -> range:
    start = chunk * spec.chunk_runs
    return range(start, min(start + spec.chunk_runs, spec.n_runs))


def _chunk_table(spec: SweepSpec, chunk: int, threads: int) -> Any:
    """The rows of one chunk: one per hop, and one with `hop = -1` and NaN measurements for a
    run that finished no hop (it stalled or failed before its first apex), so every run has a
    row with its status and error."""
    import pyarrow as pa

    indices = _chunk_runs(spec, chunk)
    runs = [spec.run(i) for i in indices]
    results = simulate_many(
        [r[0] for r in runs],
        hops=spec.hops,
        control=[
            [run[1]] if spec.random_controls is None else spec.run_controls(i)
            for i, run in zip(indices, runs, strict=True)
        ],
        timing=spec.timing,
        control_variable=spec.control_variable,
        rtol=spec.rtol,
        method=spec.method,
        initial_foot_height_m=[r[2] for r in runs],
        threads=threads,
    )
    sampled = [name for name, _ in spec.grid] + [name for name, _ in spec.random]
    columns: dict[str, list[Any]] = {"run": [], "status": [], "error": []}
    columns.update({"run_control": [], "initial_foot_height_m": []})
    columns.update({name: [] for name in sampled})
    hop_keys = list(results[0].hops) if results else []
    pieces: dict[str, list[np.ndarray]] = {k: [] for k in hop_keys}
    for index, run, res in zip(indices, runs, results, strict=True):
        hops = res.hops
        if hops["hop"].size == 0:
            hops = {k: np.full(1, -1 if v.dtype.kind == "i" else np.nan, v.dtype) for k, v in hops.items()}
        n = hops["hop"].size
        columns["run"].append(np.full(n, index, dtype=np.int64))
        columns["status"].extend([res.status] * n)
        columns["error"].extend([res.error] * n)
        columns["run_control"].append(np.full(n, run[1]))
        columns["initial_foot_height_m"].append(np.full(n, run[2]))
        for name in sampled:
            columns[name].append(np.full(n, run[3][name]))
        for k in hop_keys:
            pieces[k].append(hops[k])
    arrays: dict[str, Any] = {}
    for name, parts in columns.items():
        if name in ("status", "error"):
            arrays[name] = pa.array(parts, type=pa.string())
        else:
            arrays[name] = pa.array(np.concatenate(parts) if parts else np.zeros(0))
    for k in hop_keys:
        arrays[k] = pa.array(np.concatenate(pieces[k]))
    return pa.table(arrays)


def _part(out: Path, chunk: int) -> Path:
    return out / f"part-{chunk:06d}.parquet"


def run_chunk(spec_dict: dict[str, Any], out: str, chunk: int, threads: int = 0) -> int:
    """Runs one chunk of the spec `SweepSpec.to_dict(inline_base=True)` and writes its Parquet
    part atomically; returns the hops written (not counting the row of a run that finished
    none). This is the task a Dask worker runs. `chunk` lies in [0, n_chunks)."""
    spec = SweepSpec.from_dict(spec_dict, check_relations=False)
    out_path = _folder("out", out)
    chunk = integer("chunk", chunk, 0, spec.n_chunks - 1)
    return _write_chunk(spec, out_path, chunk, threads)


def _folder(name: str, value: Any) -> Path:
    """A folder argument: a str or a path (not None, a number, ...)."""
    if not isinstance(value, (str, os.PathLike)):
        raise ParameterError(f"{name} must be a folder path, got {value!r:.80}", name)
    return Path(value)


def _temporary(final: Path) -> Path:
    """Where `final` is written before its rename: whole or not at all (`_prepare` removes the
    leftovers of a crash). Hidden: dataset readers (pyarrow, polars) skip names that start with
    a dot, so a part being written is never read as data."""
    return final.with_name(f".{final.name}.tmp-{os.getpid()}")


def _write_chunk(spec: SweepSpec, out: Path, chunk: int, threads: int) -> int:
    import pyarrow.parquet as pq

    runs = _chunk_runs(spec, chunk)
    # Each part says where it came from, should it be copied away from its folder's _spec.json.
    provenance = {
        "hopper.version": _core.__version__,
        "hopper.sweep_digest": spec.digest(),
        "hopper.chunk": str(chunk),
        "hopper.runs": f"{runs.start}-{runs.stop - 1}",
    }
    table = _chunk_table(spec, chunk, threads)
    table = table.replace_schema_metadata({**(table.schema.metadata or {}), **provenance})
    final = _part(out, chunk)
    tmp = _temporary(final)
    try:
        pq.write_table(table, tmp)
        os.replace(tmp, final)
    finally:
        tmp.unlink(missing_ok=True)  # a write stopped by Ctrl-C leaves nothing behind
    return int(np.count_nonzero(table.column("hop").to_numpy() >= 0))


def _prepare(spec: SweepSpec, out: Path, resume: bool) -> list[int]:
    """Creates or checks the output folder; returns the chunks still to run."""
    meta = {
        "digest": spec.digest(),
        "chunk_runs": spec.chunk_runs,
        "spec": spec.to_dict(),
        "base_params": spec.base_params.to_dict() if spec.base_params is not None else None,
        "n_runs": spec.n_runs,
    }
    marker = out / SPEC_FILE
    try:
        found = marker.exists()
        if found:
            try:
                old = json.loads(marker.read_text())
            except ValueError as err:
                raise _bad_option("out", f"{out}: its {SPEC_FILE} is not readable JSON ({err})") from err
            old_chunk = old.get("chunk_runs")
            if old.get("digest") != meta["digest"]:
                what = "its spec, base parameters or hopper version differ"
                raise _bad_option("out", f"{out} holds a different sweep ({what})")
            if old_chunk != spec.chunk_runs:
                raise _bad_option(
                    "out",
                    f"{out} holds this sweep in chunks of {old_chunk} runs, not {spec.chunk_runs}: "
                    f"resume it with chunk_runs = {old_chunk}",
                )
            if not resume:
                message = f"{out} already holds this sweep; pass resume=True (--resume) to finish it"
                raise _bad_option("out", message)
        else:
            if out.exists() and (not out.is_dir() or any(out.iterdir())):
                raise _bad_option("out", f"{out} exists and is not a sweep output folder")
            out.mkdir(parents=True, exist_ok=True)
            tmp = _temporary(marker)
            tmp.write_text(json.dumps(meta, indent=1, sort_keys=True))
            os.replace(tmp, marker)
    except OSError as err:
        raise _bad_option("out", f"cannot use the output folder {out}: {err.strerror or err}") from err
    for stale in out.glob("*.tmp-*"):  # hidden names too (pathlib's * matches a leading dot)
        stale.unlink()
    return _missing_parts(out, spec.n_chunks)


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
    at most `max_in_flight` per worker at a time. A bad argument is a `ParameterError` naming it."""
    # A SweepSpec built by hand or copied with dataclasses.replace is validated like a dict.
    if isinstance(spec, SweepSpec):
        # Validated from its values, keeping the base's name (a preset or file) for the record.
        spec = dataclasses.replace(SweepSpec.from_dict(spec.to_dict(inline_base=True)), base=spec.base)
    else:
        spec = SweepSpec.from_dict(spec)
    out_path = _folder("out", out)
    threads = _integer({"threads": threads}, "threads", 0, 0, MAX_THREADS)
    max_in_flight = _integer({"max_in_flight": max_in_flight}, "max_in_flight", 1, 1)
    resume = flag("resume", resume)
    quiet = flag("quiet", quiet)
    if scheduler is not None and threads == 0:
        threads = 1  # one thread per task: the workers' own thread count sets the parallelism
    # Everything that can fail before the work (the options, the cluster) fails before the
    # folder is made, so a corrected call starts afresh instead of needing --resume.
    client, own_client = (None, False) if scheduler is None else _connect(scheduler)
    try:
        todo = _prepare(spec, out_path, resume)
    except BaseException:
        if own_client and client is not None:
            client.close()
        raise
    skipped = spec.n_chunks - len(todo)
    progress = _Progress(sum(len(_chunk_runs(spec, c)) for c in todo) * spec.hops, quiet)
    start = time.monotonic()
    written = 0
    try:
        if scheduler is None:
            for chunk in todo:
                n = _write_chunk(spec, out_path, chunk, threads)
                written += n
                progress.add(n)
        else:
            written = _run_dask(spec, out_path, todo, client, own_client, threads, max_in_flight, progress)
    except InterruptedRun:
        progress.close()
        raise
    progress.close()
    return SweepReport(out_path, spec.n_runs, len(todo), skipped, written, time.monotonic() - start)


def _connect(scheduler: Any) -> tuple[Any, bool]:
    """A Dask client for `scheduler` (an address, a Client or a Dask cluster) and whether this
    call owns it."""
    if isinstance(scheduler, str) and not scheduler.strip():
        raise _bad_option("scheduler", "an empty address: give a Dask address such as tcp://host:8786")
    from distributed import Client
    from distributed.deploy.cluster import Cluster

    if isinstance(scheduler, Client):
        return scheduler, False
    if not isinstance(scheduler, (str, Cluster)):
        raise _bad(
            "scheduler",
            f"must be a Dask address such as tcp://host:8786, a distributed.Client or a cluster, "
            f"got {scheduler!r:.80}",
        )
    try:
        return Client(scheduler, timeout=CONNECT_TIMEOUT), True
    except (OSError, TimeoutError) as err:
        raise _bad_option("scheduler", f"cannot reach the Dask scheduler at {scheduler}: {err}") from err


def _run_dask(
    spec: SweepSpec,
    out: Path,
    todo: list[int],
    client: Any,
    own_client: bool,
    threads: int,
    max_in_flight: int,
    progress: _Progress,
) -> int:
    from distributed import as_completed

    task = spec.to_dict(inline_base=True)
    # Dask runs a key once per cluster: the keys of this call are its own, so two sweeps of the
    # same spec into different folders (or with other chunks) never share a task.
    token = uuid.uuid4().hex[:12]

    digest = spec.digest()

    def submit(chunk: int) -> Any:
        key = f"hopper-{digest}-{token}-{chunk}"
        return client.submit(run_chunk, task, str(out), chunk, threads, key=key)

    try:
        workers = max(len(client.scheduler_info().get("workers", {})), 1)
        pending = iter(todo)
        written = 0
        futures = as_completed([submit(c) for c in itertools.islice(pending, max_in_flight * workers)])
        for future in futures:
            n = future.result()
            written += n
            progress.add(n)
            nxt = next(pending, None)
            if nxt is not None:
                futures.add(submit(nxt))
    finally:
        if own_client:
            client.close()
    missing = [c for c in todo if not _part(out, c).exists()]
    if missing:
        raise HopperError(
            f"sweep into {out}: the workers reported chunks {missing[:10]} done but their parts are not "
            "in the folder (is it on storage that every worker and this machine share?)"
        )
    return written


def read(out: str | os.PathLike[str], *, allow_partial: bool = False) -> Any:
    """The sweep's rows as one `pyarrow.Table`, ordered by run and hop.

    A sweep that is not finished (an interrupted run: parts missing that its `_spec.json`
    expects) is a `ParameterError` naming `out`, unless `allow_partial`; a folder of parts
    without its `_spec.json` is read as it is. Each part carries the hopper version and the
    sweep's digest (`hopper.version`, `hopper.sweep_digest`, with its `hopper.chunk` and
    `hopper.runs`): a part whose digest is not `_spec.json`'s (another sweep copied in) is a
    `ParameterError` naming `out`; the table keeps the version and the digest."""
    import pyarrow.parquet as pq

    folder = _folder("out", out)
    allow_partial = flag("allow_partial", allow_partial)
    if not folder.is_dir():
        raise FileNotFoundError(f"no folder {out}: give the --out folder of a sweep or a dataset")
    parts = sorted(folder.glob("part-*.parquet"))
    if not parts:
        raise FileNotFoundError(f"no sweep parts in {out}")
    spec_meta = _spec_meta(folder)
    if spec_meta is not None and not allow_partial:
        _check_finished(folder, spec_meta)
    tables = [pq.read_table(p) for p in parts]
    if spec_meta is not None:
        _check_digests(parts, tables, spec_meta["digest"])
    table = tables[0] if len(tables) == 1 else _concat(tables)
    # The parts' provenance, less what belongs to one part (its chunk and runs).
    per_part = (b"hopper.chunk", b"hopper.runs")
    meta = {k: v for k, v in (table.schema.metadata or {}).items() if k not in per_part}
    table = table.replace_schema_metadata(meta)
    return table.sort_by([("run", "ascending"), ("hop", "ascending")])


def _spec_meta(folder: Path) -> dict[str, Any] | None:
    """What `_check_finished` and `_check_digests` need of a folder's `_spec.json` (its parts'
    count and digest), or None for parts without one; a `ParameterError` naming `out` if it
    cannot be read."""
    try:
        meta = json.loads((folder / SPEC_FILE).read_text())
        n_chunks = -(-int(meta["n_runs"]) // int(meta["chunk_runs"]))
        return {"n_chunks": n_chunks, "digest": str(meta["digest"]).encode()}
    except FileNotFoundError:
        return None
    except (OSError, ValueError, KeyError, TypeError, ZeroDivisionError) as err:
        raise _bad_option("out", f"{folder}: its {SPEC_FILE} is not readable ({err})") from err


def _missing_parts(folder: Path, n_chunks: int) -> list[int]:
    """The chunks of a sweep of `n_chunks` whose part is not (yet) in `folder`."""
    return [c for c in range(n_chunks) if not _part(folder, c).exists()]


def _check_finished(folder: Path, spec_meta: dict[str, Any]) -> None:
    """A `ParameterError` naming `out` if parts that the folder's spec expects are missing."""
    n_chunks = spec_meta["n_chunks"]
    missing = _missing_parts(folder, n_chunks)
    if missing:
        raise _bad_option(
            "out",
            f"{folder} holds an unfinished sweep: {len(missing)} of {n_chunks} parts are missing "
            f"({_part(folder, missing[0]).name} first); finish it with --resume (run_sweep(..., "
            "resume=True)), or read what is there with allow_partial=True",
        )


def _check_digests(parts: list[Path], tables: list[Any], digest: bytes) -> None:
    """A `ParameterError` naming `out` if a part is of another sweep than the folder's spec
    (another digest: another spec, base or hopper version)."""
    for part, table in zip(parts, tables, strict=True):
        found = (table.schema.metadata or {}).get(b"hopper.sweep_digest")
        if found is not None and found != digest:
            raise _bad_option(
                "out",
                f"{part} is a part of another sweep (digest {found.decode()}, {SPEC_FILE} has "
                f"{digest.decode()}: another spec, base or hopper version)",
            )


def _concat(tables: list[Any]) -> Any:
    import pyarrow as pa

    return pa.concat_tables(tables)


def iter_runs(
    spec: SweepSpec | Mapping[str, Any],
) -> Iterator[tuple[_core.Params, float, float, dict[str, float]]]:
    """Every run of a spec (a `SweepSpec`, or the dict `SweepSpec.from_dict` reads), in order
    (for inspection; sweeps run them in chunks)."""
    if not isinstance(spec, SweepSpec):
        spec = SweepSpec.from_dict(spec)
    return (spec.run(i) for i in range(spec.n_runs))
