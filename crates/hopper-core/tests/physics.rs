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
