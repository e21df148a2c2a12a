"""`simulate`: the API, bad input, and the physics checks that verify the model and solver."""

from __future__ import annotations

import threading
import time
from collections.abc import Callable

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import hopper
from hopper import _core, neural
from hopper.control import PD, Sensors
from hopper.errors import HopperError, ParameterError, SolverError, TooManyStepsError
from hopper.identify import record_log
from hopper.identify.replay import Replayer
from hopper.simulate import METHODS

G = 9.81


def test_standing_start_is_static_equilibrium_and_hops() -> None:
    p = hopper.Params.default()
    # Valve closed: a robot standing at rest stays at rest.
    still = hopper.simulate(p, hops=1, timing="closed", hop_timeout_s=1.0, record=True)
    assert still.status == "stalled" and still.n_hops == 0
    tr = still.trajectory
    assert np.ptp(tr["foot_height_m"]) < 1e-12 and np.ptp(tr["body_height_m"]) < 1e-12
    assert tr["stroke_m"][0] == pytest.approx(-p.body_mass_kg * G / p.stop_stiffness_n_m)
    # Pressurised, it hops from the standing start under both timings.
    for timing, control in (("stroke", 0.12), ("touchdown", 1.0)):
        res = hopper.simulate(p, hops=3, control=control, timing=timing)
        assert res.n_hops == 3 and res.hops["apex_foot_height_m"][0] > 0.1, timing


def test_result_has_one_row_per_hop() -> None:
    res = hopper.simulate(hopper.Params.default(), hops=4, control=0.14, initial_foot_height_m=0.05)
    assert res.status == "completed" and res.n_hops == 4
    for name in hopper.HOP_COLUMNS:
        assert res.hops[name].shape == (4,), name
    h = res.hops
    assert np.all(np.diff(h["apex_time_s"]) > 0)
    assert np.all(h["touchdown_time_s"] < h["liftoff_time_s"])
    assert np.all(h["liftoff_time_s"] < h["apex_time_s"])
    assert np.all(h["pressurise_time_s"] >= h["touchdown_time_s"])
    assert np.all(h["min_stroke_m"] <= 0.14 + 1e-9)
    assert np.all(h["peak_pressure_pa"] > 101_325.0)
    assert res.trajectory is None


def test_results_print_as_a_summary_not_their_arrays() -> None:
    p = hopper.Params.default()
    res = hopper.simulate(p, hops=8, control=0.14, record=True)
    text = repr(res)
    apex = res.hops["apex_foot_height_m"]
    assert text.startswith("SimulationResult(status='completed', timing='stroke', 8 hops, ")
    assert f"[{apex[0]:.4g}, {apex[1]:.4g}, {apex[2]:.4g}, ..., {apex[6]:.4g}, {apex[7]:.4g}]" in text
    assert f"trajectory=<{res.trajectory['time_s'].size} samples>" in text
    assert "leg_mass_kg" not in text and len(text) < 300
    # Five hops or fewer are shown whole; an empty run has no heights to show.
    assert "..." not in repr(hopper.simulate(p, hops=5, control=0.14))
    stalled = hopper.simulate(p, hops=2, timing="closed", hop_timeout_s=0.5)
    assert "0 hops," in repr(stalled) and "apex_foot_height_m" not in repr(stalled)
    (run,) = hopper.simulate_many([p], hops=2, control=0.14)
    assert repr(run).startswith("BatchRun(status='completed', 2 hops, apex_foot_height_m=[")


def test_per_hop_controls_are_applied_and_clamped() -> None:
    p = hopper.Params.default()
    res = hopper.simulate(p, hops=3, control=[0.12, 0.5, -1.0], initial_foot_height_m=0.05)
    np.testing.assert_allclose(res.hops["control"], [0.12, p.control_stroke_max_m, p.control_stroke_min_m])


