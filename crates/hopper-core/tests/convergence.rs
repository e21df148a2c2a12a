//! Convergence of the integrator and of the whole hybrid simulation.

use hopper_core::model::State;
use hopper_core::sim::{simulate, RunOptions, Timing};
use hopper_core::solver::explicit::{self, ExplicitMethod, DOPRI5, TSIT5};
use hopper_core::solver::{MethodChoice, Rosenbrock, StepOutcome, System, Tolerance};
use hopper_core::testing::LinearTestProblem;
use hopper_core::Params;

const PROBLEM: LinearTestProblem = LinearTestProblem {
    omega: 2.0 * std::f64::consts::PI,
    zeta: 0.1,
    lambda: 50.0,
};
const T_END: f64 = 1.0;

/// A tolerance no step can fail: every step is accepted as it is.
const ANY_ERROR: Tolerance = Tolerance {
    rtol: 1e30,
    atol: [1e30; 5],
};

/// Fixed-step integration over [0, T_END] with `n` steps of `step(t0, y0, f0, h)`; returns
/// the end error and the largest error of the dense output at the step quarter points.
fn fixed_steps_of(n: usize, mut step: impl FnMut(f64, &State, &State, f64) -> StepOutcome) -> (f64, f64) {
    let h = T_END / n as f64;
    let mut y = PROBLEM.initial();
    let mut dense_error = 0.0_f64;
    for i in 0..n {
        let f0 = PROBLEM.rhs(&y);
        let StepOutcome::Accepted { dense, .. } = step(i as f64 * h, &y, &f0, h) else {
            panic!("a step failed an infinite tolerance");
        };
        for theta in [0.25, 0.5, 0.75] {
            let e: State = dense.at_fraction(theta) - PROBLEM.exact(dense.time_at(theta));
            dense_error = dense_error.max(e.amax());
        }
        y = dense.y1;
    }
    ((y - PROBLEM.exact(T_END)).amax(), dense_error)
}

/// Fixed-step Rodas5P.
fn fixed_steps(n: usize) -> (f64, f64) {
    let mut stepper = Rosenbrock::new(ANY_ERROR);
    fixed_steps_of(n, |t0, y, f0, h| stepper.step(&PROBLEM, t0, y, f0, h))
}

/// Checks the observed orders between successive halvings of the step: above `min_order` for
/// the solution (order 5) and 3.6 for the dense output (order 4).
fn assert_orders(errors: &[(f64, f64)], min_order: f64) {
    for w in errors.windows(2) {
        let order = (w[0].0 / w[1].0).log2();
        let dense_order = (w[0].1 / w[1].1).log2();
        assert!(order > min_order, "observed order {order:.2} (errors {errors:?})");
        assert!(
            dense_order > 3.6,
            "observed dense-output order {dense_order:.2} (errors {errors:?})"
        );
    }
}

#[test]
fn rodas5p_converges_with_order_five_and_dense_output_order_four() {
    let ns = [16, 32, 64, 128];
    let errors: Vec<(f64, f64)> = ns.iter().map(|&n| fixed_steps(n)).collect();
    assert_orders(&errors, 4.6);
    assert!(errors[3].0 < 1e-9, "{errors:?}");
}

fn apex_heights(rtol: f64, hops: usize) -> Vec<f64> {
    let params = Params::preset("default").unwrap();
    let options = RunOptions {
        timing: Timing::Stroke,
        rtol,
        initial_foot_height_m: 0.05,
        ..RunOptions::default()
    };
    let run = simulate(&params, options, hops, &[0.14]).unwrap();
    assert_eq!(run.hops.len(), hops, "{:?}", run.status);
    run.hops.iter().map(|h| h.apex_foot_height_m).collect()
}

