"""Run logs (format v1): reading Parquet and CSV with validation, writing, and making logs of
experiments from the simulator with the sensor models (no hardware needed)."""

from __future__ import annotations

import csv
import dataclasses
import json
import math
import os
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from .. import _core
from .._checks import params as checked_params
from .._checks import real
from .._checks import seed as checked_seed
from .._core import Params
from ..control import Sensors
from ..errors import ParameterError

LOG_VERSION = "1"
REQUIRED_COLUMNS = ("t_s", "stroke_m", "body_height_m", "valve")
VALVE_CODES = {0: "closed", 1: "supply", 2: "exhaust"}
EXPERIMENTS = ("drop", "hops")

# Ranges outside which a column is taken to be in the wrong unit (a factor of 1000 off).
_MAX_INTERVAL_S = 0.5  # a sample interval above this is milliseconds, not seconds
_MAX_STROKE_M = 5.0  # the stroke's physical range ends at 5 m (params.stroke_m)
_MAX_HEIGHT_M = 20.0  # a body 20 m above the ground is millimetres


@dataclass
class RunLog:
    """A telemetry table of one run (log format v1): one sample per row, NaN where a reading is
    missing. Read one with `read_log`, make one with `record_log`. The columns may be given as
    lists: they are stored as NumPy arrays (the readings as float64), a column that is not
    numeric is a `ParameterError` naming it; `validate` checks the values."""

    t_s: np.ndarray
    stroke_m: np.ndarray
    body_height_m: np.ndarray
    valve: np.ndarray
    metadata: dict[str, str] = field(default_factory=dict)
    source: str = ""

    def __post_init__(self) -> None:
        for name in ("t_s", "stroke_m", "body_height_m"):
            setattr(self, name, _numeric_column(name, getattr(self, name), np.float64))
        self.valve = _numeric_column("valve", self.valve, None)
        if not isinstance(self.metadata, Mapping):
            raise ParameterError(f"metadata must be a dict of str, got {self.metadata!r}", "metadata")
        self.metadata = dict(self.metadata)
        if not isinstance(self.source, str):
            raise ParameterError(f"source must be a str, got {self.source!r}", "source")

    def __len__(self) -> int:
        return int(self.t_s.size)

    @property
    def duration_s(self) -> float:
        """Time from the first to the last sample (s)."""
        return float(self.t_s[-1] - self.t_s[0]) if len(self) else 0.0

    @property
    def interval_s(self) -> float:
        """Median sample interval (s)."""
        return float(np.median(np.diff(self.t_s))) if len(self) > 1 else math.nan

    def valve_changes(self) -> tuple[np.ndarray, np.ndarray]:
        """Times and codes of the commanded valve's transitions after the first sample."""
        idx = np.flatnonzero(np.diff(self.valve)) + 1
        return self.t_s[idx], self.valve[idx].astype(np.int64)

    def params(self) -> Params | None:
        """The simulated plant's parameter set stored in the log's metadata, if any."""
        text = self.metadata.get("params_toml")
        return Params.from_toml_str(text) if text else None


def _numeric_column(name: str, values: Any, dtype: Any) -> np.ndarray:
    """A log column as a NumPy array (of `dtype`, or any real type when None); a `ParameterError`
    naming it when it is not numbers (strings, None, a bool column)."""
    try:
        array = np.asarray(values, dtype=dtype)
    except (TypeError, ValueError) as err:
        raise ParameterError(f"{name} must be an array of numbers, got {values!r:.80}", name) from err
    if values is None or array.dtype.kind not in "iuf":
        raise ParameterError(f"{name} must be an array of numbers, got {values!r:.80}", name)
    return array


