"""Analyses on top of the batch engine: actuator sizing, timing and sensitivity."""

from __future__ import annotations

import json
import subprocess
import sys
import warnings
from types import SimpleNamespace

import matplotlib.image
import numpy as np
import pytest

import hopper
from hopper import analysis
from hopper.control import PD, PID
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
    # Exhausting 30 ms after the lift-off instead of at it costs height at every trigger stroke
    # (3e-5 to 8e-5 m: above ten times the default tolerance's apex error of 2.3e-6 m).
    assert np.all(m.apex_m[:, 1] < m.apex_m[:, 0] - 2.3e-5)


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


# --- Ziegler-Nichols tuning -------------------------------------------------------------------


def test_ziegler_nichols_fits_the_step_the_actuator_applied() -> None:
    """A step beyond the actuator limit is clamped by the simulator: the process gain is per unit
    of the applied step, so the gains equal those of the step to the limit itself."""
    limit = PARAMS.control_stroke_max_m
    beyond = analysis.ziegler_nichols(PARAMS, 0.2, 0.13, 0.2)
    at_limit = analysis.ziegler_nichols(PARAMS, 0.2, 0.13, limit)
    assert beyond.gain == pytest.approx(at_limit.gain) and beyond.gain < -1.5
    assert beyond.pd == at_limit.pd and beyond.pid == at_limit.pid
    # The gain is the apex change over the applied control change.
    res = hopper.simulate(PARAMS, hops=25, control=[0.13] * 10 + [0.2] * 15)
    y = res.hops["apex_foot_height_m"]
    assert res.hops["control"][10] == limit
    assert beyond.gain == pytest.approx((np.median(y[-3:]) - y[9]) / (limit - 0.13))
    # A start beyond the limit starts the controllers from the applied control.
    low = analysis.ziegler_nichols(PARAMS, 0.2, 0.10, 0.14)
    assert low.pd.initial == low.p.initial == low.pid.initial == PARAMS.control_stroke_min_m


@pytest.mark.parametrize(
    ("kwargs", "name"),
    [
        ({"u1": 0.13}, "u1"),  # no step
        ({"u0": 0.12, "u1": 0.11}, "u1"),  # both clamped to the lower limit: no applied step
        ({"u0": 0.12, "u1": 0.121}, "u1"),  # moves the apex less than the drift before the step
        ({"u1": float("nan")}, "u1"),
        ({"u0": float("inf")}, "u0"),
        ({"setpoint_m": float("nan")}, "setpoint_m"),
        ({"setpoint_m": 0.0}, "setpoint_m"),
        ({"step_hop": 0}, "step_hop"),
        ({"step_hop": 25}, "step_hop"),
        ({"step_hop": 23}, "step_hop"),  # fewer than three hops after the step
        ({"step_hop": 2.5}, "step_hop"),
        ({"hops": 3, "step_hop": 1}, "hops"),
        ({"hops": 13}, "hops"),  # the response has not settled by the last hop
        ({"control_variable": "duty", "u0": 0.5, "u1": 0.0}, "u1"),  # the robot stalls at u1
    ],
)
def test_ziegler_nichols_rejects_steps_it_cannot_fit(kwargs, name) -> None:
    args = {"setpoint_m": 0.2, "u0": 0.13, "u1": 0.14, **kwargs}
    with pytest.raises(ParameterError) as err:
        analysis.ziegler_nichols(PARAMS, **args)
    assert err.value.name == name


# --- the fewest-hops lower bound --------------------------------------------------------------


@pytest.fixture(scope="module")
def duty_map() -> analysis.OneHopMap:
    return analysis.one_hop_map(PARAMS, np.linspace(0.0, 0.3, 7), np.linspace(0.0, 1.0, 6), "duty")


def _hits_band(hop_map: analysis.OneHopMap, start_m: float, lo_m: float, hi_m: float) -> bool:
    reach_lo, reach_hi = hop_map.reachable(start_m)
    return reach_lo <= hi_m and reach_hi >= lo_m


