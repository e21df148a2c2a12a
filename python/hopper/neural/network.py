"""A trained inverse-dynamics net: load, inspect and evaluate a hopper safetensors file (no torch needed)."""

from __future__ import annotations

import hashlib
import json
import os
import struct
import warnings
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from .. import _core
from .._checks import params as checked_params
from .._checks import real_array
from ..errors import HopperError, ModelFileError, ParameterError

_SHIPPED: dict[str, bytes] = _core.shipped_nets()

#: The names of the nets shipped for the `default` preset (15 tanh units, at stroke timing): "default"
#: sets the duty cycle, "default-stroke" the pressurisation stroke. They are part of the core
#: (`Mlp::shipped` in Rust); `hopper train` recreates them (docs/neural.md gives the commands).
SHIPPED_NETS: tuple[str, ...] = tuple(_SHIPPED)


def params_hash(params: _core.Params) -> str:
    """The hash stored with a net of the parameter set it was trained on (of its TOML form)."""
    checked_params(params)
    return hashlib.sha256(params.to_toml().encode()).hexdigest()[:16]


_DTYPES = {"F64": "<f8", "F32": "<f4"}  # the tensor types the core reads


def model_hash(tensors: Mapping[str, np.ndarray]) -> str:
    """The hash stored with a net of its tensors: each name, then its values as little-endian
    float64, in name order (so a float32 file and its float64 copy hash alike)."""
    digest = hashlib.sha256()
    for name in sorted(tensors):
        digest.update(name.encode())
        digest.update(np.ascontiguousarray(tensors[name], dtype="<f8").tobytes())
    return digest.hexdigest()[:16]


def _net_tensors(core: _core.Network, data: bytes) -> dict[str, np.ndarray]:
    """The tensors the net computes with (those `Network.to_bytes` writes), by name, from a
    safetensors file the core has already parsed (so the header and the offsets are sound)."""
    (length,) = struct.unpack_from("<Q", data)
    header = json.loads(data[8 : 8 + length])
    body = memoryview(data)[8 + length :]
    names = ["input_mean", "input_std", "output_mean", "output_std"]
    for i in range(len(core.layer_sizes) - 1):
        names += [f"layers.{i}.weight", f"layers.{i}.bias"]
    out = {}
    for name in names:
        begin, end = header[name]["data_offsets"]
        out[name] = np.frombuffer(body[begin:end], dtype=_DTYPES[header[name]["dtype"]])
    return out


class ModelMismatchWarning(UserWarning):
    """A net trained on another version of its preset: it loads, but may fit the robot less well."""


def _check_hashes(core: _core.Network, data: bytes) -> None:
    """Raises `ModelFileError` when the file's `model_hash` does not match its tensors (a
    corrupted or edited weight); warns (`ModelMismatchWarning`) when its `params_hash` does not
    match the preset it names (the preset changed since training). A file without a hash, or
    whose preset cannot be loaded here (a TOML file that is not there), is not checked on that
    count."""
    metadata = core.metadata
    stored = metadata.get("model_hash")
    if stored is not None:
        actual = model_hash(_net_tensors(core, data))
        if actual != stored:
            raise ModelFileError(
                f"model_hash {stored} in the metadata does not match the weights ({actual}): "
                "the file is corrupt or its tensors were changed"
            )
    stored = metadata.get("params_hash")
    preset = metadata.get("preset")
    if stored is not None and preset:
        from .._loading import load_params

        try:
            params = load_params(preset)
        except (HopperError, ValueError, OSError):
            return
        if params_hash(params) != stored:
            # The weights are intact and evaluate; they may just be less accurate for the robot
            # the preset now describes, so this warns rather than refusing the file.
            warnings.warn(
                f"params_hash {stored} does not match the preset {preset!r} ({params_hash(params)}): "
                f"the net was trained on another version of {preset!r}; retrain it (hopper train)",
                ModelMismatchWarning,
                stacklevel=3,
            )


def _column(name: str, values: Any) -> np.ndarray:
    """One input of `Network.predict` given by name: a real number or a 1-D array of them (not
    bools)."""
    try:
        column = real_array(name, values)
    except ParameterError as err:
        raise ParameterError(
            f"inputs: {name} must be an array of numbers, got {values!r:.80}", "inputs"
        ) from err
    if column.ndim > 1:
        raise ParameterError(f"inputs: {name} must be a 1-D array of numbers, got {values!r:.80}", "inputs")
    return column.reshape(-1)


def _read_model_file(path: Path) -> bytes:
    try:
        return path.read_bytes()
    except FileNotFoundError as err:
        raise ModelFileError(f"no model file at {path} (nets shipped: {list(SHIPPED_NETS)})") from err
    except IsADirectoryError as err:
        raise ModelFileError(f"{path} is a folder, not a model file (a .safetensors file)") from err
    except OSError as err:
        raise ModelFileError(f"cannot read the model file {path}: {err.strerror or err}") from err


