"""Shared fixtures of the Python tests."""

from __future__ import annotations

import os

os.environ.setdefault("MPLBACKEND", "Agg")

import pytest  # noqa: E402

import hopper  # noqa: E402


@pytest.fixture
def conservative() -> hopper.Params:
    """The default robot with nothing dissipating: no friction, no contact damping."""
    return hopper.Params.default().replace(
        static_friction_n=0.0,
        dynamic_friction_n=0.0,
        viscous_friction_n_s_m=0.0,
        stop_damping_n_s_m=0.0,
        ground_damping_n_s_m=0.0,
    )
