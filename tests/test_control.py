"""Closed-loop control: the laws in the loop, saturation, Python controllers, batches, analyses."""

from __future__ import annotations

import math

import numpy as np
import pytest

import hopper
from hopper import analysis
from hopper.control import PD, PID, RLS, Band, NeuroPD, Sensors, control_limits, settling_hops, step_responses
from hopper.errors import ParameterError

PARAMS = hopper.Params.default()


def test_pd_on_the_stroke_reaches_and_holds_the_setpoint() -> None:
    res = hopper.simulate(PARAMS, hops=25, control=PD(setpoint=0.2, kp=0.3, kd=0.3, initial=0.14))
    h = res.hops
    np.testing.assert_array_equal(h["setpoint_m"], 0.2)
    assert abs(h["apex_foot_height_m"][-1] - 0.2) < 2e-3
    steps = step_responses(h)
    assert steps.hops_to_settle[0] is not None and steps.hops_to_settle[0] <= 5


def test_each_step_response_is_judged_up_to_the_next_setpoint_change() -> None:
    # Inside the band from the second hop of each step (2 hops to settle, 1 = already inside);
    # the climb to the second set-point does not unsettle the first step.
    hops = {
        "setpoint_m": [0.2, 0.2, 0.2, 0.2, 0.3, 0.3, 0.3],
        "apex_foot_height_m": [0.1, 0.2, 0.201, 0.199, 0.25, 0.3, 0.3],
    }
    steps = step_responses(hops)
    assert steps.change_hops == [0, 4] and steps.setpoints_m == [0.2, 0.3]
    assert steps.hops_to_settle == [2, 2]


def test_ziegler_nichols_gains_make_pd_settle_before_p() -> None:
    """The paper's finding (Fig 5: PD 5 hops, P 9): with the tuned gains PD settles earlier."""
    zn = analysis.ziegler_nichols(PARAMS, 0.2, 0.14, 0.125)
    assert zn.gain < 0, "pressurising later (smaller stroke) raises the apex on this branch"
    assert zn.pd.kd > 0 and zn.pd.kp > 0 and zn.p.kp > 0
    settle = {}
    for name, law in (("P", zn.p), ("PD", zn.pd)):
        res = hopper.simulate(PARAMS, hops=30, control=law)
        settle[name] = step_responses(res.hops).hops_to_settle[0]
    assert settle["PD"] is not None and settle["P"] is not None
    assert settle["PD"] < settle["P"], settle


def test_pid_on_the_duty_cycle_reaches_0_2_m() -> None:
    law = PID(setpoint=0.2, kp=3.0, ki=2.0, initial=0.5)
    res = hopper.simulate(PARAMS, hops=25, control=law, control_variable="duty")
    h = res.hops["apex_foot_height_m"]
    assert abs(h[-1] - 0.2) < 3e-3
    n = settling_hops(h, res.hops["setpoint_m"])
    assert n is not None and n <= 10


def test_anti_windup_limits_the_overshoot_after_saturation() -> None:
    """From a standing start the duty cycle saturates at 1 for several hops; without anti-windup
    the integral keeps growing and the apex overshoots further."""
    common = {"setpoint": 0.2, "kp": 1.0, "ki": 1.5, "initial": 0.5}
    with_aw = hopper.simulate(PARAMS, hops=25, control=PID(**common), control_variable="duty")
    without = hopper.simulate(PARAMS, hops=25, control=PID(**common, windup="none"), control_variable="duty")
    assert np.count_nonzero(without.hops["control"] == 1.0) >= 3, "the test needs saturation"
    assert np.count_nonzero(with_aw.hops["control"] == 1.0) < np.count_nonzero(without.hops["control"] == 1.0)
    assert without.hops["apex_foot_height_m"].max() > with_aw.hops["apex_foot_height_m"].max() + 0.003
    for res in (with_aw, without):
        assert abs(res.hops["apex_foot_height_m"][-1] - 0.2) < 5e-3


def test_unreachable_setpoints_saturate_without_nan() -> None:
    """A set-point above what the actuator can reach leaves the control at its limit."""
    res = hopper.simulate(PARAMS, hops=15, control=PD(setpoint=0.5, kp=0.3, kd=0.1, initial=0.14))
    assert np.all(np.isfinite(res.hops["control"]))
    assert res.hops["control"][-1] == pytest.approx(PARAMS.control_stroke_min_m)
    low = hopper.simulate(
        PARAMS, hops=15, control=PID(setpoint=0.01, kp=2.0, ki=1.0), control_variable="duty"
    )
    assert np.all(np.isfinite(low.hops["control"]))