#[test]
fn default_tolerance_apex_heights_match_a_tight_reference() {
    let default_rtol = RunOptions::default().rtol;
    let run = apex_heights(default_rtol, 10);
    let reference = apex_heights(1e-10, 10);
    let worst = run
        .iter()
        .zip(&reference)
        .map(|(a, b)| (a - b).abs())
        .fold(0.0, f64::max);
    assert!(
        worst < 1e-5,
        "apex heights at rtol {default_rtol:e} differ from rtol 1e-10 by {worst:e} m"
    );
}

#[test]
fn apex_heights_converge_as_the_tolerance_tightens() {
    let reference = apex_heights(1e-10, 6);
    let worst = |rtol: f64| {
        apex_heights(rtol, 6)
            .iter()
            .zip(&reference)
            .map(|(a, b)| (a - b).abs())
            .fold(0.0, f64::max)
    };
    let (loose, tight) = (worst(1e-4), worst(1e-7));
    assert!(
        tight < loose / 10.0,
        "rtol 1e-4: {loose:e} m, rtol 1e-7: {tight:e} m"
    );
    assert!(tight < 1e-6, "rtol 1e-7: {tight:e} m");
}

/// Fixed-step integration with an explicit pair, checking its first-same-as-last stage.
fn fixed_explicit_steps(method: &ExplicitMethod, n: usize) -> (f64, f64) {
    fixed_steps_of(n, |t0, y, f0, h| {
        let taken = explicit::step(method, &PROBLEM, &ANY_ERROR, t0, y, f0, h);
        if let StepOutcome::Accepted { dense, .. } = &taken.outcome {
            assert!((taken.f1 - PROBLEM.rhs(&dense.y1)).amax() < 1e-12);
        }
        taken.outcome
    })
}

#[test]
fn explicit_pairs_converge_with_order_five_and_dense_output_order_four() {
    // Tsitouras's error constants are small enough that h lambda = 0.4 (n = 128) is not yet
    // asymptotic: its observed orders are 4.56 and 4.8 here.
    for method in [&DOPRI5, &TSIT5] {
        let ns = [128, 256, 512];
        let errors: Vec<(f64, f64)> = ns.iter().map(|&n| fixed_explicit_steps(method, n)).collect();
        assert_orders(&errors, 4.5);
        assert!(errors[2].0 < 1e-11, "{errors:?}");
    }
}

fn run_with(params: &Params, method: MethodChoice, rtol: f64) -> hopper_core::sim::RunResult {
    let options = RunOptions {
        method,
        rtol,
        ..RunOptions::default()
    };
    simulate(params, options, 8, &[0.14]).unwrap()
}

#[test]
fn auto_switches_to_rodas5p_where_the_explicit_method_would_crawl() {
    // Heavily damped end stops (c / m ~ 9000 1/s): stiff wherever a stop is closed.
    let mut params = Params::preset("default").unwrap();
    params.stop_damping_n_s_m = 5000.0;
    let reference = run_with(&params, MethodChoice::Rodas5P, 1e-11);
    let steps = |m: MethodChoice| run_with(&params, m, 1e-6).stats.steps as f64;
    let (auto, rodas, explicit) = (
        steps(MethodChoice::Auto),
        steps(MethodChoice::Rodas5P),
        steps(MethodChoice::Dopri5),
    );
    assert!(
        explicit > 5.0 * rodas,
        "dopri5 {explicit} vs rodas5p {rodas} steps"
    );
    assert!(auto < 1.5 * rodas, "auto {auto} vs rodas5p {rodas} steps");
    for method in [MethodChoice::Auto, MethodChoice::Dopri5] {
        let run = run_with(&params, method, 1e-6);
        for (a, b) in run.hops.iter().zip(&reference.hops) {
            let diff = (a.apex_foot_height_m - b.apex_foot_height_m).abs();
            assert!(diff < 1e-5, "{method:?}: apex off by {diff:e} m");
        }
    }
}