def validate(log: RunLog) -> RunLog:
    """Checks a log and returns it; raises a `ParameterError` (a ValueError) naming the problem:
    no rows, a column that is not one-dimensional or not as long as `t_s`, time not strictly
    increasing, a column in the wrong unit (a factor of 1000: millimetres, milliseconds), no
    valid sample of a reading, an infinite reading, a missing or unknown valve code (0 closed,
    1 supply, 2 exhaust; a fraction is unknown). NaN readings are allowed (a missing reading)."""
    if not isinstance(log, RunLog):
        raise ParameterError(f"log must be a hopper.identify.RunLog, got {log!r:.80}", "log")
    where = f" in {log.source}" if log.source else ""
    if log.t_s.ndim != 1:
        raise ParameterError(f"t_s{where} must be one-dimensional, got shape {log.t_s.shape}", "t_s")
    n = len(log)
    if n == 0:
        raise ParameterError(f"the log{where} is empty: no samples", "t_s")
    for name in REQUIRED_COLUMNS:
        if getattr(log, name).shape != (n,):
            raise ParameterError(
                f"column {name}{where} has {getattr(log, name).shape} rows, t_s has {n}", name
            )
    t = log.t_s
    if not np.all(np.isfinite(t)):
        row = int(np.flatnonzero(~np.isfinite(t))[0])
        raise ParameterError(f"t_s{where} is missing or not finite at row {row}", "t_s")
    if n < 2:
        raise ParameterError(f"the log{where} has one sample; a fit needs a time series", "t_s")
    dt = np.diff(t)
    if np.any(dt <= 0):
        row = int(np.flatnonzero(dt <= 0)[0]) + 1
        raise ParameterError(
            f"t_s{where} is not strictly increasing: row {row} has t = {t[row]} s after {t[row - 1]} s",
            "t_s",
        )
    median_dt = float(np.median(dt))
    if median_dt > _MAX_INTERVAL_S:
        raise ParameterError(
            f"t_s{where} looks like milliseconds, not seconds: median sample interval {median_dt:g} "
            f"(a 500 Hz log has 0.002 s); divide by 1000",
            "t_s",
        )
    for name, limit, unit in (
        ("stroke_m", _MAX_STROKE_M, "stroke"),
        ("body_height_m", _MAX_HEIGHT_M, "height"),
    ):
        values = getattr(log, name)
        infinite = np.flatnonzero(np.isinf(values))
        if infinite.size:
            row = int(infinite[0])
            raise ParameterError(
                f"{name}{where} is infinite at row {row} ({values[row]}); a missing reading is NaN", name
            )
        finite = values[np.isfinite(values)]
        if finite.size == 0:
            raise ParameterError(f"{name}{where} has no valid sample (all NaN)", name)
        top = float(np.max(np.abs(finite)))
        if top > limit:
            raise ParameterError(
                f"{name}{where} looks like millimetres, not metres: |{unit}| up to {top:g} "
                f"(the physical range ends near {limit:g} m); divide by 1000",
                name,
            )
    _check_valve(np.asarray(log.valve, dtype=np.float64), where)
    return log


def _check_valve(valve: np.ndarray, where: str) -> None:
    """Raises a `ParameterError` naming the first row of a missing (NaN) or unknown valve code
    (a fraction too: the cast to int8 would truncate 1.5 to 1, and wrap 256 to 0)."""
    if valve.size and not np.all(np.isfinite(valve)):
        row = int(np.flatnonzero(~np.isfinite(valve))[0])
        raise ParameterError(
            f"valve{where} is missing at row {row}; the commanded valve must be logged", "valve"
        )
    bad_codes = [c for c in np.unique(valve) if c not in VALVE_CODES]
    if bad_codes:
        row = int(np.flatnonzero(np.isin(valve, bad_codes))[0])
        raise ParameterError(
            f"valve{where} has codes {', '.join(f'{c:g}' for c in bad_codes)} (first at row {row}); "
            "allowed 0 closed, 1 supply, 2 exhaust",
            "valve",
        )


def _float_column(table: dict[str, Any], name: str) -> np.ndarray:
    return np.asarray(table[name], dtype=np.float64)


def _from_columns(columns: dict[str, Any], metadata: dict[str, str], source: str) -> RunLog:
    missing = [c for c in REQUIRED_COLUMNS if c not in columns]
    if missing:
        raise ValueError(
            f"the log {source} lacks column(s) {', '.join(missing)}; "
            f"format v1 needs {', '.join(REQUIRED_COLUMNS)}"
        )
    valve_raw = np.asarray(columns["valve"], dtype=np.float64)
    # Checked before the cast to int8, which would wrap 256 to 0 (and truncate 1.5 to 1).
    _check_valve(valve_raw, f" in {source}")
    log = RunLog(
        t_s=_float_column(columns, "t_s"),
        stroke_m=_float_column(columns, "stroke_m"),
        body_height_m=_float_column(columns, "body_height_m"),
        valve=valve_raw.astype(np.int8),
        metadata=metadata,
        source=source,
    )
    return validate(log)