@pytest.mark.parametrize(
    ("make", "name"),
    [
        (lambda: PD(setpoint=0.2, kp=float("nan")), "kp"),
        (lambda: PD(setpoint=0.2, kp=-1.0), "kp"),
        (lambda: PID(setpoint=0.2, ki=float("inf")), "ki"),
        (lambda: PD(setpoint=-0.1), "setpoint"),
        (lambda: PD(setpoint=[(0.0, 0.2), (0.0, 0.1)]), "setpoint"),
        (lambda: PD(setpoint=0.2, sign=2.0), "sign"),
        (lambda: PD(setpoint=0.2, limits=(1.0, 0.0)), "limits"),
        (lambda: PID(setpoint=0.2, windup="sometimes"), "windup"),
        (lambda: NeuroPD(setpoint=0.2, mode="sometimes"), "mode"),
        (lambda: RLS(forgetting=0.0), "forgetting"),
        (lambda: RLS(initial_covariance=-1.0), "initial_covariance"),
        (lambda: Sensors(ir_rate_hz=0.0), "ir_rate_hz"),
        (lambda: Sensors(ir_noise_m=-1.0), "ir_noise_m"),
        (lambda: Sensors(encoder_resolution_m="fine"), "encoder_resolution_m"),
    ],
)
def test_bad_controllers_are_rejected_when_made_naming_the_field(make, name) -> None:
    # When made, not when a run starts: the traceback points at the mistake.
    with pytest.raises(ParameterError, match=name) as info:
        make()
    assert info.value.name == name


def test_a_controller_is_checked_against_the_robot_when_a_run_starts() -> None:
    # A duty net cannot drive the stroke: that depends on the run, so it fails there.
    law = NeuroPD(setpoint=0.15)
    with pytest.raises(hopper.errors.ModelFileError, match="the run controls the stroke"):
        hopper.simulate(PARAMS, hops=2, control=law)


def test_setpoint_schedule_steps_on_the_fly() -> None:
    schedule = [(0, 0.2), (10, 0.19), (20, 0.21)]
    res = hopper.simulate(PARAMS, hops=30, control=PD(setpoint=schedule, kp=0.3, kd=0.3, initial=0.14))
    np.testing.assert_array_equal(
        res.hops["setpoint_m"][[0, 9, 10, 19, 20, 29]], [0.2, 0.2, 0.19, 0.19, 0.21, 0.21]
    )
    steps = step_responses(res.hops)
    assert steps.change_hops == [0, 10, 20]
    assert all(n is not None for n in steps.hops_to_settle)


class HalvingController:
    """A Python controller: pressurise at a stroke that moves halfway to its target each hop."""

    def __init__(self) -> None:
        self.calls: list[tuple[int, float | None]] = []
        self.stroke = 0.145

    def control(self, index: int, last_hop: dict[str, float] | None) -> float:
        self.calls.append((index, None if last_hop is None else last_hop["apex_foot_height_m"]))
        self.stroke += 0.5 * (0.125 - self.stroke)
        return self.stroke

    def setpoint(self, index: int, start_s: float) -> float:
        return 0.2


def test_a_python_object_is_a_controller() -> None:
    c = HalvingController()
    res = hopper.simulate(PARAMS, hops=6, control=c)
    assert [i for i, _ in c.calls] == list(range(6))
    assert c.calls[0][1] is None
    np.testing.assert_allclose([h for _, h in c.calls[1:]], res.hops["apex_foot_height_m"][:5])
    np.testing.assert_array_equal(res.hops["setpoint_m"], 0.2)


def test_a_python_controller_error_propagates() -> None:
    class Broken:
        def control(self, index: int, last_hop: object) -> float:
            if index == 2:
                raise RuntimeError("sensor unplugged")
            return 0.13

    with pytest.raises(RuntimeError, match="sensor unplugged"):
        hopper.simulate(PARAMS, hops=5, control=Broken())