#[test]
fn auto_runs_mostly_explicit_on_the_default_robot_and_rodas5p_when_tight() {
    let params = Params::preset("default").unwrap();
    let auto = run_with(&params, MethodChoice::Auto, 1e-6).stats;
    assert!(
        auto.jacobian_evaluations * 10 < auto.steps,
        "{} Jacobians in {} steps",
        auto.jacobian_evaluations,
        auto.steps
    );
    let tight = run_with(&params, MethodChoice::Auto, 1e-8).stats;
    assert!(tight.jacobian_evaluations >= tight.steps, "{tight:?}");
    assert_eq!(MethodChoice::from_name("rodas5p"), Some(MethodChoice::Rodas5P));
    assert_eq!(MethodChoice::from_name("bdf"), None);
}

#[test]
fn auto_stays_accurate_at_loose_tolerances() {
    // The explicit pairs' apex errors were 4 times Rodas5P's at rtol 1e-4 (1.6e-4 m against
    // 3.4e-5 m on this run) and 40 to 140 times at 2e-4 (up to 1.3 mm): looser than 1e-5,
    // auto runs Rodas5P throughout. Rodas5P's error reaches 0.97 rtol at 1e-3, so the bound
    // is twice the tolerance (the explicit pairs were 3 to 6 times it there).
    let params = Params::preset("default").unwrap();
    let reference = run_with(&params, MethodChoice::Rodas5P, 1e-11);
    for rtol in [1e-4, 2e-4, 1e-3] {
        let auto = run_with(&params, MethodChoice::Auto, rtol);
        assert!(
            auto.stats.jacobian_evaluations >= auto.stats.steps,
            "rtol {rtol}: {:?}",
            auto.stats
        );
        for (a, r) in auto.hops.iter().zip(&reference.hops) {
            let error = (a.apex_foot_height_m - r.apex_foot_height_m).abs();
            assert!(error < 2.0 * rtol, "rtol {rtol}: apex off by {error:e} m");
        }
    }
    let loosest_explicit = run_with(&params, MethodChoice::Auto, 1e-5).stats;
    assert!(
        loosest_explicit.jacobian_evaluations * 2 < loosest_explicit.steps,
        "{loosest_explicit:?}"
    );
}

#[test]
fn a_millisecond_ground_bounce_inside_a_step_is_not_missed() {
    // Found by comparing methods on random robots: with a stiffer, more damped ground the foot
    // leaves the ground for 1.2 ms during the compression and lands again. A step that sampled
    // only its end skipped that bounce and put the first apex at 0.246 m instead of 0.083 m.
    let mut params = Params::preset("default").unwrap();
    params.stop_damping_n_s_m = 221.451_270_180_878_94;
    params.ground_stiffness_n_m = 30_746.104_521_490_9;
    params.viscous_friction_n_s_m = 2.598_660_836_155_642_7;
    params.polytropic_chamber = 1.324_217_483_689_479_8;
    params.valve_delay_s = 0.021_113_928_654_948_48;
    params.validate().unwrap();
    let run = |method: MethodChoice, rtol: f64| {
        let options = RunOptions {
            method,
            rtol,
            initial_foot_height_m: 0.335,
            hop_timeout_s: 2.0,
            ..RunOptions::default()
        };
        simulate(&params, options, 3, &[1.676]).unwrap()
    };
    let reference = run(MethodChoice::Rodas5P, 1e-10);
    assert_eq!(reference.hops.len(), 3);
    for method in [MethodChoice::Auto, MethodChoice::Rodas5P, MethodChoice::Tsit5] {
        let hops = run(method, 1e-6).hops;
        assert_eq!(hops.len(), 3, "{method:?}");
        for (a, b) in hops.iter().zip(&reference.hops) {
            let diff = (a.apex_foot_height_m - b.apex_foot_height_m).abs();
            assert!(
                diff < 1e-4,
                "{method:?}: apex {} m against {} m",
                a.apex_foot_height_m,
                b.apex_foot_height_m
            );
        }
    }
}