def _read_csv(path: Path) -> dict[str, list[float]]:
    """The columns of a CSV log as floats: an empty cell or NaN is a missing reading; a cell of a
    required column that is not a number, a row whose field count differs from the header's, or a
    column named twice is a `ParameterError` naming the line (other columns are read as NaN where
    they are not numbers: they are ignored)."""
    # utf-8-sig: a spreadsheet's byte-order mark would otherwise stick to the first column name.
    with path.open(newline="", encoding="utf-8-sig") as fh:
        reader = csv.reader(fh)
        header = next(reader, None)
        if header is None:
            return {}
        names = [h.strip() for h in header]
        twice = sorted({n for n in names if names.count(n) > 1})
        if twice:
            message = f"the log {path} names column(s) {', '.join(twice)} twice in its header"
            raise ParameterError(message, twice[0])
        cols: dict[str, list[float]] = {n: [] for n in names}
        for row in reader:
            if not row:
                continue
            if len(row) != len(names):
                fields = f"{len(row)} field(s), its header {len(names)}"
                message = f"the log {path}: line {reader.line_num} has {fields}"
                raise ParameterError(message, "path")
            for name, cell in zip(names, row, strict=True):
                cell = cell.strip()
                try:
                    cols[name].append(float(cell) if cell and cell.lower() != "nan" else math.nan)
                except ValueError:
                    if name in REQUIRED_COLUMNS:
                        hint = (
                            "the sample time in seconds"
                            if name == "t_s"
                            else "a number (leave a missing reading empty or NaN)"
                        )
                        raise ParameterError(
                            f"the log {path}: {name} at line {reader.line_num} is {cell!r:.40}, not {hint}",
                            name,
                        ) from None
                    cols[name].append(math.nan)
    return cols


def read_log(path: str | Path) -> RunLog:
    """Reads and validates a run log (`.parquet` or `.csv`, format v1). Bad logs raise
    ValueError naming the problem (see `validate`); a missing file raises OSError."""
    if not isinstance(path, (str, os.PathLike)):
        raise ParameterError(f"path must be a file path, got {path!r:.80}", "path")
    path = Path(path)
    if not path.is_file():
        if path.is_dir():
            raise IsADirectoryError(f"{path} is a folder, not a log file (.parquet or .csv)")
        raise FileNotFoundError(f"no log file {path}")
    suffix = path.suffix.lower()
    if suffix == ".csv":
        return _from_columns(dict(_read_csv(path)), {}, str(path))
    if suffix in (".parquet", ".pq"):
        import pyarrow.parquet as pq

        table = pq.read_table(path)
        meta = {
            k.decode(): v.decode()
            for k, v in (table.schema.metadata or {}).items()
            if not k.decode().startswith(("ARROW", "pandas"))
        }
        columns = {name: table.column(name).to_numpy(zero_copy_only=False) for name in table.column_names}
        return _from_columns(columns, meta, str(path))
    raise ValueError(f"log {path}: unknown format {suffix!r}; use .parquet or .csv")