def test_batches_are_identical_for_any_thread_count() -> None:
    robots = analysis.perturbed(PARAMS, 12, seed=3)
    law = PD(setpoint=0.2, kp=0.3, kd=0.3, initial=0.14)
    one = hopper.simulate_many(robots, hops=8, control=law, threads=1)
    two = hopper.simulate_many(robots, hops=8, control=law, threads=2)
    for a, b in zip(one, two, strict=True):
        assert a.status == b.status
        for key in ("apex_foot_height_m", "control", "apex_time_s"):
            np.testing.assert_array_equal(a.hops[key], b.hops[key])
    # And equal to one run on its own.
    alone = hopper.simulate(robots[5], hops=8, control=law)
    np.testing.assert_array_equal(alone.hops["apex_foot_height_m"], one[5].hops["apex_foot_height_m"])


def test_perturbed_draws_depend_only_on_the_seed() -> None:
    a = analysis.perturbed(PARAMS, 5, seed=11)
    b = analysis.perturbed(PARAMS, 5, seed=11)
    assert a == b and a != analysis.perturbed(PARAMS, 5, seed=12)
    for p in a:
        assert abs(p.body_mass_kg / PARAMS.body_mass_kg - 1.0) <= 0.10 + 1e-12


def test_lower_bound_is_never_beaten() -> None:
    hop_map = analysis.one_hop_map(PARAMS, np.linspace(0.0, 0.3, 13), np.linspace(0.0, 1.0, 11), "duty")
    bound = analysis.fewest_hops(hop_map, 0.0, 0.2)
    assert bound is not None and bound >= 1
    for law in (
        PID(setpoint=0.2, kp=3.0, ki=2.0, initial=0.5),
        PID(setpoint=0.2, kp=1.0, ki=0.5, initial=1.0),
    ):
        res = hopper.simulate(PARAMS, hops=25, control=law, control_variable="duty")
        achieved = settling_hops(res.hops["apex_foot_height_m"], res.hops["setpoint_m"])
        assert achieved is not None and achieved >= bound


def test_monte_carlo_reports_hops_to_settle_per_controller() -> None:
    mc = analysis.closed_loop_monte_carlo(
        PARAMS,
        {"PID": (PID(setpoint=0.15, kp=3.0, ki=2.0, initial=0.5), "duty")},
        runs=16,
        hops=20,
        seed=1,
    )
    h = mc.hops_to_settle["PID"]
    assert h.shape == (16,)
    assert np.all(np.isfinite(h)) and np.all(h <= 10)
    assert "| PID |" in mc.table()


def test_sensors_add_noise_lag_and_follow_the_seed() -> None:
    from hopper.control import Sensors

    law = PD(setpoint=0.2, kp=0.3, kd=0.3, initial=0.14)
    a = hopper.simulate(PARAMS, hops=12, control=law, sensors=Sensors(), seed=5)
    b = hopper.simulate(PARAMS, hops=12, control=law, sensors=Sensors(), seed=5)
    c = hopper.simulate(PARAMS, hops=12, control=law, sensors=Sensors(), seed=6)
    np.testing.assert_array_equal(a.hops["measured_apex_m"], b.hops["measured_apex_m"])
    assert not np.array_equal(a.hops["measured_apex_m"], c.hops["measured_apex_m"])
    error = a.hops["measured_apex_m"] - a.hops["apex_foot_height_m"]
    assert 1e-4 < np.abs(error).max() < 0.01, error
    # The controller acts on the measurement, so the true apex still holds near the set-point.
    assert abs(np.mean(a.hops["apex_foot_height_m"][-4:]) - 0.2) < 0.01
    exact = hopper.simulate(
        PARAMS,
        hops=5,
        control=0.13,
        sensors=Sensors(ir_noise_m=0.0, ir_cutoff_hz=0.0, encoder_resolution_m=0.0),
    )
    # Sampling at 500 Hz alone misses the apex by at most the height change within 2 ms.
    np.testing.assert_allclose(exact.hops["measured_apex_m"], exact.hops["apex_foot_height_m"], atol=2e-5)
    with pytest.raises(ParameterError, match="ir_cutoff_hz"):
        hopper.simulate(PARAMS, hops=2, control=0.13, sensors=Sensors(ir_cutoff_hz=400.0))