def test_trajectory_is_recorded_in_time_order() -> None:
    res = hopper.simulate(hopper.Params.default(), hops=2, control=0.14, record=True)
    tr = res.trajectory
    assert tr is not None
    assert np.all(np.diff(tr["time_s"]) >= 0)
    n = tr["time_s"].size
    for key in ("foot_height_m", "body_height_m", "stroke_m", "pressure_pa", "valve", "energy_j"):
        assert tr[key].shape == (n,)
    assert set(np.unique(tr["valve"])) <= {0, 1, 2}
    # Stroke is body minus foot minus the fixed offset.
    off = hopper.Params.default().body_cog_offset_m
    np.testing.assert_allclose(tr["stroke_m"], tr["body_height_m"] - tr["foot_height_m"] - off, atol=1e-12)


@pytest.mark.parametrize(
    ("kwargs", "name"),
    [
        ({"control": float("nan")}, "control"),
        ({"control": [0.1, float("inf")]}, "control"),
        ({"control": 0.1, "timing": "sideways"}, "timing"),
        ({"control": 0.1, "rtol": float("nan")}, "rtol"),
        ({"control": 0.1, "rtol": 2.0}, "rtol"),
        ({"control": 0.1, "initial_foot_height_m": -0.5}, "initial_foot_height_m"),
        ({"control": 0.1, "initial_stroke_m": 0.9}, "initial_stroke_m"),
        ({"control": 0.1, "hop_timeout_s": 0.0}, "hop_timeout_s"),
        ({"control": 0.1, "seed": "seven"}, "seed"),
        ({"control": 0.1, "method": "euler"}, "method"),
        ({"control": 0.1, "sensors": 0}, "sensors"),
        ({"control": True}, "control"),
        ({"control": 0.1, "timing": np.array([1.0, 2.0])}, "timing"),
        ({}, "control"),
    ],
)
def test_bad_options_are_value_errors_naming_them(kwargs: dict, name: str) -> None:
    with pytest.raises(ValueError, match=name) as info:
        hopper.simulate(hopper.Params.default(), hops=2, **kwargs)
    assert isinstance(info.value, ParameterError)
    assert info.value.name == name


class _PythonLaw:
    def control(self, index: int, last_hop: dict | None) -> float:
        return 0.13


@pytest.mark.parametrize(
    ("call", "name"),
    [
        (lambda p: hopper.simulate_many([p, None], hops=1, control=0.13), "params"),
        (lambda p: hopper.simulate_many(p, hops=1, control=0.13), "params"),
        (lambda p: hopper.simulate_many([p], hops=1, control=0.13, threads=2**70), "threads"),
        (
            lambda p: hopper.simulate_many([p], hops=1, control=0.13, initial_foot_height_m="x"),
            "initial_foot_height_m",
        ),
        (
            lambda p: hopper.simulate_many([p], hops=1, control=0.13, initial_foot_height_m=[[0.1]]),
            "initial_foot_height_m",
        ),
        (
            lambda p: hopper.simulate_many([p], hops=1, control=0.13, exhaust_delay_after_liftoff_s=True),
            "exhaust_delay_after_liftoff_s",
        ),
        # Controls are checked as simulate checks them: a short list is not stretched, a bool
        # is not 1.0.
        (lambda p: hopper.simulate_many([p], hops=5, control=[0.1, 0.12]), "control"),
        (lambda p: hopper.simulate_many([p], hops=2, control=True), "control"),
        (lambda p: hopper.simulate_many([p], hops=2, control=[[0.1, np.nan]]), "control"),
        (lambda p: hopper.simulate_many([p], hops=2, control=[[0.1], [0.1, 0.2]]), "control"),
        (lambda p: hopper.simulate_many([p], hops=2, control=np.zeros((1, 1, 1))), "control"),
        (lambda p: hopper.simulate_many([p], hops=2, control=_PythonLaw()), "control"),
        # An empty batch checks its arguments too.
        (lambda p: hopper.simulate_many([], hops=3, control="x"), "control"),
        (lambda p: hopper.simulate_many([], hops=3, control=0.1, threads=-5), "threads"),
        (lambda p: hopper.simulate_many([], hops=3, control=0.1, timing="bogus"), "timing"),
        (lambda p: hopper.simulate_many([], hops=3, control=0.1, method="euler"), "method"),
        (lambda p: hopper.simulate_many([], hops=2**70, control=0.1), "hops"),
        (lambda p: hopper.simulate_many([], hops=3, control=0.1, rtol=float("nan")), "rtol"),
        (lambda p: hopper.simulate_many([], hops=3, control=0.1, hop_timeout_s=-1.0), "hop_timeout_s"),
        (
            lambda p: hopper.simulate_many([], hops=3, control=0.1, initial_foot_height_m=-3.0),
            "initial_foot_height_m",
        ),
        (lambda p: hopper.Simulator(p, sensors="x"), "sensors"),
        (lambda p: hopper.Simulator(p, sensors=Sensors(ir_rate_hz=1e9)), "ir_rate_hz"),
        # An unbounded sampling rate would take a run for ever (each sample is taken).
        (lambda p: hopper.simulate(p, hops=2, control=0.1, sensors=Sensors(ir_rate_hz=1e300)), "ir_rate_hz"),
        (lambda p: hopper.Simulator(p, seed=2**64), "seed"),
        (lambda p: hopper.Simulator(p, seed=-(2**63) - 1), "seed"),
    ],
)
def test_bad_batch_and_stepper_arguments_name_them(call, name: str) -> None:
    with pytest.raises(ParameterError, match=name) as info:
        call(hopper.Params.default())
    assert info.value.name == name


