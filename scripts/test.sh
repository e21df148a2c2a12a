#!/usr/bin/env bash
# Installs what the tests need and runs every test: Rust unit, integration and property tests,
# then the Python suite including the tests marked slow.
set -euo pipefail
cd "$(dirname "$0")/.."
python -m pip install -q -e ".[test,train]"
cargo test -p hopper-core --locked
python -m pytest -m "slow or not slow"
