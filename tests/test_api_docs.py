"""docs/api.md is generated from the docstrings and kept up to date; every public name has one."""

from __future__ import annotations

import importlib
import inspect
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / "scripts"))
import api_docs  # noqa: E402


def test_api_page_is_up_to_date() -> None:
    out = subprocess.run(
        [sys.executable, str(ROOT / "scripts" / "api_docs.py"), "--check"], capture_output=True
    )
    assert out.returncode == 0, out.stderr.decode()


def test_every_public_name_has_a_docstring() -> None:
    missing = []
    for name in api_docs.MODULES:
        module = importlib.import_module(name)
        for attr in api_docs._public(module):
            obj = getattr(module, attr)
            if (inspect.isclass(obj) or inspect.isfunction(obj)) and not inspect.getdoc(obj):
                missing.append(f"{name}.{attr}")
    assert not missing, missing
