"""Event handling on the cases where hybrid integrators have failed elsewhere (field notes)."""

from __future__ import annotations

import numpy as np
import pytest

import hopper


def test_simultaneous_events_are_all_applied() -> None:
    """With no valve delay, the exhaust command at lift-off switches the valve at that instant."""
    p = hopper.Params.default().replace(valve_delay_s=0.0)
    res = hopper.simulate(p, hops=5, control=0.12, record=True)
    assert res.n_hops == 5
    h = res.hops
    np.testing.assert_array_equal(h["exhaust_time_s"], h["liftoff_time_s"])
    tr = res.trajectory
    for t_lo in h["liftoff_time_s"]:
        after = np.flatnonzero(tr["time_s"] >= t_lo)[0]
        assert tr["valve"][after] == 2, "the valve exhausts at the lift-off instant"
        assert not tr["ground_contact"][after]


def test_pwm_edges_are_hit_exactly() -> None:
    p = hopper.Params.default().replace(valve_delay_s=0.0, pwm_frequency_hz=200.0)
    res = hopper.simulate(p, hops=3, control=0.6, timing="touchdown", record=True)
    assert res.n_hops == 3
    tr = res.trajectory
    switch = np.flatnonzero(np.diff(tr["valve"].astype(int)) != 0) + 1
    for hop in range(res.n_hops):
        start = res.hops["pressurise_time_s"][hop]
        end = res.hops["exhaust_time_s"][hop]
        edges = tr["time_s"][switch]
        edges = edges[(edges >= start) & (edges < end)]
        assert edges.size >= 4
        # On at start + n / f, off at start + (n + duty) / f.
        phase = np.mod((edges - start) * 200.0, 1.0)
        near = np.minimum(np.abs(phase - 0.6), np.minimum(phase, 1.0 - phase))
        assert np.max(near) < 1e-9, phase


def test_no_duplicate_or_backward_times_in_a_long_run() -> None:
    res = hopper.simulate(hopper.Params.default(), hops=300, control=0.12, record=True)
    assert res.status == "completed"
    t = res.trajectory["time_s"]
    gaps = np.diff(t)
    assert np.all(gaps >= 0.0)
    # A time appears twice only at a valve switch (the state before and after it, equal but for
    # the valve); otherwise points are apart by much more than the 1e-12 s event tolerance.
    same = np.flatnonzero(gaps == 0.0)
    assert same.size > 0 and np.all(res.trajectory["valve"][same] != res.trajectory["valve"][same + 1])
    for key in ("foot_height_m", "body_height_m", "pressure_pa"):
        np.testing.assert_array_equal(res.trajectory[key][same], res.trajectory[key][same + 1])
    assert gaps[gaps > 0].min() > 1e-9
    assert np.all(np.diff(res.hops["apex_time_s"]) > 0.05)
    # The apex states sit exactly at zero centre-of-mass velocity, hop after hop.
    p = res.params
    m1, m2 = p.leg_mass_kg, p.body_mass_kg
    tr = res.trajectory
    idx = np.searchsorted(t, res.hops["apex_time_s"])
    v_com = (m1 * tr["foot_velocity_m_s"][idx] + m2 * tr["body_velocity_m_s"][idx]) / (m1 + m2)
    assert np.max(np.abs(v_com)) < 1e-9


@pytest.mark.slow
def test_many_hops_run_without_a_failure() -> None:
    """Millions of integrations are the normal case: a long run with a control that varies hop
    to hop never hits an event-location failure."""
    rng = np.random.default_rng(7)
    controls = rng.uniform(0.09, 0.145, size=30_000)
    res = hopper.simulate(hopper.Params.default(), hops=controls.size, control=controls)
    assert res.status == "completed" and res.n_hops == controls.size
    assert np.all(np.isfinite(res.hops["apex_foot_height_m"]))
    assert np.all(np.diff(res.hops["apex_time_s"]) > 0.0)


@pytest.mark.slow
def test_long_undamped_bouncing_neither_falls_through_nor_drifts(conservative) -> None:
    res = hopper.simulate(conservative, hops=400, timing="closed", initial_foot_height_m=0.2, rtol=1e-8)
    assert res.status == "completed" and res.n_hops == 400
    e = res.hops["apex_energy_j"]
    assert np.max(np.abs(e - e[0])) / e[0] < 1e-6
    assert np.min(res.hops["apex_foot_height_m"]) > 0.0
    assert res.final_state[0] > -0.05, "the foot stays near the ground surface"


def test_damped_bounces_settle_in_finite_time() -> None:
    """Soft contacts give a finite contact time: a dropped robot settles (no Zeno accumulation)."""
    res = hopper.simulate(
        hopper.Params.default(), hops=50, timing="closed", initial_foot_height_m=0.5, hop_timeout_s=2.0
    )
    assert res.status == "stalled"
    assert res.stats["events"] < 2_000


def test_too_many_events_at_one_instant_is_a_chattering_error_with_time_and_state() -> None:
    """The Zeno guard reaches Python: at a touchdown from flight the ground contact closes and
    breaks the stick of leg and body at one instant, two events where a bound of one is set; the
    default bound (64) lets the same run through."""
    p = hopper.Params.default()
    with pytest.raises(hopper.errors.ChatteringError) as info:
        hopper.simulate(p, hops=2, control=0.12, max_events_per_instant=1)
    err = info.value
    assert isinstance(err, hopper.SolverError)
    ok = hopper.simulate(p, hops=2, control=0.12)
    assert ok.n_hops == 2
    assert err.t == pytest.approx(ok.hops["touchdown_time_s"][1], abs=1e-9), "the first touchdown from flight"
    assert len(err.state) == 5 and np.all(np.isfinite(err.state))
    assert abs(err.state[0]) < 1e-9, "the foot at the ground"
    for bad in (0, -1, 1.5, True):
        with pytest.raises(hopper.ParameterError, match="max_events_per_instant"):
            hopper.simulate(p, hops=1, control=0.12, max_events_per_instant=bad)


@pytest.mark.parametrize(
    ("method", "steps", "rhs"), [("auto", 140, 950), ("rodas5p", 135, 1200)], ids=["auto", "rodas5p"]
)
def test_the_work_per_hop_stays_bounded_across_its_events(method: str, steps: int, rhs: int) -> None:
    """A one-step method restarts at an event at the step size it had (field notes: multistep
    methods drop to order 1 at every event). 18 events a hop: a restart that fell back to a small
    step, or to a first-order start, at each of them would add tens of steps a hop. Counts, not
    time: the same on every machine (today 110 steps and 735 right-hand sides a hop with auto,
    106 and 960 with Rodas5P)."""
    res = hopper.simulate(hopper.Params.default(), hops=50, control=0.13, method=method)
    per_hop = {k: v / res.n_hops for k, v in res.stats.items()}
    assert per_hop["events"] >= 17, per_hop
    assert per_hop["steps"] < steps and per_hop["rhs_evaluations"] < rhs, per_hop


def test_a_robot_stopped_under_the_fastest_pwm_is_reported_stalled() -> None:
    # At 1e5 Hz the PWM edges of a robot that had stopped on the ground used up the hop's steps
    # (a TooManyStepsError); the range now stops at 1e4 Hz, where it stalls as any other.
    p = hopper.Params.default()
    fastest = p.replace(pwm_frequency_hz=1e4)
    res = hopper.simulate(fastest, hops=5, control=0.3, timing="touchdown")
    assert res.status == "stalled" and res.n_hops >= 1
    with pytest.raises(hopper.ParameterError, match="pwm_frequency_hz"):
        p.replace(pwm_frequency_hz=1e5)
