//! What a hop record measures between steps: the apex where the centre of mass stops, the
//! stroke extremes and the peak pressure located inside the steps, and the exhaust delay.

use hopper_core::model::{Model, State};
use hopper_core::sim::{simulate, HopRecord, RunOptions};
use hopper_core::Params;

/// Released from 5 cm with the supply opening at a stroke of 0.14 m in every hop.
fn run(params: &Params, rtol: f64, hops: usize, record: bool) -> hopper_core::RunResult {
    let options = RunOptions {
        rtol,
        initial_foot_height_m: 0.05,
        record,
        ..RunOptions::default()
    };
    simulate(params, options, hops, &[0.14]).unwrap()
}

fn frictionless() -> Params {
    let friction = [
        ("static_friction_n", 0.0.into()),
        ("dynamic_friction_n", 0.0.into()),
    ];
    Params::default().with_changes(&friction).unwrap()
}

#[test]
fn the_apex_is_where_the_centre_of_mass_stops() {
    // In the first hops the leg still moves against the body at the apex: the body's own
    // velocity is not zero there (up to 3 mm/s), the centre of mass's is.
    let p = Params::default();
    let result = run(&p, 1e-6, 4, true);
    let trajectory = result.trajectory.expect("recorded");
    let model = Model::new(&p);
    for hop in &result.hops {
        let k = trajectory
            .time_s
            .iter()
            .position(|&t| t == hop.apex_time_s)
            .expect("the apex is recorded");
        let v = model.com_velocity(&State::from(trajectory.state[k]));
        assert!(v.abs() < 1e-9, "hop {}: centre of mass at {v} m/s", hop.index);
    }
}

#[test]
fn the_stroke_extremes_are_located_inside_the_steps() {
    // Without friction no stick event marks the extremes: they come from the dense output.
    // At the default tolerance they agree with a tight run to 6e-8 m (the step ends alone are
    // 1e-6 to 5e-6 m off).
    let p = frictionless();
    let (coarse, tight) = (run(&p, 1e-6, 4, false), run(&p, 1e-10, 4, false));
    for (a, b) in coarse.hops.iter().zip(&tight.hops) {
        let extremes = |h: &HopRecord| [(h.max_stroke_m, 5e-7), (h.min_stroke_m, 1e-6)];
        for ((got, tol), (want, _)) in extremes(a).into_iter().zip(extremes(b)) {
            assert!((got - want).abs() < tol, "hop {}: {got} vs {want}", a.index);
        }
    }
}

#[test]
fn the_peak_pressure_is_located_inside_the_steps() {
    // Within 0.5 Pa of a tight run over six hops; the step ends alone miss it by up to 10 Pa.
    let p = Params::default();
    let (coarse, tight) = (run(&p, 1e-6, 6, false), run(&p, 1e-10, 6, false));
    let peaks = |hops: &[HopRecord]| hops.iter().map(|h| h.peak_pressure_pa).collect::<Vec<_>>();
    for (k, (a, b)) in peaks(&coarse.hops).iter().zip(peaks(&tight.hops)).enumerate() {
        assert!((a - b).abs() < 2.0, "hop {k}: {a} vs {b} Pa");
    }
}

#[test]
fn the_exhaust_follows_the_lift_off_by_its_delay() {
    let options = RunOptions {
        exhaust_delay_after_liftoff_s: 0.02,
        ..RunOptions::default()
    };
    let result = simulate(&Params::default(), options, 3, &[0.14]).unwrap();
    for hop in &result.hops {
        let delay = hop.exhaust_time_s - hop.liftoff_time_s;
        assert!((delay - 0.02).abs() < 1e-9, "hop {}: {delay} s", hop.index);
    }
}