@pytest.mark.parametrize("setpoint", [0.1, 0.15, 0.18, 0.2])
def test_the_shipped_neuro_pd_brings_the_robot_up_from_rest(setpoint: float) -> None:
    # From rest the first apexes lie far below the hops the duty net was trained on, where it
    # asks for controls that would stop the robot: those are not applied.
    res = hopper.simulate(
        hopper.Params.default(), hops=12, control=NeuroPD(setpoint=setpoint), control_variable="duty"
    )
    assert res.status == "completed"
    assert abs(res.hops["apex_foot_height_m"][-1] - setpoint) < 0.015


# --- argument checks --------------------------------------------------------------------------


@pytest.mark.parametrize("setpoint", [np.float32(0.2), np.float64(0.2), np.int64(1), np.array(0.2), 1])
def test_numpy_scalar_setpoints_are_numbers(setpoint) -> None:
    law = PD(setpoint=setpoint, initial=0.14)
    assert law.spec()["setpoints"] == [(0.0, float(setpoint))]
    res = hopper.simulate(PARAMS, hops=2, control=law)
    np.testing.assert_array_equal(res.hops["setpoint_m"], float(setpoint))


@pytest.mark.parametrize(
    "setpoint",
    [
        None,
        "x",
        b"x",
        [],
        [0.2],
        [(0, 0.2, 1)],
        [("0", 0.2)],
        [(0, True)],
        {0: 0.2},
        [(5, 0.2)],  # no height before the first change point
        [(0, 0.2), (float("nan"), 0.1)],
        [(0, 0.2), (10, 0.19), (5, 0.21)],  # change points must increase
        float("nan"),
        11.0,  # above 10 m
    ],
)
def test_bad_setpoints_are_rejected_naming_setpoint(setpoint) -> None:
    with pytest.raises(ParameterError, match="setpoint") as err:
        PD(setpoint=setpoint)
    assert err.value.name == "setpoint"


def test_setpoints_follow_the_schedule_from_hop_0() -> None:
    law = PD(setpoint=np.array([[0, 0.2], [10, 0.19], [20, 0.21]]))
    res = hopper.simulate(
        PARAMS, hops=30, control=PD(setpoint=[(0, 0.2), (10, 0.19), (20, 0.21)], initial=0.14)
    )
    np.testing.assert_array_equal(law.setpoints(30), res.hops["setpoint_m"])
    assert PD(setpoint=0.2).setpoints(0).shape == (0,)
    with pytest.raises(ParameterError) as err:
        PD(setpoint=0.2).setpoints(2.5)
    assert err.value.name == "n_hops"
    with pytest.raises(ParameterError) as err:
        PD(setpoint=0.2, basis="time").setpoints(3)
    assert err.value.name == "basis"


def test_limits_are_any_pair() -> None:
    as_tuple = hopper.simulate(PARAMS, hops=4, control=PD(setpoint=0.2, limits=(0.12, 0.14)))
    for limits in ([0.12, 0.14], np.array([0.12, 0.14])):
        res = hopper.simulate(PARAMS, hops=4, control=PD(setpoint=0.2, limits=limits))
        np.testing.assert_array_equal(res.hops["control"], as_tuple.hops["control"])


@pytest.mark.parametrize(
    ("make", "name"),
    [
        (lambda: PD(setpoint=0.2, limits=(0.12,)), "limits"),
        (lambda: PD(setpoint=0.2, limits=0.12), "limits"),
        (lambda: PD(setpoint=0.2, limits=("a", "b")), "limits"),
        (lambda: PD(setpoint=0.2, basis=1), "basis"),
        (lambda: PD(setpoint=0.2, basis="hops"), "basis"),
        (lambda: PD(setpoint=0.2, initial=float("nan")), "initial"),
        (lambda: PD(setpoint=0.2, initial="0.13"), "initial"),
        (lambda: PID(setpoint=0.2, windup=1), "windup"),
        (lambda: NeuroPD(setpoint=0.2, mode=1), "mode"),
        (lambda: NeuroPD(setpoint=0.2, mode="sometimes"), "mode"),
        (lambda: NeuroPD(setpoint=0.2, model=None), "model"),
        (lambda: NeuroPD(setpoint=0.2, model=1.0), "model"),
        (lambda: NeuroPD(setpoint=0.2, model=b"junk"), "model"),
        (lambda: NeuroPD(setpoint=0.2, model=""), "model"),
        (lambda: NeuroPD(setpoint=0.2, adapt=1), "adapt"),
        (lambda: NeuroPD(setpoint=0.2, adapt={"forgetting": 0.9}), "adapt"),
        (lambda: NeuroPD(setpoint=0.2, band=1), "band"),
        (lambda: NeuroPD(setpoint=0.2, band=(0.05, 0.01)), "band"),
        (lambda: NeuroPD(setpoint=0.2, initial_apex_m="x"), "initial_apex_m"),
        (lambda: NeuroPD(setpoint=0.2, initial_apex_m=float("nan")), "initial_apex_m"),
        (lambda: NeuroPD(setpoint=0.2, initial_apex_m=float("inf")), "initial_apex_m"),
        (lambda: NeuroPD(setpoint=0.2, initial_apex_m=-1.0), "initial_apex_m"),
        (lambda: NeuroPD(setpoint=0.2, initial_apex_m=1e300), "initial_apex_m"),
    ],
)
def test_bad_controller_fields_are_rejected_by_the_argument_name(make, name) -> None:
    with pytest.raises(ParameterError, match=name) as err:
        hopper.simulate(PARAMS, hops=2, control=make(), control_variable="duty")
    assert err.value.name == name