class Network:
    """A trained net (see `docs/neural.md` for the file layout). The weights are parsed and
    evaluated by the Rust core, the same code that runs inside closed-loop sweeps; loading
    never unpickles anything."""

    def __init__(self, core: _core.Network, source: str = "<bytes>") -> None:
        self.core = core
        self.source = source

    @classmethod
    def load(cls, source: str | os.PathLike[str] = "default") -> Network:
        """Reads a weights file, or a shipped net by name: ``"default"`` (duty cycle) or
        ``"default-stroke"`` (pressurisation stroke), both for the `default` preset. A corrupt
        or foreign file, a folder or a missing file raises `ModelFileError` saying what is wrong;
        a `source` that is not a name or a path (or is empty) is a `ParameterError`."""
        if not isinstance(source, (str, os.PathLike)) or not os.fspath(source):
            raise ParameterError(
                f"source must be a shipped net's name or a weights file's path, got {source!r:.80}", "source"
            )
        if isinstance(source, str) and source in _SHIPPED:
            data, where = _SHIPPED[source], f"the shipped net {source!r}"
        else:
            path = Path(source)
            data, where = _read_model_file(path), str(path)
        try:
            core = _core.Network(data)
            _check_hashes(core, data)
        except ModelFileError as err:
            raise ModelFileError(f"{where}: {err}") from err
        return cls(core, where)

    @classmethod
    def from_bytes(cls, data: bytes) -> Network:
        """A net from the bytes of a weights file (`bytes`, `bytearray` or `memoryview`), checked
        like `load`."""
        if not isinstance(data, (bytes, bytearray, memoryview)):
            raise ParameterError(f"data must be the bytes of a weights file, got {data!r:.80}", "data")
        data = bytes(data)
        core = _core.Network(data)
        _check_hashes(core, data)
        return cls(core)

    def to_bytes(self) -> bytes:
        return self.core.to_bytes()

    def save(self, path: str | os.PathLike[str]) -> None:
        Path(path).write_bytes(self.to_bytes())

    @property
    def inputs(self) -> list[str]:
        """Names of the inputs, in order (see `hopper.neural.FEATURES`)."""
        return list(self.core.inputs)

    @property
    def control_variable(self) -> str:
        """``"stroke"`` or ``"duty"``: what the net's output controls."""
        return self.core.control_variable

    @property
    def layer_sizes(self) -> list[int]:
        return list(self.core.layer_sizes)

    @property
    def metadata(self) -> dict[str, str]:
        return dict(self.core.metadata)

    @property
    def training(self) -> dict[str, Any]:
        """The training metrics stored with the weights (empty if none)."""
        raw = self.metadata.get("training")
        return dict(json.loads(raw)) if raw else {}

    def predict(self, inputs: Any) -> np.ndarray:
        """The control for each row: `inputs` is an array of shape ``(n, n_inputs)`` (one row
        alone may be 1-D) or a mapping from input name to a 1-D array, all of one length. A
        NaN or infinite input, a wrong shape or a non-numeric value is a `ParameterError`
        naming `inputs` (and the input and row of a non-finite value)."""
        names = self.inputs
        shape = f"(n, {len(names)}) of {', '.join(names)}"
        if hasattr(inputs, "keys"):  # a dict, or a table with named columns (a DataFrame)
            missing = [name for name in names if name not in inputs]
            if missing:
                raise ParameterError(f"inputs: missing {missing} (the net takes {names})", "inputs")
            columns = [_column(name, inputs[name]) for name in names]
            lengths = {c.size for c in columns}
            if len(lengths) > 1:
                found = {name: c.size for name, c in zip(names, columns, strict=True)}
                raise ParameterError(f"inputs: the columns differ in length: {found}", "inputs")
            x = np.column_stack(columns) if columns else np.zeros((0, 0))
        else:
            try:
                x = real_array("inputs", inputs)
            except ParameterError as err:
                raise ParameterError(
                    f"inputs must be an array of real numbers of shape {shape}, got {inputs!r:.80}", "inputs"
                ) from err
            if x.ndim not in (1, 2):
                got = f"shape {x.shape}" if isinstance(inputs, np.ndarray) else f"{inputs!r:.80}"
                raise ParameterError(f"inputs must be an array of shape {shape}, got {got}", "inputs")
            if x.ndim == 1:
                x = x[None, :]
            if x.shape[1] != len(names):
                raise ParameterError(
                    f"inputs: expected {len(names)} columns ({', '.join(names)}), got shape {x.shape}",
                    "inputs",
                )
        if not np.isfinite(x).all():  # only then find the first bad cell
            row, col = (int(v) for v in np.argwhere(~np.isfinite(x))[0])
            raise ParameterError(
                f"inputs: {names[col]} is not finite at row {row} ({x[row, col]}); the net needs "
                "finite inputs",
                "inputs",
            )
        return np.asarray(self.core.predict(np.ascontiguousarray(x)))

    def __repr__(self) -> str:
        sizes = "-".join(str(n) for n in self.layer_sizes)
        return f"Network({sizes}, inputs={self.inputs}, control={self.control_variable!r}, {self.source!r})"