def write_log(log: RunLog, path: str | Path, extra: dict[str, np.ndarray] | None = None) -> Path:
    """Writes a log in format v1 (`.parquet` with its metadata, or `.csv`); `extra` columns
    (e.g. `hop`: a mapping of new column names, not the standard ones, to one value a sample)
    are appended."""
    if not isinstance(log, RunLog):
        raise ParameterError(f"log must be a hopper.identify.RunLog, got {log!r:.80}", "log")
    if not isinstance(path, (str, os.PathLike)):
        raise ParameterError(f"path must be a file path, got {path!r:.80}", "path")
    path = Path(path)
    if extra is not None and not isinstance(extra, Mapping):
        raise ParameterError(f"extra must be a mapping of column name to values, got {extra!r:.80}", "extra")
    for name, values in (extra or {}).items():
        if not isinstance(name, str) or name in REQUIRED_COLUMNS:
            message = (
                f"extra column {name!r} is not a new column name (the standard ones are {REQUIRED_COLUMNS})"
            )
            raise ParameterError(message, "extra")
        if np.shape(values) != (len(log),):
            message = f"extra column {name!r} must hold {len(log)} values, got shape {np.shape(values)}"
            raise ParameterError(message, "extra")
    columns: dict[str, np.ndarray] = {
        "t_s": log.t_s,
        "stroke_m": log.stroke_m,
        "body_height_m": log.body_height_m,
        "valve": log.valve.astype(np.int8),
        **(extra or {}),
    }
    if path.suffix.lower() == ".csv":
        # Each column formatted by its dtype: floats (NaN too) in full, integers and booleans as
        # integers, anything else as text.
        text = [_csv_column(np.asarray(values)) for values in columns.values()]
        with path.open("w", newline="") as fh:
            writer = csv.writer(fh)
            writer.writerow(list(columns))
            for row in zip(*text, strict=True):
                writer.writerow(row)
        return path
    if path.suffix.lower() not in (".parquet", ".pq"):
        raise ValueError(f"log {path}: unknown format {path.suffix!r}; use .parquet or .csv")
    import pyarrow as pa
    import pyarrow.parquet as pq

    meta = {"hopper_log_version": LOG_VERSION, **log.metadata}
    table = pa.table(columns).replace_schema_metadata({k: str(v) for k, v in meta.items()})
    pq.write_table(table, path)
    return path


def _csv_column(values: np.ndarray) -> list[str]:
    """A column's CSV cells, by its dtype kind."""
    kind = values.dtype.kind
    if kind == "f":
        return [repr(float(v)) for v in values]
    if kind in "iub":
        return [str(int(v)) for v in values]
    return [str(v) for v in values]


def _write_hops(hops: dict[str, Any], log: RunLog, path: Path, offset_m: float) -> None:
    """The per-hop sibling file (`run.hops.parquet` / `.csv`) of an open-loop experiment."""
    n = len(hops["index"])
    apex = np.full(n, math.nan)
    apex_t = np.full(n, math.nan)
    foot = log.body_height_m - offset_m - log.stroke_m
    lift = np.asarray(hops["liftoff_time_s"], dtype=np.float64)
    for i in range(n):
        end = float(hops["touchdown_time_s"][i + 1]) if i + 1 < n else math.inf
        sel = (log.t_s > lift[i]) & (log.t_s < end) & np.isfinite(foot)
        if np.isfinite(lift[i]) and sel.any():
            k = int(np.flatnonzero(sel)[np.argmax(foot[sel])])
            apex[i], apex_t[i] = foot[k], log.t_s[k]
    table = {
        "index": np.asarray(hops["index"], dtype=np.int64),
        "control": np.asarray(hops["control"], dtype=np.float64),
        "setpoint_m": np.full(n, math.nan),
        "measured_apex_m": apex,
        "apex_time_s": apex_t,
        "touchdown_time_s": np.asarray(hops["touchdown_time_s"], dtype=np.float64),
        "liftoff_time_s": lift,
    }
    suffix = path.suffix
    sibling = path.with_name(path.name[: -len(suffix)] + ".hops" + suffix)
    if suffix.lower() == ".csv":
        with sibling.open("w", newline="") as fh:
            writer = csv.writer(fh)
            writer.writerow(list(table))
            for index, *row in zip(*table.values(), strict=True):
                writer.writerow([int(index), *(repr(float(v)) for v in row)])
    else:
        import pyarrow as pa
        import pyarrow.parquet as pq

        pq.write_table(pa.table(table), sibling)


def _controls(controls: Any) -> list[float]:
    """`record_log`'s per-hop strokes: None (0.13 m), one number, or a non-empty list of finite numbers."""
    if controls is None:
        return [0.13]
    if isinstance(controls, np.ndarray):
        controls = controls.reshape(-1).tolist()
    elif isinstance(controls, (str, bytes)) or not isinstance(controls, Sequence):
        controls = [controls]
    values = [real("controls", v, finite=True) for v in controls]
    if not values:
        raise ParameterError("controls must hold at least one stroke (m), got an empty list", "controls")
    return values


