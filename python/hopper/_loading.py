"""Parameter sets from a preset name or a TOML file, with `NAME=VALUE` changes (`--params`, `--set`)."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

from . import _core
from .errors import ParameterError


def load_params(spec: str, sets: Sequence[str] = ()) -> _core.Params:
    """A preset name or a TOML file, then the `NAME=VALUE` changes (numbers, or a choice's name);
    a malformed change is a `ParameterError` naming `--set`."""
    # A name with a folder or a suffix in it, or a file that exists, is a file (a missing one is a
    # FileNotFoundError naming it, not an unknown preset); a bare word is a preset.
    path = Path(spec)
    is_file = path.is_file() or "/" in spec or path.suffix != ""
    params = _core.Params.from_toml(spec) if is_file else _core.Params.preset(spec)
    changes: dict[str, float | str] = {}
    for item in sets:
        name, sep, value = item.partition("=")
        if not sep:
            raise ParameterError(f"--set expects NAME=VALUE, got {item!r}", "set")
        try:
            changes[name] = float(value)
        except ValueError:
            changes[name] = value
    return params.replace(**changes) if changes else params