def test_a_neuro_pd_takes_its_documented_options() -> None:
    law = NeuroPD(setpoint=0.15, initial_apex_m=np.float32(0.0), band=Band(0.1, 0.0), adapt=RLS())
    res = hopper.simulate(PARAMS, hops=6, control=law, control_variable="duty")
    assert res.status == "completed"


@pytest.mark.parametrize(
    ("kwargs", "name"),
    [
        ({"relative": float("nan")}, "relative"),
        ({"relative": -0.05}, "relative"),
        ({"relative": "5 %"}, "relative"),
        ({"relative": None}, "relative"),
        ({"absolute_m": -1.0}, "absolute_m"),
        ({"absolute_m": float("inf")}, "absolute_m"),
        ({"relative": 0.0, "absolute_m": 0.0}, "absolute_m"),  # no width at all
    ],
)
def test_a_band_checks_its_widths(kwargs, name) -> None:
    with pytest.raises(ParameterError, match=name) as err:
        Band(**kwargs)
    assert err.value.name == name


def test_a_band_of_numpy_numbers_is_a_band_of_floats() -> None:
    band = Band(np.float32(0.25), 0)
    assert band == Band(0.25, 0.0) and type(band.relative) is float
    assert settling_hops([0.1, 0.2], [0.2, 0.2], 0, band) == 2


@pytest.mark.parametrize(
    ("args", "kwargs", "name"),
    [
        ((None, None), {}, "heights"),
        ((0.2, 0.2), {}, "heights"),  # scalars, not series
        (([[0.2]], [[0.2]]), {}, "heights"),
        ((["x"], [0.2]), {}, "heights"),
        (([float("inf")], [0.2]), {}, "heights"),
        (([True, True], [0.2, 0.2]), {}, "heights"),  # bools are not heights
        (([0.2], [float("nan")]), {}, "setpoints"),
        (([0.2, 0.2], [0.2]), {}, "setpoints"),
        (([0.2, 0.2], [0.2, 0.2]), {"start": 1.5}, "start"),
        (([0.2, 0.2], [0.2, 0.2]), {"start": -1}, "start"),
        (([0.2, 0.2], [0.2, 0.2]), {"start": 2}, "start"),
        (([0.2, 0.2], [0.2, 0.2]), {"start": 2**70}, "start"),
        (([0.2, 0.2], [0.2, 0.2]), {"band": None}, "band"),
        (([0.2, 0.2], [0.2, 0.2]), {"band": 0.05}, "band"),
    ],
)
def test_settling_hops_rejects_bad_series_by_name(args, kwargs, name) -> None:
    with pytest.raises(ParameterError, match=name) as err:
        settling_hops(*args, **kwargs)
    assert err.value.name == name


def test_settling_hops_takes_lists_and_empty_series() -> None:
    assert settling_hops([0.1, 0.2, 0.2], [0.2, 0.2, 0.2]) == 2
    assert settling_hops([0.1, 0.2, 0.2], [0.2, 0.2, 0.2], start=1) == 1
    assert settling_hops([], []) is None
    # step_responses counts the same way.
    nan_run = {"setpoint_m": [0.2] * 4 + [0.1] * 2, "apex_foot_height_m": [0.2, np.nan, 0.2, 0.2, 0.1, 0.1]}
    assert step_responses(nan_run).hops_to_settle == [3, 1]
    # A lost reading (NaN) counts as outside the band, it does not stop the count.
    assert settling_hops([0.2, float("nan"), 0.2, 0.2], [0.2] * 4) == 3
    assert settling_hops([0.2, 0.2, float("nan")], [0.2] * 3) is None