def test_simulate_many_takes_the_controls_simulate_takes() -> None:
    p = hopper.Params.default()
    rows = [[0.12] * 4, [0.13, 0.13, 0.14, 0.14]]
    runs = hopper.simulate_many([p, p], hops=4, control=rows, threads=1)
    for run, row in zip(runs, rows, strict=True):
        alone = hopper.simulate(p, hops=4, control=row)
        np.testing.assert_array_equal(run.hops["apex_foot_height_m"], alone.hops["apex_foot_height_m"])
    with pytest.raises(ParameterError, match=r"2 values per run for 5 hops") as info:
        hopper.simulate_many([p], hops=5, control=[0.1, 0.12])
    assert info.value.name == "control"
    with pytest.raises(ParameterError, match=r"control\[1\]\[0\] must be finite"):
        hopper.simulate_many([p, p], hops=1, control=[[0.12], [np.inf]])


def test_a_count_above_64_bits_names_the_limit() -> None:
    with pytest.raises(ParameterError, match=r"hops must be at most 18446744073709551615") as info:
        hopper.simulate(hopper.Params.default(), hops=2**70, control=0.1)
    assert info.value.name == "hops"


def test_controls_are_any_real_numbers_and_only_those() -> None:
    from decimal import Decimal
    from fractions import Fraction

    p = hopper.Params.default()
    for control in (Fraction(13, 100), [Decimal("0.13")] * 2, np.float32(0.13), np.array([0.13, 0.13])):
        np.testing.assert_allclose(
            hopper.simulate(p, hops=2, control=control).hops["control"], 0.13, rtol=1e-6
        )
    # Beyond the actuator range, however large, the control saturates at the limit.
    assert hopper.simulate(p, hops=1, control=10**20).hops["control"][0] == p.control_stroke_max_m
    for control in (0.13 + 1j, np.array([0.13 + 0j]), [0.13, True], np.bool_(True)):
        with pytest.raises(ParameterError, match="control must be real numbers"):
            hopper.simulate(p, hops=2, control=control)


def test_the_stepper_takes_the_seeds_simulate_takes() -> None:
    # simulate maps a negative seed onto 2^64 + seed; the stepper does the same, and NumPy
    # integers and the threads of simulate_many as NumPy integers are accepted.
    p, sensors = hopper.Params.default(), Sensors()
    by_simulate = hopper.simulate(p, hops=3, control=0.13, sensors=sensors, seed=-1)
    for seed in (-1, 2**64 - 1, np.uint64(2**64 - 1)):
        sim = hopper.Simulator(p, sensors=sensors, seed=seed)
        apexes = [sim.hop(0.13)["measured_apex_m"] for _ in range(3)]
        np.testing.assert_array_equal(apexes, by_simulate.hops["measured_apex_m"])
    assert len(hopper.simulate_many([p], hops=1, control=0.13, threads=np.int64(1))) == 1