def record_log(
    params: Params,
    experiment: str = "drop",
    seed: int = 0,
    path: str | Path | None = None,
    *,
    duration_s: float = 5.0,
    height_m: float = 0.3,
    controls: list[float] | None = None,
    sensors: Sensors | None = None,
    dropout: float = 0.0,
) -> RunLog:
    """A log of an experiment on the simulated robot, as the device would write it: a control
    loop at the IR rate (500 Hz) reads the encoder (quantised) and the IR (noise, low-pass),
    commands the valve on its ticks and logs the command. `experiment` is "drop" (valve closed,
    released at rest with the foot at `height_m`) or "hops" (open-loop stroke timing from
    standing, one `controls` value per hop, the last repeating; default 0.13 m). `dropout` is
    the fraction of readings lost (NaN, drawn from `seed`, an integer in [-2^63, 2^64) taken
    modulo 2^64 as by `hopper.simulate`). Written to `path` (with the `.hops` sibling for
    hops) if given; use it to try `hopper identify` without hardware. A bad argument is a
    `ParameterError` naming it."""
    checked_params(params)
    if not isinstance(experiment, str) or experiment not in EXPERIMENTS:
        raise ParameterError(
            f"experiment must be one of {list(EXPERIMENTS)}, got {experiment!r}", "experiment"
        )
    core_seed = checked_seed("seed", seed)  # as `hopper.simulate` takes it
    if path is not None and not isinstance(path, (str, os.PathLike)):
        raise ParameterError(f"path must be a file path or None, got {path!r:.80}", "path")
    duration_s = real("duration_s", duration_s)
    height_m = real("height_m", height_m)
    if experiment == "drop":
        from .segments import MIN_FLIGHT_M

        if not height_m >= 2 * MIN_FLIGHT_M:
            # Lower, the start cannot be told from standing and the fit would not move.
            raise ParameterError(
                f"height_m: a drop must start with the foot at least {2 * MIN_FLIGHT_M:g} m up "
                f"(to be told from standing), got {height_m:g}",
                "height_m",
            )
    dropout = real("dropout", dropout)
    if not 0.0 <= dropout < 1.0:
        raise ParameterError(f"dropout must lie in [0, 1), got {dropout}", "dropout")
    control_list = _controls(controls)
    outside = [v for v in control_list if not 0.0 <= v <= params.stroke_m]
    if outside:
        # A trigger below 0 never fires (a log that only exhausts), one above the stroke at once.
        raise ParameterError(
            f"controls: each is the stroke (m) at which the supply opens, in [0, {params.stroke_m:g}] "
            f"(the parameter set's stroke_m), got {outside[0]:g}",
            "controls",
        )
    if sensors is None:
        sensors = Sensors()
    elif not isinstance(sensors, Sensors):
        raise ParameterError(
            f"sensors must be a hopper.control.Sensors or None, got {sensors!r:.80}", "sensors"
        )
    raw = _core.record_experiment(
        params,
        experiment,
        duration_s=duration_s,
        height_m=height_m,
        controls=control_list,
        sensors=sensors.as_tuple(),
        seed=core_seed,
    )
    stroke = np.array(raw["stroke_m"], dtype=np.float64)
    body = np.array(raw["body_height_m"], dtype=np.float64)
    if dropout > 0.0:
        rng = np.random.default_rng(core_seed + 0x5EED)
        stroke[rng.random(stroke.size) < dropout] = math.nan
        body[rng.random(body.size) < dropout] = math.nan
    # int(): a numpy integer seed is not JSON serializable.
    experiment_meta = {"experiment": experiment, "duration_s": duration_s, "seed": int(seed)}
    if experiment == "drop":
        experiment_meta["height_m"] = height_m
    else:
        experiment_meta["controls"] = control_list
    log = RunLog(
        t_s=np.asarray(raw["t_s"], dtype=np.float64),
        stroke_m=stroke,
        body_height_m=body,
        valve=np.asarray(raw["valve"], dtype=np.int8),
        metadata={
            "params_toml": params.to_toml(),
            "source": "sim",
            "experiment": json.dumps(experiment_meta),
            "sensors": json.dumps(dataclasses.asdict(sensors)),
        },
        source="sim",
    )
    if path is not None:
        path = Path(path)
        write_log(log, path, extra={"hop": np.asarray(raw["hop"], dtype=np.int64)})
        if experiment == "hops":
            _write_hops(raw["hops"], log, path, float(params.body_cog_offset_m))
        log.source = str(path)
    return log