@pytest.mark.parametrize(
    "hops",
    [
        {},
        None,
        [0.2, 0.2],
        {"setpoint_m": [0.2, 0.2]},
        {"setpoint_m": [0.2, 0.2], "apex_foot_height_m": [0.2]},
        {"setpoint_m": [[0.2]], "apex_foot_height_m": [[0.2]]},
        {"setpoint_m": ["x"], "apex_foot_height_m": [0.2]},
        {"setpoint_m": [float("nan")], "apex_foot_height_m": [0.2]},  # open loop: no set-points
        {"setpoint_m": [0.2], "apex_foot_height_m": [float("inf")]},  # NaN is a lost reading, inf is not
    ],
)
def test_step_responses_rejects_records_without_the_columns(hops) -> None:
    with pytest.raises(ParameterError) as err:
        step_responses(hops)
    assert err.value.name == "hops"


def test_step_responses_takes_list_columns() -> None:
    res = hopper.simulate(PARAMS, hops=20, control=PD(setpoint=[(0, 0.2), (10, 0.19)], initial=0.14))
    as_lists = {k: v.tolist() for k, v in res.hops.items()}
    assert step_responses(as_lists) == step_responses(res.hops)
    with pytest.raises(ParameterError) as err:
        step_responses(res.hops, band=None)
    assert err.value.name == "band"


@pytest.mark.parametrize("params", [None, "default", {}])
def test_control_limits_need_a_parameter_set(params) -> None:
    with pytest.raises(ParameterError, match="params") as err:
        control_limits(params, "stroke")
    assert err.value.name == "params"


# --- the shared checks: one option check, bools refused in every series ------------------------


def test_choice_names_the_argument_and_lists_the_options() -> None:
    from hopper._checks import choice

    assert choice("basis", "time", ("hop", "time")) == "time"
    for bad in ("hops", "", 1, None, b"hop", ["hop"]):
        with pytest.raises(ParameterError, match=r"basis must be one of 'hop', 'time', got ") as err:
            choice("basis", bad, ("hop", "time"))
        assert err.value.name == "basis"
        assert isinstance(err.value, ValueError)


@pytest.mark.parametrize("variable", ["force", "", None, 1, "Duty"])
def test_control_limits_name_an_unknown_control_variable(variable) -> None:
    with pytest.raises(ParameterError, match="control_variable must be one of 'stroke', 'duty'") as err:
        control_limits(PARAMS, variable)
    assert err.value.name == "control_variable"


def test_control_limits_of_both_variables() -> None:
    assert control_limits(PARAMS, "duty") == (PARAMS.duty_cycle_min, PARAMS.duty_cycle_max)
    assert control_limits(PARAMS, "stroke") == (PARAMS.control_stroke_min_m, PARAMS.control_stroke_max_m)


def test_the_controllers_options_use_the_shared_message() -> None:
    for make, name, options in (
        (lambda: PD(setpoint=0.2, basis="hops"), "basis", "'hop', 'time'"),
        (lambda: PID(setpoint=0.2, windup="sometimes"), "windup", "'clamp', 'none'"),
        (lambda: NeuroPD(setpoint=0.2, mode="sometimes"), "mode", "'on_change', 'feedforward'"),
    ):
        with pytest.raises(ParameterError, match=f"{name} must be one of {options}") as err:
            make()
        assert err.value.name == name


def test_step_responses_refuses_bool_columns_but_takes_exact_numbers() -> None:
    from fractions import Fraction

    res = hopper.simulate(PARAMS, hops=12, control=PD(setpoint=[(0, 0.2), (6, 0.19)], initial=0.14))
    # np.asarray(True, dtype=float) is 1.0: before the shared check a bool set-point passed.
    flags = {**res.hops, "setpoint_m": [True] * res.hops["setpoint_m"].size}
    with pytest.raises(ParameterError, match="real numbers") as err:
        step_responses(flags)
    assert err.value.name == "hops"
    exact = {**res.hops, "setpoint_m": [Fraction(s).limit_denominator(1000) for s in res.hops["setpoint_m"]]}
    assert step_responses(exact) == step_responses(res.hops)