def test_solver_failure_carries_time_and_state() -> None:
    with pytest.raises(TooManyStepsError) as info:
        hopper.simulate(hopper.Params.default(), hops=2, control=0.14, max_steps_per_hop=20)
    err = info.value
    assert isinstance(err, SolverError) and isinstance(err, HopperError)
    assert np.isfinite(err.t) and err.t > 0
    assert len(err.state) == 5 and np.all(np.isfinite(err.state))


def test_free_fall_and_flight_match_the_closed_form() -> None:
    h0 = 0.3
    res = hopper.simulate(
        hopper.Params.default(), hops=3, control=0.14, initial_foot_height_m=h0, record=True, rtol=1e-8
    )
    # First fall: the whole robot falls freely from rest until the foot touches the ground.
    np.testing.assert_allclose(res.hops["touchdown_time_s"][0], np.sqrt(2 * h0 / G), rtol=1e-10)
    tr = res.trajectory
    p = hopper.Params.default()
    m1, m2 = p.leg_mass_kg, p.body_mass_kg
    com = (m1 * tr["foot_height_m"] + m2 * tr["body_height_m"]) / (m1 + m2)
    com_v = (m1 * tr["foot_velocity_m_s"] + m2 * tr["body_velocity_m_s"]) / (m1 + m2)
    t = tr["time_s"]
    for i in range(1, 3):
        lo, apex = res.hops["liftoff_time_s"][i], res.hops["apex_time_s"][i]
        flight = (t >= lo) & (t <= apex)
        assert flight.sum() >= 3
        k = np.flatnonzero(flight)[0]
        dt = t[flight] - t[k]
        expected = com[k] + com_v[k] * dt - 0.5 * G * dt**2
        np.testing.assert_allclose(com[flight], expected, atol=1e-9)
        # At the apex the centre of mass is at rest.
        assert abs(com_v[np.flatnonzero(flight)[-1]]) < 1e-9


def test_energy_is_conserved_without_dissipation(conservative) -> None:
    res = hopper.simulate(
        conservative, hops=6, timing="closed", initial_foot_height_m=0.2, record=True, rtol=1e-7
    )
    assert res.n_hops == 6, res.status
    e = res.trajectory["energy_j"]
    apex_e = res.hops["apex_energy_j"]
    drift_per_hop = np.abs(np.diff(np.concatenate([[e[0]], apex_e]))) / e[0]
    assert np.max(drift_per_hop) < 1e-6, drift_per_hop
    # Also along the whole trajectory, not only at the apexes.
    assert np.max(np.abs(e - e[0])) / e[0] < 6e-6


@pytest.mark.parametrize("method", ["rodas5p", "tsit5"])
@pytest.mark.parametrize("height_m", [1e-10, 1e-9, 1e-8])
def test_a_release_just_above_the_ground_pressurises_at_the_set_stroke(height_m: float, method: str) -> None:
    # Stuck by friction at touchdown, the stroke rate is rounding noise about zero; Rodas5P's step
    # ends once read a negative one as a compression and its sign change as the bottom, and
    # opened the supply at 0.1496 m with the stroke still closing: the robot never hopped.
    p = hopper.Params.default()
    res = hopper.simulate(p, hops=2, control=0.12, initial_foot_height_m=height_m, method=method, record=True)
    assert res.status == "completed"
    tr = res.trajectory
    at = int(np.searchsorted(tr["time_s"], res.hops["pressurise_time_s"][0]))
    assert tr["stroke_m"][at] == pytest.approx(0.12, abs=1e-9)
    higher = hopper.simulate(p, hops=2, control=0.12, initial_foot_height_m=1e-6, method=method)
    np.testing.assert_allclose(res.hops["apex_foot_height_m"], higher.hops["apex_foot_height_m"], atol=1e-4)