def test_fewest_hops_accepts_the_edges_of_the_map(duty_map) -> None:
    band_lo, band_hi = 0.19, 0.21  # 0.2 m +- max(5 %, 1 cm)
    # From the top edge one hop lands in the band; from the bottom edge none does, but one hop
    # reaches a height (the map interpolated) from which the next lands in it.
    assert _hits_band(duty_map, 0.3, band_lo, band_hi)
    assert not _hits_band(duty_map, 0.0, band_lo, band_hi)
    lo, hi = duty_map.reachable(0.0)
    via = [h for h in np.linspace(lo, hi, 101) if _hits_band(duty_map, h, band_lo, band_hi)]
    assert via, "two hops suffice"
    assert analysis.fewest_hops(duty_map, 0.0, 0.2) == 2
    assert analysis.fewest_hops(duty_map, 0.3, 0.2) == 1
    assert analysis.fewest_hops(duty_map, 0.0, 5.0) is None  # above anything reachable


@pytest.mark.parametrize(
    ("args", "kwargs", "name"),
    [
        ((float("nan"), 0.2), {}, "start_m"),
        ((0.0, float("nan")), {}, "target_m"),
        ((-1.0, 0.2), {}, "start_m"),  # below the map: not extrapolated
        ((10.0, 0.2), {}, "start_m"),  # above the map
        ((0.0, 0.0), {}, "target_m"),
        ((0.0, 0.2), {"max_hops": 0}, "max_hops"),
        ((0.0, 0.2), {"band": (0.05, 0.01)}, "band"),  # not a Band (a Band checks its widths)
    ],
)
def test_fewest_hops_rejects_values_outside_the_map(duty_map, args, kwargs, name) -> None:
    with pytest.raises(ParameterError) as err:
        analysis.fewest_hops(duty_map, *args, **kwargs)
    assert err.value.name == name


def test_fewest_hops_does_not_extrapolate_a_map_too_small_for_the_bound() -> None:
    small = analysis.one_hop_map(PARAMS, np.linspace(0.0, 0.1, 3), np.linspace(0.0, 1.0, 6), "duty")
    assert analysis.fewest_hops(small, 0.0, 0.05) == 1  # reached before leaving the map
    with pytest.raises(ParameterError, match="extend heights_m") as err:
        analysis.fewest_hops(small, 0.0, 0.2)
    assert err.value.name == "hop_map"


def test_fewest_hops_uses_the_settling_band_the_wider_of_its_two_widths() -> None:
    # Every hop reaches [0.091, 0.092] m: within 1 cm of 0.1 m (the band there, wider than 5 %),
    # not within 5 % of it; at 0.3 m the 5 % (1.5 cm) is the wider one.
    low = analysis.OneHopMap([0.05, 0.15], [0.0, 1.0], [[0.091, 0.092], [0.091, 0.092]], "duty")
    assert analysis.fewest_hops(low, 0.06, 0.1) == 1
    assert analysis.fewest_hops(low, 0.06, 0.1, band=analysis.Band(0.05, 0.005)) is None
    high = analysis.OneHopMap([0.25, 0.35], [0.0, 1.0], [[0.2851, 0.2852], [0.2851, 0.2852]], "duty")
    assert analysis.fewest_hops(high, 0.3, 0.3) == 1
    assert analysis.fewest_hops(high, 0.3, 0.3, band=analysis.Band(0.04, 0.01)) is None


def test_perturbed_friction_keeps_static_at_or_above_sliding_at_wide_spreads() -> None:
    # +-30 % of the default's 4 N static and 3 N sliding friction overlap: the sliding level is
    # capped at the static one instead of drawing an invalid set.
    robots = analysis.perturbed(PARAMS, 200, 0.3)
    static = np.array([r.static_friction_n for r in robots])
    sliding = np.array([r.dynamic_friction_n for r in robots])
    assert (sliding <= static).all() and (sliding == static).any()
    assert sliding.min() < 0.75 * 3.0 and static.max() > 1.25 * 4.0  # the whole spread is drawn


# --- the closed-loop Monte-Carlo --------------------------------------------------------------

PID_DUTY = {"PID": (PID(setpoint=0.15, kp=3.0, ki=2.0, initial=0.5), "duty")}


