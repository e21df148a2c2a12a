"""Analyses on top of the batch engine: actuator sizing, timing and sensitivity."""

from __future__ import annotations

import json
import subprocess
import sys

import matplotlib.image
import numpy as np
import pytest

import hopper
from hopper import analysis
from hopper.errors import ParameterError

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
    # Parameters at a bound get a one-sided difference instead of being dropped.
    for name in ("stroke_m", "heat_capacity_ratio", "polytropic_inflow", "duty_cycle"):
        assert name in e and np.isfinite(e[name]), name


def test_sensitivity_one_sided_difference_agrees_with_the_central_one() -> None:
    # The stroke can only shrink (0.15 m is its upper limit): backward difference.
    one_sided = analysis.sensitivity(PARAMS, 0.13, fields=["stroke_m"], hops=20, relative_step=0.02)
    central = analysis.sensitivity(
        PARAMS.replace(stroke_m=0.148), 0.13, fields=["stroke_m"], hops=20, relative_step=0.01
    )
    assert one_sided.elasticities[0] == pytest.approx(central.elasticities[0], rel=0.2)


@pytest.mark.parametrize(
    ("kwargs", "name"),
    [
        ({"fields": ["body_mas_kg"]}, "fields"),
        ({"fields": []}, "fields"),
        ({"fields": ["gravity_m_s2"], "relative_step": 0.0}, "relative_step"),
        ({"fields": ["gravity_m_s2"], "relative_step": 1.5}, "relative_step"),
    ],
)
def test_sensitivity_rejects_bad_fields_and_steps(kwargs, name) -> None:
    with pytest.raises(ParameterError) as err:
        analysis.sensitivity(PARAMS, 0.13, hops=5, **kwargs)
    assert err.value.name == name


def test_a_map_on_which_the_robot_never_hops_says_so() -> None:
    m = analysis.timing_map(PARAMS.replace(supply_pressure_pa=1.05e5), [0.12, 0.13], [0.0], hops=5)
    assert np.all(np.isnan(m.apex_m))
    with pytest.raises(hopper.HopperError, match="stalled at every point"):
        m.best()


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