def test_auto_stays_accurate_on_the_stiffest_ground() -> None:
    # The explicit pairs alone are 2.4 mm to 10 cm off here at rtol 1e-6 (docs/solver.md); auto
    # hands the stance to Rodas5P and stays on the tight run.
    p = hopper.Params.default().replace(ground_stiffness_n_m=1e10)
    tight = hopper.simulate(p, hops=3, control=1.0, timing="touchdown", method="rodas5p", rtol=1e-10)
    auto = hopper.simulate(p, hops=3, control=1.0, timing="touchdown")
    np.testing.assert_allclose(auto.hops["apex_foot_height_m"], tight.hops["apex_foot_height_m"], atol=2e-6)
    tsit5 = hopper.simulate(p, hops=3, control=1.0, timing="touchdown", method="tsit5")
    assert np.max(np.abs(tsit5.hops["apex_foot_height_m"] - tight.hops["apex_foot_height_m"])) > 1e-2


def test_open_loop_drop_bounces_and_settles_at_static_equilibrium() -> None:
    p = hopper.Params.default()
    res = hopper.simulate(p, hops=30, timing="closed", initial_foot_height_m=0.3, hop_timeout_s=4.0)
    assert res.status == "stalled"
    assert res.n_hops >= 3, "the robot bounces several times before settling"
    heights = res.hops["apex_foot_height_m"]
    assert np.all(np.diff(heights) < 0), "each bounce is lower than the last"
    yf, vf, yb, vb, pressure = res.final_state
    assert abs(vf) < 1e-4 and abs(vb) < 1e-4
    m = p.leg_mass_kg + p.body_mass_kg
    # Ground carries the whole weight.
    assert p.ground_stiffness_n_m * (-yf) == pytest.approx(m * G, rel=1e-3)
    # The body rests on the trapped air, up to what static friction can hold.
    stroke = yb - yf - p.body_cog_offset_m
    assert 0.0 < stroke < p.stroke_m
    gas = p.piston_area_m2 * (pressure - p.atmospheric_pressure_pa)
    assert abs(gas - p.body_mass_kg * G) <= p.static_friction_n + 1e-6


def test_default_preset_reaches_the_papers_foot_elevation() -> None:
    p = hopper.Params.default()
    best = 0.0
    for control in np.linspace(p.control_stroke_min_m, p.control_stroke_max_m, 6):
        res = hopper.simulate(p, hops=25, control=float(control))
        if res.n_hops >= 5:
            best = max(best, float(np.median(res.hops["apex_foot_height_m"][-5:])))
    assert 0.18 <= best <= 0.30, best


def test_apex_heights_converge_with_tolerance() -> None:
    p = hopper.Params.default()
    loose = hopper.simulate(p, hops=8, control=0.13, rtol=1e-6)
    tight = hopper.simulate(p, hops=8, control=0.13, rtol=1e-10)
    diff = np.abs(loose.hops["apex_foot_height_m"] - tight.hops["apex_foot_height_m"])
    assert np.max(diff) < 1e-5, diff


@pytest.mark.parametrize("timing", ["stroke", "touchdown"])
def test_every_method_agrees_with_a_tight_rodas5p_reference(timing: str) -> None:
    p = hopper.Params.default()
    control = 0.13 if timing == "stroke" else 0.8
    reference = hopper.simulate(p, hops=8, control=control, timing=timing, method="rodas5p", rtol=1e-11)
    runs = {m: hopper.simulate(p, hops=8, control=control, timing=timing, method=m) for m in METHODS}
    for method, run in runs.items():
        diff = np.abs(run.hops["apex_foot_height_m"] - reference.hops["apex_foot_height_m"])
        assert np.max(diff) < 1e-5, (method, diff)
    # auto runs the explicit method on most steps: far fewer Jacobians than Rodas5P alone.
    assert runs["auto"].stats["jacobian_evaluations"] < runs["rodas5p"].stats["jacobian_evaluations"] / 4
    assert runs["dopri5"].stats["jacobian_evaluations"] == 0
    assert runs["tsit5"].stats["jacobian_evaluations"] == 0


