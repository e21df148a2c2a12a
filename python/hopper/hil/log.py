"""Run logs v1 (docs/hil.md): one telemetry row per sample and a sibling table of hops, in
Parquet or CSV by the file's extension, flushed while the run goes."""

from __future__ import annotations

import csv
import math
import signal
import threading
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any, TextIO

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

LOG_VERSION = "1"
SAMPLE_COLUMNS = ("t_s", "stroke_m", "body_height_m", "valve", "hop", "seq")
HOP_COLUMNS = (
    "index",
    "control",
    "setpoint_m",
    "measured_apex_m",
    "apex_time_s",
    "touchdown_time_s",
    "liftoff_time_s",
)
_SAMPLE_TYPES = (pa.float64(), pa.float64(), pa.float64(), pa.int8(), pa.int32(), pa.int32())
#: The integer columns of the sample and hop tables, as `read_log` returns them from either format.
_INTEGER_COLUMNS = {"valve": np.int8, "hop": np.int32, "seq": np.int32, "index": np.int32}


def hops_path(path: str | Path) -> Path:
    """The hop table beside a log: `run.parquet` -> `run.hops.parquet`."""
    p = Path(path)
    return p.with_name(f"{p.stem}.hops{p.suffix}")


class _Table:
    def __init__(self, path: Path, columns: tuple[str, ...], types: tuple[Any, ...], meta: dict[str, str]):
        self.columns = columns
        self.rows: list[tuple[Any, ...]] = []
        self.csv_file: TextIO | None = None
        self.writer: Any = None
        if path.suffix == ".csv":
            self.csv_file = path.open("w", newline="")
            self.csv = csv.writer(self.csv_file)
            self.csv.writerow(columns)
            self.csv_file.flush()
        elif path.suffix == ".parquet":
            fields = [pa.field(c, t) for c, t in zip(columns, types, strict=True)]
            self.schema = pa.schema(fields, metadata={k.encode(): v.encode() for k, v in meta.items()})
            self.writer = pq.ParquetWriter(path, self.schema)
        else:
            raise ValueError(f"log: {path} must end in .csv or .parquet")

    def add(self, row: tuple[Any, ...]) -> None:
        if self.csv_file is not None:
            self.csv.writerow(["nan" if isinstance(v, float) and math.isnan(v) else v for v in row])
            self.csv_file.flush()
        else:
            self.rows.append(row)

    def flush(self) -> None:
        if self.writer is not None and self.rows:
            cols = list(zip(*self.rows, strict=True))
            arrays = [pa.array(col, type=f.type) for col, f in zip(cols, self.schema, strict=True)]
            self.writer.write_table(pa.Table.from_arrays(arrays, schema=self.schema))
            self.rows.clear()

    def close(self) -> None:
        self.flush()
        if self.writer is not None:
            self.writer.close()
            self.writer = None
        if self.csv_file is not None:
            self.csv_file.close()
            self.csv_file = None


@contextmanager
def _ctrl_c_held() -> Iterator[None]:
    """Holds a Ctrl-C until the block is done, so that a row written is a row counted (the
    summary of an interrupted run takes its counts from the log). Only where Python's own
    handler raises `KeyboardInterrupt` in the main thread; anywhere else, the block runs as is."""
    if (
        threading.current_thread() is not threading.main_thread()
        or signal.getsignal(signal.SIGINT) is not signal.default_int_handler
    ):
        yield
        return
    held: list[int] = []
    signal.signal(signal.SIGINT, lambda signum, _frame: held.append(signum))
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, signal.default_int_handler)
    if held:
        raise KeyboardInterrupt


class RunLog:
    """Writes a run log: `sample(...)` per telemetry sample, `hop(record)` per apex. CSV is
    flushed per line; Parquet writes a row group at each hop (and on close). Use as a context
    manager so that the file is complete even when the run stops on an error."""

    def __init__(self, path: str | Path, *, source: str, params_toml: str = "") -> None:
        self.path = Path(path)
        meta = {"hopper_log_version": LOG_VERSION, "params_toml": params_toml, "source": source}
        self._samples = _Table(self.path, SAMPLE_COLUMNS, _SAMPLE_TYPES, meta)
        hop_types = (pa.int32(),) + (pa.float64(),) * (len(HOP_COLUMNS) - 1)
        self._hops = _Table(hops_path(self.path), HOP_COLUMNS, hop_types, meta)
        self.n_samples = 0
        self.n_hops = 0
        self._last_t = -math.inf

    def sample(
        self, t_s: float, stroke_m: float, body_height_m: float, valve: int, hop: int, seq: int
    ) -> bool:
        """One telemetry row; `t_s` must increase (a repeated or older time is dropped). True if
        the row was kept."""
        if not t_s > self._last_t:
            return False
        with _ctrl_c_held():
            self._last_t = t_s
            self._samples.add((t_s, stroke_m, body_height_m, valve, hop, seq))
            self.n_samples += 1
        return True

    def hop(self, record: dict[str, Any]) -> None:
        """One hop row from a record with the HOP_COLUMNS keys (missing: NaN)."""
        with _ctrl_c_held():
            self._hops.add(tuple(record.get(c, math.nan) for c in HOP_COLUMNS))
            self.n_hops += 1
            self._samples.flush()
            self._hops.flush()

    def close(self) -> None:
        self._samples.close()
        self._hops.close()

    def __enter__(self) -> RunLog:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def read_log(path: str | Path) -> tuple[dict[str, np.ndarray], dict[str, np.ndarray], dict[str, str]]:
    """A log's telemetry columns, hop columns and metadata (empty for CSV). A log without its
    hops file (a drop test's, `hopper identify --make-log --experiment drop`) has no hop
    columns."""
    p = Path(path)
    if p.suffix == ".parquet":
        samples = pq.read_table(p)
        hops_file = hops_path(p)
        hops = pq.read_table(hops_file) if hops_file.exists() else None
        meta = {k.decode(): v.decode() for k, v in (samples.schema.metadata or {}).items()}
        return (
            {c: samples[c].to_numpy() for c in samples.column_names},
            {} if hops is None else {c: hops[c].to_numpy() for c in hops.column_names},
            meta,
        )

    def load(q: Path) -> dict[str, np.ndarray]:
        if q != p and not q.exists():
            return {}
        with q.open() as f:
            rows = list(csv.reader(f))
        header, body = rows[0], rows[1:]
        columns = {c: np.array([float(r[i]) for r in body]) for i, c in enumerate(header)}
        # The integer columns as the Parquet log types them, where every value is a whole number.
        for name, kind in _INTEGER_COLUMNS.items():
            values = columns.get(name)
            if values is not None and np.all(np.isfinite(values) & (values == np.round(values))):
                columns[name] = values.astype(kind)
        return columns

    return load(p), load(hops_path(p)), {}