def test_monte_carlo_is_reproducible_by_default() -> None:
    a = analysis.closed_loop_monte_carlo(PARAMS, PID_DUTY, runs=8, hops=12)
    b = analysis.closed_loop_monte_carlo(PARAMS, PID_DUTY, runs=8, hops=12)
    c = analysis.closed_loop_monte_carlo(PARAMS, PID_DUTY, runs=8, hops=12, seed=0, threads=1)
    np.testing.assert_array_equal(a.hops_to_settle["PID"], b.hops_to_settle["PID"])
    np.testing.assert_array_equal(a.hops_to_settle["PID"], c.hops_to_settle["PID"])
    assert np.isfinite(a.hops_to_settle["PID"]).all()
    median = np.median(a.hops_to_settle["PID"])
    summary = f"runs=8, spread=0.1, setpoint_m=0.15, PID: 100% settled, median {median:g}"
    assert repr(a) == f"MonteCarloResult({summary})"


@pytest.mark.parametrize(
    ("kwargs", "name"),
    [
        ({"seed": None}, "seed"),
        ({"seed": -1}, "seed"),
        ({"seed": 1.5}, "seed"),
        ({"runs": 0}, "runs"),
        ({"runs": -1}, "runs"),
        ({"runs": 2.5}, "runs"),
        ({"hops": 0}, "hops"),
        ({"band": None}, "band"),
        ({"spread": "x"}, "spread"),
        ({"spread": None}, "spread"),
        ({"spread": float("nan")}, "spread"),
        ({"spread": 1.0}, "spread"),
        ({"controllers": {}}, "controllers"),
        ({"controllers": {"bare": PD(setpoint=0.2)}}, "controllers"),
        ({"controllers": {"PD": (PD(setpoint=0.2), "dutty")}}, "control_variable"),
    ],
)
def test_monte_carlo_rejects_bad_arguments_by_name(kwargs, name) -> None:
    args = {"controllers": PID_DUTY, "runs": 4, "hops": 5, **kwargs}
    controllers = args.pop("controllers")
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        with pytest.raises(ParameterError) as err:
            analysis.closed_loop_monte_carlo(PARAMS, controllers, **args)
    assert err.value.name == name


def test_monte_carlo_checks_every_controller_before_the_first_run(monkeypatch) -> None:
    """A changing (here time-based) schedule has no single set-point to settle on: it is refused
    before any robot runs, even after a valid controller."""
    batches: list[int] = []
    real = analysis.simulate_many

    def spy(robots, **kwargs):
        batches.append(kwargs["hops"])
        return real(robots, **kwargs)

    monkeypatch.setattr(analysis, "simulate_many", spy)
    schedule = PD(setpoint=[(0.0, 0.2), (0.5, 0.15)], basis="time")
    with pytest.raises(ParameterError, match="constant set-point") as err:
        analysis.closed_loop_monte_carlo(PARAMS, {**PID_DUTY, "steps": (schedule, None)}, runs=50, hops=20)
    assert err.value.name == "controllers"
    assert all(h == 0 for h in batches), batches  # only the zero-hop checks, no runs


def test_a_monte_carlo_run_that_stops_early_is_not_settled(monkeypatch) -> None:
    # A run that ends before its hops (a stall) is scored as not settled, even when its last hops
    # lie in the band: the series cannot tell whether it would have stayed there.
    real = analysis.simulate_many
    cut = {"runs": 0}

    def stopping_after_eight(robots, *, hops, **kwargs):
        results = real(robots, hops=hops, **kwargs)
        if hops == 0:
            return results
        cut["runs"] += 1
        first = SimpleNamespace(hops={k: v[:8] for k, v in results[0].hops.items()})
        return [first, *results[1:]]

    monkeypatch.setattr(analysis, "simulate_many", stopping_after_eight)
    full = analysis.closed_loop_monte_carlo(PARAMS, PID_DUTY, runs=3, hops=12, spread=0.0)
    counts = full.hops_to_settle["PID"]
    assert cut["runs"] == 1 and np.isnan(counts[0]) and np.isfinite(counts[1:]).all()
    assert counts[1] < 8  # the same robot had settled within the 8 hops it kept


