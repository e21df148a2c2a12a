"""Writes docs/api.md, the reference of hopper's public Python API, from the docstrings.

python scripts/api_docs.py          # rewrite docs/api.md
python scripts/api_docs.py --check  # exit 1 if docs/api.md is out of date (a test runs this)
"""

from __future__ import annotations

import argparse
import importlib
import inspect
import sys
from pathlib import Path

MODULES = [
    "hopper",
    "hopper.control",
    "hopper.batch",
    "hopper.sweep",
    "hopper.analysis",
    "hopper.plot",
    "hopper.neural",
    "hopper.neural.trainer",
    "hopper.neural.lm",
    "hopper.neural.evaluate",
    "hopper.hil",
    "hopper.identify",
    "hopper.gym",
    "hopper.errors",
]
OUT = Path(__file__).resolve().parent.parent / "docs" / "api.md"


def _public(module: object) -> list[str]:
    names = getattr(module, "__all__", None)
    if names is None:
        names = [
            n
            for n, v in vars(module).items()
            if not n.startswith("_")
            and (inspect.isclass(v) or inspect.isfunction(v))
            and getattr(v, "__module__", "") == module.__name__  # type: ignore[attr-defined]
        ]
    return sorted(names)


class _Annotation:
    """Shows a postponed annotation without its quotes."""

    def __init__(self, text: str) -> None:
        self.text = text

    def __repr__(self) -> str:
        return self.text


def _bare(annotation: object) -> object:
    return _Annotation(annotation) if isinstance(annotation, str) else annotation


def _signature(obj: object) -> str:
    try:
        sig = inspect.signature(obj)  # type: ignore[arg-type]
    except (TypeError, ValueError):
        return ""
    params = [p.replace(annotation=_bare(p.annotation)) for p in sig.parameters.values()]
    return str(sig.replace(parameters=params, return_annotation=_bare(sig.return_annotation)))


def _summary(obj: object) -> str:
    doc = inspect.getdoc(obj) or ""
    return doc.split("\n\n")[0].replace("\n", " ").strip()


def _value(obj: object) -> str:
    """A value's form where it is plain data (names, numbers); else its type."""
    if isinstance(obj, (str, int, float, tuple)) and "0x" not in repr(obj):
        text = repr(obj)
        return text if len(text) <= 100 else text[:97] + "..."
    if isinstance(obj, dict):
        return f"dict of {len(obj)}: {', '.join(map(str, obj))}"
    if isinstance(obj, Path):
        return f"a path ({obj.name})"
    return type(obj).__name__


def render() -> str:
    lines = [
        "# Python API",
        "",
        "Generated from the docstrings by `python scripts/api_docs.py`; `tests/test_api_docs.py` fails",
        "when this page is out of date. Every public name has a docstring (the test checks that too).",
        "",
    ]
    for name in MODULES:
        module = importlib.import_module(name)
        lines += [f"## `{name}`", "", _summary(module), ""]
        for attr in _public(module):
            obj = getattr(module, attr)
            if inspect.ismodule(obj):
                continue
            kind = "class" if inspect.isclass(obj) else "function" if callable(obj) else "value"
            sig = _signature(obj) if kind != "value" else ""
            lines.append(f"* **`{attr}{sig}`** ({kind}): {_summary(obj) if kind != 'value' else _value(obj)}")
        lines.append("")
    return "\n".join(lines).rstrip() + "\n"


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--check", action="store_true")
    args = ap.parse_args()
    text = render()
    if args.check:
        if not OUT.exists() or OUT.read_text() != text:
            print(f"{OUT} is out of date: run python scripts/api_docs.py", file=sys.stderr)
            return 1
        return 0
    OUT.write_text(text)
    print(f"wrote {OUT}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