def test_settling_series_name_the_first_bad_value() -> None:
    with pytest.raises(ParameterError, match=r"setpoints must be finite, got inf at index 2") as err:
        settling_hops([0.2, 0.2, 0.2], [0.2, 0.2, float("inf")])
    assert err.value.name == "setpoints"
    with pytest.raises(ParameterError, match=r"heights must be finite, got inf at index 1"):
        settling_hops([0.2, float("inf")], [0.2, 0.2])
    assert settling_hops([0.2, float("nan"), 0.2], [0.2, 0.2, 0.2]) == 3  # NaN: a lost reading
    with pytest.raises(ParameterError, match=r"heights must be a 1-D array of numbers, got shape \(1, 2\)"):
        settling_hops([[0.2, 0.2]], [0.2, 0.2])
    with pytest.raises(ParameterError, match="heights must be real numbers") as err:
        settling_hops([True, 0.2], [0.2, 0.2])
    assert err.value.name == "heights"


def test_the_inverse_map_pd_checks_its_map_gains_and_limits() -> None:
    from hopper.analysis import OneHopMap
    from hopper.control import InverseMapPD

    good = OneHopMap([0.1, 0.2], [0.4, 1.0], [[0.1, 0.2], [0.15, 0.25]], "duty")
    unsorted = OneHopMap([0.2, 0.1], [0.4, 1.0], [[0.1, 0.2], [0.15, 0.25]], "duty")
    backwards = OneHopMap([0.1, 0.2], [1.0, 0.4], [[0.2, 0.1], [0.25, 0.15]], "duty")
    args = {"setpoint": 0.2, "kp": 1.0, "kd": 0.5, "sign": 1.0, "limits": (0.0, 1.0)}
    law = InverseMapPD(good, **args)
    assert law.limits == (0.0, 1.0)
    for bad_map in (unsorted, backwards, {"heights_m": [0.1]}):
        with pytest.raises(hopper.ParameterError, match="hop_map") as err:
            InverseMapPD(bad_map, **args)
        assert err.value.name == "hop_map"
    for name, value in (("kp", math.nan), ("kd", True), ("sign", math.inf), ("limits", (1.0, 0.0))):
        with pytest.raises(hopper.ParameterError, match=name) as err:
            InverseMapPD(good, **{**args, name: value})
        assert err.value.name == name


def test_the_inverse_map_pd_jumps_holds_then_follows_eq_20() -> None:
    from hopper.analysis import OneHopMap
    from hopper.control import InverseMapPD

    # From 0.2 m the map reaches 0.15 m at duty 0.4 and 0.25 m at 1.0: 0.2 m holds at 0.7.
    hop_map = OneHopMap([0.1, 0.2], [0.4, 1.0], [[0.1, 0.2], [0.15, 0.25]], "duty")
    law = InverseMapPD(hop_map, setpoint=0.2, kp=1.0, kd=0.5, sign=1.0, limits=(0.0, 1.0))
    assert law.control(0, None) == 1.0  # from the ground (the map's lowest row) to 0.2 m: the top
    hold = law.control(1, {"measured_apex_m": 0.15})
    assert hold == pytest.approx(0.7, abs=1e-3)
    # Then u += sign (kp (H_d - H_i) - kd (H_i - H_{i-1})): rising 3 cm to 0.18 m damps the step.
    after = law.control(2, {"measured_apex_m": 0.18})
    assert after - hold == pytest.approx(1.0 * 0.02 - 0.5 * 0.03, abs=1e-12)
    falling = law.control(3, {"measured_apex_m": 0.17})
    assert falling - after == pytest.approx(1.0 * 0.03 + 0.5 * 0.01, abs=1e-12)


def test_a_neuro_pd_loads_its_net_once(monkeypatch) -> None:
    from hopper import neural

    loads = []
    real_load = neural.Network.load
    monkeypatch.setattr(neural.Network, "load", staticmethod(lambda m: loads.append(m) or real_load(m)))
    law = NeuroPD(setpoint=0.15)
    res = hopper.simulate(PARAMS, hops=3, control=law, control_variable="duty")
    hopper.simulate(PARAMS, hops=3, control=law, control_variable="duty")
    assert res.status == "completed" and loads == ["default"]