def test_touchdown_timing_runs_the_pwm_duty_cycle() -> None:
    p = hopper.Params.default()
    full = hopper.simulate(p, hops=6, control=1.0, timing="touchdown", record=True)
    half = hopper.simulate(p, hops=6, control=0.5, timing="touchdown", record=True)
    # PWM toggles the valve between supply and exhaust many times per stance at duty 0.5.
    switches_half = np.count_nonzero(np.diff(half.trajectory["valve"].astype(int)))
    switches_full = np.count_nonzero(np.diff(full.trajectory["valve"].astype(int)))
    assert switches_half > switches_full
    n = min(full.n_hops, half.n_hops)
    assert n >= 3
    # (Hop 0 starts standing: its peak comes within the first PWM on-time, the same for both.)
    assert np.all(full.hops["peak_pressure_pa"][1:n] > half.hops["peak_pressure_pa"][1:n])
    assert np.all(full.hops["apex_foot_height_m"][:n] > half.hops["apex_foot_height_m"][:n])


def test_same_input_gives_the_same_numbers() -> None:
    p = hopper.Params.default()
    a = hopper.simulate(p, hops=5, control=0.13, seed=3)
    b = hopper.simulate(p, hops=5, control=0.13, seed=3)
    for name in hopper.HOP_COLUMNS:
        np.testing.assert_array_equal(a.hops[name], b.hops[name])


FIELDS = {f["name"]: f for f in hopper.param_fields()}


@st.composite
def random_params(draw: st.DrawFn) -> hopper.Params:
    """Any parameter set within +-60 % of the default, including invalid combinations."""
    base = hopper.Params.default().to_dict()
    names = draw(st.lists(st.sampled_from(sorted(FIELDS)), min_size=1, max_size=6, unique=True))
    changes = {n: float(base[n]) * draw(st.floats(0.4, 1.6)) for n in names}
    try:
        return hopper.Params.default().replace(**changes)
    except ParameterError:
        return hopper.Params.default()


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(params=random_params(), control=st.floats(-1.0, 1.0), height=st.floats(0.0, 0.5))
def test_random_parameter_sets_never_crash(params: hopper.Params, control: float, height: float) -> None:
    """Every run ends in a result with finite numbers or in a HopperError, never a crash or NaN."""
    try:
        res = hopper.simulate(
            params, hops=2, control=control, initial_foot_height_m=height, hop_timeout_s=2.0
        )
    except HopperError as err:
        assert isinstance(err, SolverError)
        return
    assert res.status in ("completed", "stalled")
    assert np.all(np.isfinite(res.final_state))
    for name in ("apex_foot_height_m", "apex_time_s", "peak_pressure_pa"):
        assert np.all(np.isfinite(res.hops[name]))


def test_a_huge_hop_count_runs_to_its_time_limit_instead_of_allocating_it() -> None:
    res = hopper.simulate(hopper.Params.default(), hops=10**12, control=0.13, max_time_s=0.5)
    assert res.status == "time_limit" and res.n_hops == 1


def test_threads_beyond_any_machine_are_refused() -> None:
    with pytest.raises(hopper.ParameterError, match="threads"):
        hopper.simulate_many([hopper.Params.default()] * 2, hops=2, control=0.13, threads=100_000)


@pytest.mark.parametrize("name", ["ground_stiffness_n_m", "stop_stiffness_n_m"])
def test_contacts_stiffer_than_the_event_location_resolves_are_refused(name: str) -> None:
    with pytest.raises(hopper.ParameterError, match=name):
        hopper.Params.default().replace(**{name: 1e11})
    stiff = hopper.Params.default().replace(**{name: 1e10})
    auto = hopper.simulate(stiff, hops=3, control=0.13)
    tight = hopper.simulate(stiff, hops=3, control=0.13, method="rodas5p", rtol=1e-9)
    np.testing.assert_allclose(auto.hops["apex_foot_height_m"], tight.hops["apex_foot_height_m"], atol=1e-4)


