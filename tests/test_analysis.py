"""Analyses on top of the batch engine: actuator sizing, timing and sensitivity."""

from __future__ import annotations

import json
import subprocess
import sys

import matplotlib.image
import numpy as np

import hopper
from hopper import analysis

PARAMS = hopper.Params.default()


def test_actuator_sizing_rises_with_supply_pressure() -> None:
    m = analysis.actuator_sizing(PARAMS, [2.0e5, 2.4e5, 2.8e5], [0.12, 0.13], hops=20)
    assert m.apex_m.shape == (3, 2)
    assert np.all(np.diff(m.apex_m, axis=0) > 0.02)
    assert m.best()[0] == 2.8e5


def test_timing_map_peaks_inside_the_stroke_range() -> None:
    m = analysis.timing_map(PARAMS, np.linspace(0.10, 0.145, 10), [0.0, 0.03], hops=20)
    stroke, _, apex = m.best()
    assert 0.11 <= stroke <= 0.13 and apex > 0.21
    # Pressurising at the very start of the compression gives less than the best timing.
    assert m.apex_m[-1, 0] < apex - 0.02


def test_sensitivity_ranks_the_supply_pressure_first() -> None:
    s = analysis.sensitivity(PARAMS, control=0.13, hops=20)
    assert s.names[0] == "supply_pressure_pa" and s.elasticities[0] > 1.0
    e = dict(zip(s.names, s.elasticities, strict=True))
    assert e["gravity_m_s2"] < 0 and e["valve_port_area_m2"] > 0
    assert "control_stroke_min_m" not in e
    assert "| `supply_pressure_pa` |" in s.table()


def test_cli_analyze_writes_a_plot(tmp_path) -> None:
    png = tmp_path / "s.png"
    out = subprocess.run(
        [sys.executable, "-m", "hopper.cli", "analyze", "sizing", "--plot", str(png), "--json"],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert out.returncode == 0, out.stderr
    assert json.loads(out.stdout)["best_apex_m"] > 0.2
    assert matplotlib.image.imread(png).std() > 0.05