def test_monte_carlo_takes_a_constant_time_based_setpoint() -> None:
    by_time = analysis.closed_loop_monte_carlo(
        PARAMS, {"PD": (PD(setpoint=[(0.0, 0.2)], kp=0.45, kd=0.94, initial=0.14, basis="time"), None)},
        runs=4, hops=12,
    )  # fmt: skip
    by_hop = analysis.closed_loop_monte_carlo(
        PARAMS, {"PD": (PD(setpoint=0.2, kp=0.45, kd=0.94, initial=0.14), None)}, runs=4, hops=12
    )
    np.testing.assert_array_equal(by_time.hops_to_settle["PD"], by_hop.hops_to_settle["PD"])
    assert by_time.setpoint_m == 0.2


def test_monte_carlo_table_of_no_runs_has_no_nan_share() -> None:
    empty = analysis.MonteCarloResult(hops_to_settle={"PD": np.array([])}, runs=0, spread=0.1, setpoint_m=0.2)
    assert "nan%" not in empty.table() and "no runs" in empty.table()
    assert repr(empty) == "MonteCarloResult(runs=0, spread=0.1, setpoint_m=0.2, PD: no runs)"
    none = analysis.MonteCarloResult(hops_to_settle={}, runs=0, spread=0.1, setpoint_m=0.2)
    assert repr(none) == "MonteCarloResult(runs=0, spread=0.1, setpoint_m=0.2)"


# --- argument checks --------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("kwargs", "name"),
    [
        ({"hops": 0}, "hops"),
        ({"hops": 2.5}, "hops"),
        ({"fields": 1.0}, "fields"),
        ({"fields": "leg_mass_kg"}, "fields"),  # a string is not a list of names
        ({"fields": [1]}, "fields"),
        ({"relative_step": float("nan")}, "relative_step"),
        ({"relative_step": "0.1"}, "relative_step"),
    ],
)
def test_sensitivity_rejects_bad_arguments_by_name(kwargs, name) -> None:
    with pytest.raises(ParameterError) as err:
        analysis.sensitivity(PARAMS, 0.13, **{"hops": 5, **kwargs})
    assert err.value.name == name and name in str(err.value)


def test_sensitivity_takes_numpy_steps() -> None:
    a = analysis.sensitivity(PARAMS, 0.13, fields=["gravity_m_s2"], hops=10, relative_step=np.float32(0.0625))
    b = analysis.sensitivity(PARAMS, 0.13, fields=["gravity_m_s2"], hops=10, relative_step=0.0625)
    np.testing.assert_array_equal(a.elasticities, b.elasticities)


def test_sensitivity_says_which_stepped_robot_stalls() -> None:
    """Halving the valve port stalls the robot: no NaN elasticity, an error naming the step and
    the parameter; a smaller step measures it."""
    with pytest.raises(ParameterError, match="valve_port_area_m2.*smaller relative_step") as err:
        analysis.sensitivity(PARAMS, 0.13, fields=["valve_port_area_m2"], relative_step=0.5, hops=10)
    assert err.value.name == "relative_step"
    with pytest.raises(ParameterError, match="does not hop steadily") as err:
        analysis.sensitivity(PARAMS, 0.13, relative_step=0.5, hops=10)  # every field, by default
    assert err.value.name == "relative_step"
    small = analysis.sensitivity(PARAMS, 0.13, fields=["valve_port_area_m2"], relative_step=0.05, hops=10)
    assert np.isfinite(small.elasticities).all() and small.elasticities[0] > 0


def test_sensitivity_of_a_robot_that_does_not_hop_is_an_error() -> None:
    with pytest.raises(ParameterError, match="does not hop steadily") as err:
        analysis.sensitivity(PARAMS.replace(supply_pressure_pa=1.1e5), 0.13, hops=10)
    assert err.value.name == "control"


@pytest.mark.parametrize(
    "call",
    [
        lambda: analysis.sensitivity(None, 0.13),
        lambda: analysis.perturbed(None, 3),
        lambda: analysis.ziegler_nichols(None, 0.2, 0.13, 0.14),
        lambda: analysis.closed_loop_monte_carlo(None, PID_DUTY, runs=2, hops=3),
        lambda: analysis.actuator_sizing(None, [2.4e5], [0.13]),
        lambda: analysis.timing_map("default", [0.12], [0.0]),
        lambda: analysis.one_hop_map(None, [0.0], [0.5], "duty"),
    ],
)
def test_analyses_need_a_parameter_set(call) -> None:
    with pytest.raises(ParameterError, match="params") as err:
        call()
    assert err.value.name == "params"


