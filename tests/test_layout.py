"""The crates' dependency rules (design card, field notes): a pure-Rust core, one nalgebra."""

from __future__ import annotations

import tomllib
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent


def _toml(path: str) -> dict:
    with open(ROOT / path, "rb") as f:
        return tomllib.load(f)


def _lock_packages() -> dict[str, list[str]]:
    versions: dict[str, list[str]] = {}
    for package in _toml("Cargo.lock")["package"]:
        versions.setdefault(package["name"], []).append(package["version"])
    return versions


def _dependencies(lock: dict, name: str) -> set[str]:
    """Every package `name` depends on in Cargo.lock, transitively."""
    by_name = {p["name"]: p for p in lock["package"]}
    seen: set[str] = set()
    todo = [name]
    while todo:
        for dep in by_name[todo.pop()].get("dependencies", []):
            dep_name = dep.split(" ")[0]
            if dep_name not in seen:
                seen.add(dep_name)
                todo.append(dep_name)
    return seen


def test_the_core_crate_has_no_python_in_it() -> None:
    """tokenizers' rule: the core builds without pyo3; every binding lives in hopper-py."""
    core = _toml("crates/hopper-core/Cargo.toml")
    declared = set(core.get("dependencies", {})) | set(core.get("dev-dependencies", {}))
    assert not declared & {"pyo3", "numpy"}, declared
    reached = _dependencies(_toml("Cargo.lock"), "hopper-core")
    assert not {d for d in reached if d.startswith("pyo3") or d == "numpy"}, reached
    assert "pyo3" in _dependencies(_toml("Cargo.lock"), "hopper-py")


def test_one_nalgebra_and_numpy_without_its_nalgebra_feature() -> None:
    """rust-numpy's nalgebra feature pins nalgebra below the core's: arrays cross by slices, so
    the lock holds one nalgebra and the binding does not turn that feature on."""
    assert len(_lock_packages()["nalgebra"]) == 1, _lock_packages()["nalgebra"]
    numpy = _toml("crates/hopper-py/Cargo.toml")["dependencies"]["numpy"]
    features = numpy.get("features", []) if isinstance(numpy, dict) else []
    assert "nalgebra" not in features
