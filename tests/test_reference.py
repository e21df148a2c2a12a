"""The Rust simulator against an independent scipy implementation of the same model.

`reference_model.py` integrates the same equations and hybrid hop cycle with scipy's
solve_ivp (mode by mode, events located by solve_ivp); here its hop records are compared
with those of `hopper.simulate`.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from reference_model import (
    EXHAUST,
    OFF,
    SLIP_EXTENDING,
    STICK,
    SUPPLY,
    Model,
    Modes,
    energy,
    load_params,
    simulate_reference,
)

FRICTIONLESS = {"static_friction_n": 0.0, "dynamic_friction_n": 0.0, "viscous_friction_n_s_m": 0.0}
UNDAMPED = {"ground_damping_n_s_m": 0.0, "stop_damping_n_s_m": 0.0}
HEIGHTS = ("apex_foot_height_m", "apex_body_height_m")
TIMES = ("apex_time_s", "touchdown_time_s", "liftoff_time_s")


@pytest.fixture(scope="module")
def hopper():
    import hopper

    return hopper


def run_both(
    hopper, overrides, *, hops, control, timing="stroke", rtol=1e-6, ref_rtol=1e-9, method="LSODA", **options
):
    """Both simulators on one robot; `options` (the exhaust delay, the initial stroke) go to both."""
    params = hopper.Params.default()
    if overrides:
        params = params.replace(**overrides)
    res = hopper.simulate(
        params,
        hops=hops,
        control=control,
        rtol=rtol,
        timing=timing,
        initial_foot_height_m=0.05,
        record=False,
        **options,
    )
    ref = simulate_reference(
        params.to_dict(), hops, control, ref_rtol, method=method, timing=timing, **options
    )
    return res, ref


def assert_hops_agree(res, ref, *, height_tol, time_tol, pressure_rtol=1e-3, energy_tol=None):
    assert res.status == str(ref["status"])
    n = len(ref["apex_time_s"])
    assert len(res.hops["apex_time_s"]) == n
    assert n > 0
    for key in HEIGHTS:
        np.testing.assert_allclose(res.hops[key], ref[key], rtol=0, atol=height_tol, err_msg=key)
    for key in TIMES:
        np.testing.assert_allclose(res.hops[key], ref[key], rtol=0, atol=time_tol, err_msg=key)
    for key in ("pressurise_time_s", "exhaust_time_s"):
        # NaN where a hop commanded none (a closed valve), in both.
        np.testing.assert_allclose(res.hops[key], ref[key], rtol=0, atol=time_tol, err_msg=key)
    for key in ("min_stroke_m", "max_stroke_m", "apex_stroke_m"):
        np.testing.assert_allclose(res.hops[key], ref[key], rtol=0, atol=10 * height_tol, err_msg=key)
    # hopper samples the pressure on its steps; the reference locates the maxima exactly.
    np.testing.assert_allclose(res.hops["peak_pressure_pa"], ref["peak_pressure_pa"], rtol=pressure_rtol)
    np.testing.assert_allclose(res.hops["control"], ref["control"], rtol=0, atol=1e-15)
    if energy_tol is not None:
        np.testing.assert_allclose(res.hops["apex_energy_j"], ref["apex_energy_j"], rtol=0, atol=energy_tol)


# --------------------------------------------------------------------------- the reference itself


def test_preset_is_read_from_the_toml():
    p = load_params()
    assert p["leg_mass_kg"] == 1.0
    assert p["hose_flow_regime"] in ("laminar", "turbulent")
    assert load_params({"leg_mass_kg": 2.0})["leg_mass_kg"] == 2.0


def test_jacobian_matches_finite_differences():
    model = Model(None)
    off = model.off
    states = [
        np.array([-0.002, -0.3, -0.002 + off + 0.07, -1.1, 1.7e5]),
        np.array([0.1, 0.4, 0.1 + off - 0.001, 0.2, 2.2e5]),
        np.array([0.0, 1.0, off + 0.151, 1.5, 1.05e5]),
        np.array([-0.001, 0.2, -0.001 + off + 0.1, 0.5, 0.99e5]),
    ]
    for y in states:
        for valve in ("closed", SUPPLY, EXHAUST):
            for friction in (STICK, SLIP_EXTENDING, OFF):
                for ground, bottom, top in ((True, False, False), (False, True, False), (True, False, True)):
                    modes = Modes(ground, bottom, top, friction, valve)
                    jac = model.jacobian(modes, y)
                    for col in range(5):
                        h = 1e-7 * max(abs(y[col]), 1e-3)
                        plus, minus = y.copy(), y.copy()
                        plus[col] += h
                        minus[col] -= h
                        fd = (model.rhs(modes, plus) - model.rhs(modes, minus)) / (2 * h)
                        scale = np.maximum(np.maximum(np.abs(fd), np.abs(jac[:, col])), 1e-6)
                        assert np.all(np.abs(fd - jac[:, col]) < 1e-4 * scale), (modes, col, fd, jac[:, col])


def test_friction_is_an_internal_force_pair():
    model = Model(None)
    y = np.array([0.1, 0.4, 0.1 + model.off + 0.05, 0.2, 2.2e5])
    for friction in (SLIP_EXTENDING, STICK, OFF):
        d = model.rhs(Modes(False, False, False, friction, "closed"), y)
        momentum_rate = model.ml * d[1] + model.mb * d[3]
        assert momentum_rate == pytest.approx(-model.mt * model.g, abs=1e-9)


@pytest.mark.parametrize("alpha", [1.2, 1.0])
def test_reference_conserves_energy_without_dissipation(alpha):
    params = {**FRICTIONLESS, **UNDAMPED, "polytropic_chamber": alpha}
    ref = simulate_reference(params, 3, 0.0, 1e-10, timing="closed")
    assert str(ref["status"]) == "completed"
    e = ref["apex_energy_j"]
    assert np.ptp(e) < 1e-6 * abs(e[0])
    # The initial energy: at rest at 5 cm with the chamber at atmospheric pressure.
    model = Model(params)
    y0 = np.array([0.05, 0.0, 0.05 + model.off + model.L, 0.0, model.pa])
    e0 = energy(params, y0, Modes(False, False, False, OFF, "closed"))
    assert e[0] == pytest.approx(e0, abs=1e-6)


def test_energy_decreases_with_dissipation():
    ref = simulate_reference(FRICTIONLESS, 3, 0.0, 1e-8, timing="closed")
    assert np.all(np.diff(ref["apex_energy_j"]) < 0)


def test_energy_formula():
    model = Model(None)
    y = np.array([-0.001, 0.5, -0.001 + model.off + 0.152, -0.25, 1.5e5])
    modes = Modes(True, False, True, SLIP_EXTENDING, "closed")
    vol = model.v0 + model.area * 0.152
    expected = (
        0.5 * model.ml * 0.5**2
        + 0.5 * model.mb * 0.25**2
        + model.g * (model.ml * y[0] + model.mb * y[2])
        + 0.5 * model.kg * 0.001**2
        + 0.5 * model.kx * 0.002**2
        + 1.5e5 * vol / (model.alpha - 1.0)
        + model.pa * vol
    )
    assert energy(None, y, modes) == pytest.approx(expected, rel=1e-12)


# --------------------------------------------------------------------------- hopper against it


def test_default_stroke_timing_matches(hopper):
    res, ref = run_both(hopper, None, hops=4, control=0.14)
    assert_hops_agree(res, ref, height_tol=1e-4, time_tol=1e-4, energy_tol=1e-2)


def test_frictionless_closed_valve_matches(hopper):
    res, ref = run_both(hopper, FRICTIONLESS, hops=3, control=0.0, timing="closed")
    assert_hops_agree(res, ref, height_tol=1e-4, time_tol=1e-4, energy_tol=1e-2)


@pytest.mark.parametrize("alpha", [1.2, 1.0])
def test_undamped_frictionless_closed_valve_conserves_energy(hopper, alpha):
    """Also with an isothermal chamber (alpha = 1), whose gas energy takes the logarithmic form."""
    overrides = {**FRICTIONLESS, **UNDAMPED, "polytropic_chamber": alpha}
    res, ref = run_both(hopper, overrides, hops=3, control=0.0, timing="closed", rtol=1e-9, ref_rtol=1e-10)
    assert_hops_agree(res, ref, height_tol=1e-6, time_tol=1e-6, energy_tol=1e-5)
    assert np.ptp(res.hops["apex_energy_j"]) < 1e-5


@pytest.mark.parametrize("delay_s", [0.01, 0.04])
def test_an_exhaust_delay_after_lift_off_matches(hopper, delay_s):
    res, ref = run_both(hopper, None, hops=4, control=0.13, exhaust_delay_after_liftoff_s=delay_s)
    assert_hops_agree(res, ref, height_tol=1e-4, time_tol=1e-4)
    np.testing.assert_allclose(res.hops["exhaust_time_s"] - res.hops["liftoff_time_s"], delay_s, atol=1e-12)
    without, _ = run_both(hopper, None, hops=4, control=0.13)
    # The supply held open into the flight costs height: at the first apex 20 times the default
    # tolerance's apex error (2.3e-6 m, docs/solver.md) or more.
    assert without.hops["apex_foot_height_m"][0] - res.hops["apex_foot_height_m"][0] > 5e-5


def test_an_initial_stroke_matches(hopper):
    res, ref = run_both(hopper, None, hops=3, control=0.13, initial_stroke_m=0.1)
    assert_hops_agree(res, ref, height_tol=1e-4, time_tol=1e-4)
    full, _ = run_both(hopper, None, hops=3, control=0.13)
    assert abs(res.hops["apex_foot_height_m"][0] - full.hops["apex_foot_height_m"][0]) > 1e-3


def test_tight_tolerances_agree_closely(hopper):
    res, ref = run_both(hopper, None, hops=3, control=0.12, rtol=1e-10, ref_rtol=1e-10)
    assert_hops_agree(res, ref, height_tol=1e-7, time_tol=1e-7, pressure_rtol=1e-5, energy_tol=1e-5)


@pytest.mark.slow
@pytest.mark.parametrize(
    ("name", "overrides", "timing", "control"),
    [
        ("stroke-low", None, "stroke", 0.09),
        ("touchdown-duty", None, "touchdown", 0.7),
        ("touchdown-full", None, "touchdown", 1.0),
        ("pwm-exhaust", {"duty_cycle": 0.6}, "stroke", 0.12),
        ("pwm-closed", {"duty_cycle": 0.6, "pwm_off_state": "closed"}, "stroke", 0.12),
        ("turbulent-hose", {"hose_flow_regime": "turbulent"}, "stroke", 0.12),
        ("frictionless-stroke", FRICTIONLESS, "stroke", 0.12),
        ("static-only", {"dynamic_friction_n": 0.0}, "stroke", 0.12),
        ("high-friction", {"static_friction_n": 20.0, "dynamic_friction_n": 15.0}, "stroke", 0.12),
        ("no-valve-delay", {"valve_delay_s": 0.0}, "stroke", 0.12),
        ("isothermal", {"polytropic_chamber": 1.0}, "stroke", 0.12),
        ("soft-ground", {"ground_stiffness_n_m": 3000.0, "ground_damping_n_s_m": 20.0}, "stroke", 0.12),
    ],
)
def test_variants_match(hopper, name, overrides, timing, control):
    res, ref = run_both(hopper, overrides, hops=5, control=control, timing=timing)
    assert_hops_agree(res, ref, height_tol=1e-4, time_tol=1e-4)
    res, ref = run_both(hopper, overrides, hops=5, control=control, timing=timing, rtol=1e-10, ref_rtol=1e-10)
    assert_hops_agree(res, ref, height_tol=1e-7, time_tol=1e-7, pressure_rtol=1e-5)


@pytest.mark.slow
def test_long_run_matches(hopper):
    res, ref = run_both(hopper, None, hops=15, control=0.14)
    assert_hops_agree(res, ref, height_tol=1e-4, time_tol=1e-4)


@pytest.mark.slow
@pytest.mark.parametrize("method", ["Radau", "BDF"])
def test_reference_methods_agree(method):
    a = simulate_reference(None, 3, 0.14, 1e-9, method="LSODA")
    b = simulate_reference(None, 3, 0.14, 1e-9, method=method)
    for key in HEIGHTS + TIMES:
        np.testing.assert_allclose(a[key], b[key], rtol=0, atol=1e-6, err_msg=key)
    assert all(math.isfinite(v) for v in a["apex_energy_j"])
