#!/usr/bin/env bash
# Builds the abi3 wheel, installs it in a fresh virtual environment whose PATH has no Rust
# toolchain, and runs the Python tests against the installed wheel (not the source tree).
set -euo pipefail
cd "$(dirname "$0")/.."
work=$(mktemp -d)
trap 'rm -rf "$work"' EXIT
python -m pip install -q "maturin>=1.7,<2"
maturin build --release --locked -q -o "$work/dist"
wheel=$(ls "$work"/dist/hopper-*.whl)
case "$wheel" in *abi3*) ;; *) echo "not an abi3 wheel: $wheel" >&2; exit 1 ;; esac
python -m venv "$work/venv"
"$work/venv/bin/python" -m pip install -q "$wheel[gym,train]" pytest pytest-timeout hypothesis scipy "distributed>=2024.1"
# No cargo, rustc or maturin on the PATH: the wheel must work on its own.
env -i HOME="$HOME" PATH="$work/venv/bin:/usr/bin:/bin" MPLBACKEND=Agg "$work/venv/bin/python" -c "
import shutil, sys, hopper
assert shutil.which('cargo') is None, 'cargo is on the PATH'
assert hopper.__file__.startswith('$work/venv'), hopper.__file__
print('wheel', hopper.__version__, 'from', hopper.__file__)"
env -i HOME="$HOME" PATH="$work/venv/bin:/usr/bin:/bin" MPLBACKEND=Agg \
    "$work/venv/bin/python" -m pytest -q -p no:cacheprovider tests