@pytest.mark.parametrize(
    ("kwargs", "name"),
    [
        ({"hops": 0}, "hops"),
        ({"supply_pressures_pa": 2.4e5}, "supply_pressures_pa"),  # a scalar, not a grid
        ({"supply_pressures_pa": [[2.4e5]]}, "supply_pressures_pa"),
        ({"supply_pressures_pa": []}, "supply_pressures_pa"),
        ({"supply_pressures_pa": [float("nan")]}, "supply_pressures_pa"),
        ({"supply_pressures_pa": ["x"]}, "supply_pressures_pa"),
        ({"supply_pressures_pa": [1e4]}, "supply_pressures_pa"),  # below atmospheric
        ({"controls": 0.13}, "controls"),
        ({"controls": [float("inf")]}, "controls"),
    ],
)
def test_actuator_sizing_rejects_bad_grids_by_name(kwargs, name) -> None:
    args = {"supply_pressures_pa": [2.4e5], "controls": [0.13], "hops": 3, **kwargs}
    with pytest.raises(ParameterError, match=name) as err:
        analysis.actuator_sizing(PARAMS, **args)
    assert err.value.name == name


@pytest.mark.parametrize(
    ("kwargs", "name"),
    [
        ({"hops": 0}, "hops"),
        ({"pressurise_strokes_m": 0.12}, "pressurise_strokes_m"),
        ({"pressurise_strokes_m": [[0.12, 0.13]]}, "pressurise_strokes_m"),
        ({"pressurise_strokes_m": [0.2]}, "pressurise_strokes_m"),  # beyond the 0.15 m stroke
        ({"pressurise_strokes_m": [-0.01]}, "pressurise_strokes_m"),
        ({"exhaust_delays_s": []}, "exhaust_delays_s"),
        ({"exhaust_delays_s": [-0.01]}, "exhaust_delays_s"),
        ({"exhaust_delays_s": [float("nan")]}, "exhaust_delays_s"),
    ],
)
def test_timing_map_rejects_bad_grids_by_name(kwargs, name) -> None:
    args = {"pressurise_strokes_m": [0.12, 0.13], "exhaust_delays_s": [0.0, 0.01], "hops": 3, **kwargs}
    with pytest.raises(ParameterError, match=name) as err:
        analysis.timing_map(PARAMS, **args)
    assert err.value.name == name


@pytest.mark.parametrize(
    ("kwargs", "name"),
    [
        ({"fields": ["bogus"]}, "fields"),
        ({"fields": "leg_mass_kg"}, "fields"),
        ({"fields": 1}, "fields"),
        ({"fields": None}, "fields"),
        ({"spread": "x"}, "spread"),
        ({"spread": None}, "spread"),
        ({"spread": float("nan")}, "spread"),
        ({"spread": -0.1}, "spread"),
        ({"fields": ["stroke_m"]}, "spread"),  # the stroke is at its upper limit: no room to draw
    ],
)
def test_perturbed_rejects_bad_fields_and_spreads_by_name(kwargs, name) -> None:
    with pytest.raises(ParameterError, match=name) as err:
        analysis.perturbed(PARAMS, 3, **kwargs)
    assert err.value.name == name


def test_perturbed_takes_a_tuple_of_fields_and_a_numpy_spread() -> None:
    a = analysis.perturbed(PARAMS, 3, spread=np.float32(0.25), fields=("leg_mass_kg",), seed=2)
    b = analysis.perturbed(PARAMS, 3, spread=0.25, fields=["leg_mass_kg"], seed=2)
    assert a == b
    assert a[0].body_mass_kg == PARAMS.body_mass_kg and a[0].leg_mass_kg != PARAMS.leg_mass_kg