@pytest.mark.parametrize(
    ("kwargs", "name"),
    [
        ({"rtol": "x"}, "rtol"),
        ({"rtol": True}, "rtol"),
        ({"control": "abc"}, "control"),
        ({"atol": [1e-9] * 3}, "atol"),
        ({"max_steps_per_hop": 1.5}, "max_steps_per_hop"),
        ({"max_steps_per_hop": -1}, "max_steps_per_hop"),
        ({"record": "no"}, "record"),
        ({"hops": 2**64}, "hops"),
        ({"hops": 2.5}, "hops"),
        ({"hop_timeout_s": "5"}, "hop_timeout_s"),
        ({"seed": 2**70}, "seed"),
    ],
)
def test_wrong_types_are_named_not_coerced(kwargs: dict, name: str) -> None:
    options = {"hops": 2, "control": 0.13, **kwargs}
    with pytest.raises(hopper.ParameterError) as err:
        hopper.simulate(hopper.Params.default(), **options)
    assert err.value.name == name


@pytest.mark.parametrize(
    ("kwargs", "name"), [({"hops": 2.5}, "hops"), ({"hops": -1}, "hops"), ({"rtol": "x"}, "rtol")]
)
def test_simulate_many_names_wrong_types(kwargs: dict, name: str) -> None:
    with pytest.raises(hopper.ParameterError) as err:
        hopper.simulate_many([hopper.Params.default()], **{"hops": 2, "control": 0.13, **kwargs})
    assert err.value.name == name
    with pytest.raises(hopper.ParameterError, match="params"):
        hopper.simulate_many([hopper.Params.default(), "robot"], hops=2, control=0.13)  # type: ignore[list-item]


@pytest.mark.parametrize("gain", ["kp", "kd"])
def test_a_gain_of_none_or_text_is_an_error_not_zero(gain: str) -> None:
    for bad in (None, "x", True):
        with pytest.raises(hopper.ParameterError, match=gain):
            hopper.simulate(hopper.Params.default(), hops=2, control=PD(0.2, **{gain: bad}))


def test_a_python_controller_that_returns_or_raises_the_wrong_thing_is_named() -> None:
    class Text:
        def control(self, index: int, last_hop: object) -> object:
            return "0.13"

    class FailingSetpoint:
        def control(self, index: int, last_hop: object) -> float:
            return 0.13

        def setpoint(self, index: int, start_s: float) -> float:
            raise RuntimeError("no schedule")

    with pytest.raises(hopper.ParameterError, match=r"control\(0, last_hop\) must return a real number"):
        hopper.simulate(hopper.Params.default(), hops=2, control=Text())
    with pytest.raises(RuntimeError, match="no schedule"):
        hopper.simulate(hopper.Params.default(), hops=2, control=FailingSetpoint())


def test_the_simulator_takes_a_sensors_object_as_simulate_does() -> None:
    sensors = Sensors(ir_noise_m=0.0)
    by_object = hopper.Simulator(hopper.Params.default(), sensors=sensors, seed=3).hop(0.13)
    by_tuple = hopper.Simulator(hopper.Params.default(), sensors=sensors.as_tuple(), seed=3).hop(0.13)
    assert by_object is not None and by_tuple is not None
    assert by_object["measured_apex_m"] == by_tuple["measured_apex_m"]
    # The sensors are used: the filtered IR sensor (30 Hz low-pass) reads the apex lower than
    # a simulator without sensors, which reports the true apex.
    plain = hopper.Simulator(hopper.Params.default(), seed=3).hop(0.13)
    assert plain is not None
    assert plain["measured_apex_m"] == plain["apex_foot_height_m"]
    assert by_object["measured_apex_m"] < plain["measured_apex_m"] - 1e-4


def _long_call(call: str) -> Callable[[], object]:
    """A call that runs ~0.3-1 s in the Rust core on one thread; its inputs are made here, outside
    the timed part."""
    params = hopper.Params.default()
    if call == "simulate":
        return lambda: hopper.simulate(params, hops=20_000, control=0.13)
    if call == "simulate_many":
        robots = [params.replace(body_mass_kg=1.2 + 0.001 * i) for i in range(200)]
        return lambda: hopper.simulate_many(robots, hops=100, control=0.13, threads=1)
    if call == "hop_many":  # the vector Gym environment's step
        simulators = [hopper.Simulator(params, seed=i) for i in range(12_000)]
        return lambda: _core.hop_many(simulators, [0.13] * len(simulators), 1)
    if call == "replay":  # `Replayer.responses`, through `_core.replay`
        log = record_log(params, "hops", seed=1, duration_s=2.0, controls=[0.13])
        replayer = Replayer(log, params, threads=1)
        return lambda: replayer.responses([params] * 700)
    if call == "predict":
        network = neural.Network.load("default")
        rows = np.tile([0.1, 0.1, 0.5, 0.1], (2_000_000, 1))
        return lambda: network.predict(rows)
    if call == "held":  # a C loop that never lets the GIL go: what a call that holds it looks like
        return lambda: sum(range(50_000_000))
    raise AssertionError(call)


