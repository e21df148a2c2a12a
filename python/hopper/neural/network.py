"""A trained inverse-dynamics net: load, inspect and evaluate a hopper safetensors file (no torch needed)."""

from __future__ import annotations

import hashlib
import json
import os
from pathlib import Path
from typing import Any

import numpy as np

from .. import _core
from ..errors import ModelFileError

#: The net shipped for the `default` preset (3-15-1, the duty cycle at stroke timing);
#: `hopper train` recreates it (docs/neural.md gives the commands).
DEFAULT_MODEL = Path(__file__).resolve().parent.parent / "models" / "default.safetensors"


def params_hash(params: _core.Params) -> str:
    """The hash stored with a net of the parameter set it was trained on (of its TOML form)."""
    return hashlib.sha256(params.to_toml().encode()).hexdigest()[:16]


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
        or foreign file raises `ModelFileError` saying what is wrong."""
        shipped = DEFAULT_MODEL.parent / f"{source}.safetensors"
        path = (
            shipped if isinstance(source, str) and "/" not in source and shipped.is_file() else Path(source)
        )
        try:
            data = path.read_bytes()
        except FileNotFoundError as err:
            shipped_names = sorted(p.stem for p in DEFAULT_MODEL.parent.glob("*.safetensors"))
            raise ModelFileError(f"no model file at {path} (nets shipped: {shipped_names})") from err
        try:
            core = _core.Network(data)
        except ModelFileError as err:
            raise ModelFileError(f"{path}: {err}") from err
        return cls(core, str(path))

    @classmethod
    def from_bytes(cls, data: bytes) -> Network:
        return cls(_core.Network(data))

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
        """The control for each row: `inputs` is an array of shape ``(n, n_inputs)`` or a
        mapping from input name to a 1-D array."""
        if hasattr(inputs, "keys"):
            missing = [name for name in self.inputs if name not in inputs]
            if missing:
                raise ValueError(f"inputs: missing {missing} (the net takes {self.inputs})")
            x = np.column_stack([np.asarray(inputs[name], dtype=np.float64) for name in self.inputs])
        else:
            x = np.asarray(inputs, dtype=np.float64)
            if x.ndim == 1:
                x = x[None, :]
        return np.asarray(self.core.predict(np.ascontiguousarray(x)))

    def __repr__(self) -> str:
        sizes = "-".join(str(n) for n in self.layer_sizes)
        return f"Network({sizes}, inputs={self.inputs}, control={self.control_variable!r}, {self.source!r})"