def test_a_one_hop_map_of_lists_is_a_map(duty_map) -> None:
    lists = analysis.OneHopMap(
        duty_map.heights_m.tolist(), duty_map.controls.tolist(), duty_map.next_m.tolist(), "duty"
    )
    assert isinstance(lists.heights_m, np.ndarray) and lists.next_m.shape == duty_map.next_m.shape
    assert analysis.fewest_hops(lists, 0.0, 0.2) == analysis.fewest_hops(duty_map, 0.0, 0.2) == 2
    assert lists.reachable(0.1) == duty_map.reachable(0.1)
    tiny = analysis.OneHopMap([0.1, 0.2], [0.12], [[0.15], [0.16]], "stroke")
    assert analysis.fewest_hops(tiny, 0.15, 0.16) == 1


@pytest.mark.parametrize(
    ("args", "name"),
    [
        (([0.1, 0.2], [0.12], [[0.15]], "stroke"), "next_m"),  # one row for two heights
        (([0.1, 0.2], [0.12], [0.15, 0.16], "stroke"), "next_m"),  # 1-D
        (([0.1, 0.2], [0.12], "x", "stroke"), "next_m"),
        ((0.1, [0.12], [[0.15]], "stroke"), "heights_m"),
        (([], [0.12], [[0.15]], "stroke"), "heights_m"),
        (([0.1], [float("nan")], [[0.15]], "stroke"), "controls"),
        (([0.1], [0.12], [[0.15]], "height"), "control_variable"),
    ],
)
def test_a_malformed_one_hop_map_is_rejected_by_name(args, name) -> None:
    with pytest.raises(ParameterError, match=name) as err:
        analysis.OneHopMap(*args)
    assert err.value.name == name


def test_the_bound_needs_increasing_start_heights() -> None:
    backwards = analysis.OneHopMap([0.2, 0.1], [0.12], [[0.16], [0.15]], "stroke")
    with pytest.raises(ParameterError, match="increase") as err:
        analysis.fewest_hops(backwards, 0.15, 0.16)
    assert err.value.name == "hop_map"


# --- the shared argument checks: bools refused, exact numbers taken, options named -------------


@pytest.mark.parametrize(
    ("args", "name"),
    [
        (([True, False], [0.12], [[0.15], [0.16]], "stroke"), "heights_m"),
        (([0.1, 0.2], np.array([True]), [[0.15], [0.16]], "stroke"), "controls"),
        (([0.1, 0.2], [0.12], [[True], [0.16]], "stroke"), "next_m"),
        (([0.1, 0.2], [0.12], [[0.15], [0.16]], 1), "control_variable"),
    ],
)
def test_a_one_hop_map_refuses_bools_and_non_string_options_by_name(args, name) -> None:
    # np.asarray(True, dtype=float) is 1.0: before the shared check a bool passed as a height.
    with pytest.raises(ParameterError, match=name) as err:
        analysis.OneHopMap(*args)
    assert err.value.name == name


def test_a_one_hop_map_takes_fractions_decimals_and_numpy_scalars() -> None:
    from decimal import Decimal
    from fractions import Fraction

    exact = analysis.OneHopMap(
        [Fraction(1, 10), Decimal("0.2")],
        (np.float32(0.12),),
        [[Fraction(3, 20)], [np.float64(0.16)]],
        "stroke",
    )
    plain = analysis.OneHopMap([0.1, 0.2], [0.12], [[0.15], [0.16]], "stroke")
    np.testing.assert_allclose(exact.heights_m, plain.heights_m)
    np.testing.assert_allclose(exact.next_m, plain.next_m)
    assert exact.heights_m.dtype == np.float64 and exact.reachable(0.15) == pytest.approx(
        plain.reachable(0.15)
    )


def test_grid_errors_are_the_shared_ones() -> None:
    with pytest.raises(
        ParameterError, match=r"supply_pressures_pa must be finite, got nan at index 1"
    ) as err:
        analysis.actuator_sizing(PARAMS, [2.4e5, float("nan")], [0.13], hops=3)
    assert err.value.name == "supply_pressures_pa"
    with pytest.raises(ParameterError, match="controls must be real numbers") as err:
        analysis.actuator_sizing(PARAMS, [2.4e5], [True], hops=3)
    assert err.value.name == "controls"
    with pytest.raises(ParameterError, match=r"non-empty 1-D array of numbers, got shape \(1, 2\)") as err:
        analysis.timing_map(PARAMS, [[0.12, 0.13]], [0.0], hops=3)
    assert err.value.name == "pressurise_strokes_m"