def _ticks_during(work: Callable[[], object]) -> tuple[int, float]:
    """How often this thread gets to run (a 1 ms sleep each time) while `work` runs in another
    thread, and the seconds it took."""
    worker = threading.Thread(target=work)
    ticks = 0
    start = time.perf_counter()
    worker.start()
    while worker.is_alive():
        ticks += 1
        time.sleep(0.001)
    seconds = time.perf_counter() - start
    worker.join()
    return ticks, seconds


@pytest.mark.parametrize("call", ["simulate", "simulate_many", "hop_many", "replay", "predict"])
def test_long_calls_release_the_gil(call: str) -> None:
    """Python keeps running in other threads during a long run (the work is detached)."""
    ticks, seconds = _ticks_during(_long_call(call))
    assert seconds > 0.3, "the run is long enough to tell"
    # Held GIL: the loop would run once or twice. Free: about one tick per millisecond (at least
    # one per 10 ms on a loaded machine).
    assert ticks > seconds * 100, (ticks, seconds)


def test_the_gil_probe_tells_a_call_that_holds_it() -> None:
    """The probe above separates the cases: during a C call that holds the GIL as long, the other
    thread hardly runs at all. (A pure-Python loop would not do as the check: the interpreter hands
    the GIL over every 5 ms, which gives more ticks than the threshold.)"""
    ticks, seconds = _ticks_during(_long_call("held"))
    assert seconds > 0.3, "the run is long enough to tell"
    assert ticks < 10, (ticks, seconds)


def test_the_table_prints_each_column_under_its_heading() -> None:
    p = hopper.Params.default()
    stroke = hopper.simulate(p, hops=3, control=0.13)
    law = hopper.control.PID(setpoint=0.15, kp=3.0, ki=2.0, initial=0.8)
    duty = hopper.simulate(p, hops=3, control=law, control_variable="duty")
    columns = [
        ("hop", 0, 1.0),
        ("control", 4, 1.0),
        ("apex_time_s", 4, 1.0),
        ("apex_foot_height_m", 4, 1.0),
        ("apex_body_height_m", 4, 1.0),
        ("min_stroke_m", 4, 1.0),
        ("peak_pressure_pa", 1, 1e3),  # printed in kPa
    ]
    heights = ["apex t [s]", "foot [m]", "body [m]", "min x [m]", "P max [kPa]"]
    for res, headings in (
        (stroke, ["hop", "control", *heights]),
        (duty, ["hop", "control", "set [m]", *heights]),
    ):
        header, *rows = res.table().splitlines()
        assert header.split() == " ".join(headings).split()
        assert len(rows) == res.n_hops == 3
        cells = np.array([[float(cell) for cell in row.split()] for row in rows])
        expected = list(columns)
        if "set [m]" in headings:
            expected.insert(2, ("setpoint_m", 3, 1.0))
        assert cells.shape == (3, len(expected))
        for j, (name, decimals, unit) in enumerate(expected):
            printed = [float(f"{v / unit:.{decimals}f}") for v in res.hops[name]]
            np.testing.assert_array_equal(cells[:, j], printed, err_msg=name)
    # The columns differ: a swapped column would show.
    assert not np.allclose(stroke.hops["min_stroke_m"], stroke.hops["max_stroke_m"], atol=1e-3)


def test_simulate_many_of_no_parameter_sets_is_no_runs() -> None:
    assert hopper.simulate_many([], hops=3, control=0.13) == []
    assert hopper.simulate_many([], hops=3, control=0.13, threads=1) == []
