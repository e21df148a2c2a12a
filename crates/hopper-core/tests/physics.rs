//! Physics checks on the shared test problems: energy conservation and the settling drop test.

use hopper_core::model::{FOOT_V, PRESSURE};
use hopper_core::sim::{RunStatus, Simulation};
use hopper_core::testing::{conservative_drop, drop_test};

#[test]
fn energy_is_an_invariant_without_dissipation() {
    let (params, mut options) = conservative_drop();
    options.rtol = 1e-8;
    let mut sim = Simulation::new(&params, options).unwrap();
    let initial = sim.model().energy(&sim.modes(), &sim.state());
    let result = sim
        .run(20, &mut hopper_core::sim::FixedControls(vec![0.0]), None)
        .unwrap();
    assert_eq!(result.status, RunStatus::Completed);
    for hop in &result.hops {
        let drift = (hop.apex_energy_j - initial).abs() / initial;
        assert!(drift < 1e-6, "hop {}: relative drift {drift:e}", hop.index);
    }
}

#[test]
fn the_drop_test_bounces_and_settles() {
    let (params, mut options) = drop_test(0.3);
    options.hop_timeout_s = 3.0;
    let mut sim = Simulation::new(&params, options).unwrap();
    let result = sim
        .run(50, &mut hopper_core::sim::FixedControls(vec![0.0]), None)
        .unwrap();
    assert_eq!(result.status, RunStatus::Stalled);
    assert!(result.hops.len() >= 3, "{} bounces", result.hops.len());
    assert!(result
        .hops
        .windows(2)
        .all(|w| w[1].apex_foot_height_m < w[0].apex_foot_height_m));
    let state = result.final_state;
    assert!(state[FOOT_V].abs() < 1e-6);
    // The trapped air carries the body: above atmospheric pressure at rest.
    assert!(state[PRESSURE] > params.atmospheric_pressure_pa);
}

/// Events piling up at one instant end the run with a Chattering error carrying time and state,
/// instead of a hang: with zero valve delay the lift-off and the exhaust switch of the valve happen
/// at one instant, more than a bound of one event per instant allows.
#[test]
fn too_many_events_at_one_instant_is_a_clear_error() {
    use hopper_core::sim::{simulate, RunOptions};
    use hopper_core::{HopperError, Params};
    let params = Params {
        valve_delay_s: 0.0,
        ..Params::default()
    };
    let options = RunOptions {
        max_events_per_instant: 1,
        ..RunOptions::default()
    };
    match simulate(&params, options.clone(), 2, &[0.12]) {
        Err(HopperError::Chattering { t, events, state, .. }) => {
            assert!(t > 0.0 && events == 2, "t = {t}, events = {events}");
            assert!(state.iter().all(|v| v.is_finite()));
        }
        other => panic!("expected a chattering error, got {other:?}"),
    }
    // The default bound lets the same run through.
    let ok = simulate(&params, RunOptions::default(), 2, &[0.12]).unwrap();
    assert_eq!(ok.hops.len(), 2);
}
