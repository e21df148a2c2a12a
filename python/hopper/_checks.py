"""Checks of Python arguments: a value of the wrong type or out of range is a `ParameterError` naming it."""

from __future__ import annotations

import math
import numbers
import tempfile
from collections.abc import Sequence
from decimal import Decimal
from pathlib import Path
from typing import Any

import numpy as np

from . import _core
from .errors import ParameterError

#: The most threads a pool may be asked for (the core refuses more: a pool of millions would
#: take minutes to spawn).
MAX_THREADS: int = _core.MAX_THREADS


def real(name: str, value: Any, *, finite: bool = False) -> float:
    """`value` as a float: a real number (NumPy's scalars too), not a bool, a string or a list;
    with `finite`, not NaN or infinite either (otherwise the ranges are the core's to check)."""
    if isinstance(value, bool) or not isinstance(value, numbers.Real):
        raise ParameterError(f"{name} must be a real number, got {value!r}", name)
    if finite and not math.isfinite(value):
        raise ParameterError(f"{name} must be a finite number, got {value!r}", name)
    return float(value)


def integer(name: str, value: Any, minimum: int = 0, maximum: int = 2**64 - 1) -> int:
    """`value` as an int in [minimum, maximum] (NumPy integers too; not a bool or a float)."""
    if isinstance(value, bool) or not isinstance(value, numbers.Integral):
        raise ParameterError(f"{name} must be an integer, got {value!r}", name)
    if not minimum <= int(value) <= maximum:
        # The default maximum is a storage limit, not a range a user picks: named only when
        # the value is above it.
        storage = maximum >= 2**63 - 1
        if not storage:
            limits = f"lie in [{minimum}, {maximum}]"
        else:
            limits = f"be >= {minimum}" if int(value) < minimum else f"be at most {maximum}"
        raise ParameterError(f"{name} must {limits}, got {value}", name)
    return int(value)


def params(value: Any, name: str = "params") -> Any:
    """`value` if it is a `hopper.Params`, else a `ParameterError` naming it."""
    from . import _core

    if not isinstance(value, _core.Params):
        raise ParameterError(f"{name} must be a hopper.Params, got {value!r:.80}", name)
    return value


def flag(name: str, value: Any) -> bool:
    """`value` as a bool: True or False (NumPy's too), not 0, 1 or a string."""
    if not isinstance(value, (bool, np.bool_)):
        raise ParameterError(f"{name} must be True or False, got {value!r}", name)
    return bool(value)


def seed(name: str, value: Any) -> int:
    """A noise seed as the core takes it: any 64-bit integer, signed or not (in [-2^63, 2^64)),
    taken modulo 2^64, so that -1 and 2^64 - 1 are the same seed."""
    return integer(name, value, minimum=-(2**63)) % 2**64


def sensors(value: Any) -> tuple[float, float, float, float] | None:
    """The core's tuple of a `hopper.control.Sensors` (None stays None: perfect measurements)."""
    from .control import Sensors

    if value is None:
        return None
    if not isinstance(value, Sensors):
        raise ParameterError(f"sensors must be a hopper.control.Sensors or None, got {value!r}", "sensors")
    return value.as_tuple()


def real_array(name: str, value: Any) -> np.ndarray:
    """`value` (a real number or an array-like of them: NumPy's, Python's ints of any size,
    Fraction, Decimal) as a new float64 array; a bool, a complex or a non-number is a
    `ParameterError` naming it."""
    dtype = getattr(value, "dtype", None)
    if isinstance(dtype, np.dtype) and dtype.kind in "iuf":
        # The common case (a NumPy array or scalar, a pandas column), without a look at each item.
        return np.array(value, dtype=np.float64)
    raw = np.asarray(value, dtype=object)
    items = raw.reshape(-1)
    if any(isinstance(v, (bool, np.bool_)) or not isinstance(v, (numbers.Real, Decimal)) for v in items):
        raise ParameterError(f"{name} must be real numbers, got {value!r:.80}", name)
    try:
        return np.asarray(raw, dtype=np.float64)
    except (TypeError, ValueError, OverflowError) as err:
        raise ParameterError(f"{name} must be real numbers, got {value!r:.80}", name) from err


def all_finite(name: str, array: np.ndarray, *, nan: bool = False) -> np.ndarray:
    """`array` if it holds no infinity and no NaN (with `nan`, NaN is allowed: a lost reading),
    else a `ParameterError` naming it and the first bad value."""
    ok = np.isfinite(array) | (np.isnan(array) if nan else False)
    if not np.all(ok):
        flat = int(np.argmin(ok.reshape(-1)))
        index = tuple(int(i) for i in np.unravel_index(flat, array.shape))
        at = "" if array.ndim == 0 else f" at index {index[0] if array.ndim == 1 else index}"
        raise ParameterError(f"{name} must be finite, got {array.reshape(-1)[flat]}{at}", name)
    return array


def real_vector(name: str, value: Any, *, min_len: int = 0, finite: bool = False) -> np.ndarray:
    """`value` as a 1-D float64 array (see `real_array`) of at least `min_len` numbers; with
    `finite`, no NaN or infinity either; else a `ParameterError` naming it."""
    array = real_array(name, value)
    if array.ndim != 1 or array.size < min_len:
        what = (
            "a 1-D array"
            if min_len == 0
            else "a non-empty 1-D array"
            if min_len == 1
            else f"a 1-D array of at least {min_len}"
        )
        raise ParameterError(f"{name} must be {what} of numbers, got shape {array.shape}", name)
    return all_finite(name, array) if finite else array


def choice(name: str, value: Any, allowed: Sequence[str]) -> str:
    """`value` if it is one of the strings `allowed`, else a `ParameterError` naming it."""
    if not (isinstance(value, str) and value in allowed):
        raise ParameterError(
            f"{name} must be one of {', '.join(map(repr, allowed))}, got {value!r:.80}", name
        )
    return value


def writable_folder(folder: Path, name: str, label: str | None = None) -> None:
    """A `ParameterError` naming `name` (its message led by `label`, by default `name`) when no
    file can be written in `folder`: a trial file, removed at once, catches permissions and
    read-only or special file systems (/proc) alike, before the work whose result would go there."""
    try:
        with tempfile.TemporaryFile(dir=folder):
            pass
    except OSError as err:
        raise ParameterError(
            f"{label or name}: cannot write in {folder}: {err.strerror or err}", name
        ) from err