def test_reachable_refuses_start_heights_that_do_not_increase() -> None:
    # Before the check, np.interp on decreasing heights answered wrongly without a word: from
    # 0.2 m this map reaches 0.16 m, but reachable(0.2) gave 0.15 m (the value stored at 0.1 m).
    backwards = analysis.OneHopMap([0.2, 0.1], [0.12, 0.13], [[0.16, 0.17], [0.15, 0.155]], "stroke")
    forwards = analysis.OneHopMap([0.1, 0.2], [0.12, 0.13], [[0.15, 0.155], [0.16, 0.17]], "stroke")
    assert forwards.reachable(0.2) == (0.16, 0.17)
    assert forwards.reachable(0.15) == pytest.approx((0.155, 0.1625))
    for bad in (backwards, analysis.OneHopMap([0.1, 0.1], [0.12], [[0.15], [0.16]], "stroke")):
        with pytest.raises(ParameterError, match="increase") as err:
            bad.reachable(0.15)
        assert err.value.name == "heights_m"
        # fewest_hops refuses the same maps, naming its argument.
        with pytest.raises(ParameterError, match="increase") as err:
            analysis.fewest_hops(bad, 0.15, 0.16)
        assert err.value.name == "hop_map"


@pytest.mark.parametrize("rule", ["zn", "", 1, None])
def test_ziegler_nichols_names_an_unknown_rule(rule) -> None:
    with pytest.raises(ParameterError, match="rule must be one of 'ziegler-nichols', 'chr'") as err:
        analysis.ziegler_nichols(PARAMS, 0.2, 0.12, 0.13, rule=rule)
    assert err.value.name == "rule"


@pytest.mark.parametrize("which", ["z", "X", 0, None])
def test_map_axis_names_an_unknown_axis(which) -> None:
    m = analysis.Map2D("stroke", np.array([0.12]), "duty", np.array([0.5]), np.array([[0.2]]))
    with pytest.raises(ParameterError, match="which must be one of 'x', 'y'") as err:
        m.axis(which)
    assert err.value.name == "which"


@pytest.mark.parametrize("control", [5.0, -1.0, 0.119])
def test_sensitivity_refuses_a_control_beyond_the_actuator_limits(control: float) -> None:
    # A control beyond the limits is clamped to the limit: the sensitivity came out as the
    # limit's without a word.
    with pytest.raises(ParameterError, match=r"actuator limits \[0.12, 0.145\]") as info:
        analysis.sensitivity(PARAMS, control, fields=["supply_pressure_pa"], hops=10)
    assert info.value.name == "control"
    with pytest.raises(ParameterError, match="real number") as info:
        analysis.sensitivity(PARAMS, [0.13, 0.14], fields=["supply_pressure_pa"], hops=10)  # type: ignore[arg-type]
    assert info.value.name == "control"


@pytest.mark.parametrize("height", [-0.1, 1e6])
def test_one_hop_map_names_its_own_heights(height: float) -> None:
    with pytest.raises(ParameterError, match="heights_m must lie in") as info:
        analysis.one_hop_map(PARAMS, [height], [0.13])
    assert info.value.name == "heights_m"


def test_a_map_with_rows_that_stall_everywhere_gives_a_bound_without_warnings() -> None:
    # Duty 0 and 0.1 stall from the ground and from 0.1 m: whole rows of NaN (filterwarnings =
    # error turns NumPy's all-NaN warning into a failure).
    hop_map = analysis.one_hop_map(PARAMS, np.linspace(0, 0.3, 4), [0.0, 0.1], "duty")
    assert np.isnan(hop_map.next_m[:2]).all() and np.isfinite(hop_map.next_m[3]).all()
    assert np.isnan(hop_map.reachable(0.05)).all()
    lo, hi = hop_map.reachable(0.3)
    assert 0 < lo < hi
    assert analysis.fewest_hops(hop_map, 0.0, 0.2) is None


def test_a_map_checks_its_grid_shapes() -> None:
    with pytest.raises(ParameterError, match=r"apex_m must have the shape \(x, y\) \(1, 2\)") as info:
        analysis.Map2D("a", [1.0], "b", [1.0, 2.0], np.zeros((3, 3)))
    assert info.value.name == "apex_m"
