//! Single-thread throughput of the hop cycle at the default tolerance, with its accuracy.
//!
//! Run with `cargo bench -p hopper-core --bench hops`. Prints, from the same run:
//! * hops/s of one thread at `RunOptions::default()` (stroke timing, control 0.14 m), for the
//!   default method (`auto`) and for Rodas5P alone, the baseline, with their ratio;
//! * the largest apex foot-height difference of each against a Rodas5P rtol = 1e-11 reference
//!   over 20 hops;
//! * accepted steps, rejected steps, rhs and Jacobian evaluations and events per hop.
//!
//! Optional arguments (after `--`): `rtol=<value>` overrides the tolerance under test,
//! `seconds=<value>` the measuring time per method (default 3 s).

use std::hint::black_box;
use std::time::Instant;

use hopper_core::sim::{simulate, RunOptions, Timing};
use hopper_core::solver::MethodChoice;
use hopper_core::Params;

const HOPS: usize = 20;
const CONTROL_M: f64 = 0.14;

fn options(rtol: Option<f64>, initial_foot_height_m: f64, method: MethodChoice) -> RunOptions {
    let default = RunOptions::default();
    RunOptions {
        timing: Timing::Stroke,
        rtol: rtol.unwrap_or(default.rtol),
        initial_foot_height_m,
        method,
        ..default
    }
}

fn main() {
    let mut rtol = None;
    let mut seconds = 3.0_f64;
    for arg in std::env::args().skip(1) {
        if let Some(v) = arg.strip_prefix("rtol=") {
            rtol = Some(v.parse().expect("rtol=<float>"));
        } else if let Some(v) = arg.strip_prefix("seconds=") {
            seconds = v.parse().expect("seconds=<float>");
        }
    }
    let params = Params::preset("default").expect("the default preset");
    let default_rtol = RunOptions::default().rtol;
    println!(
        "hops bench: preset default, stroke timing, control {CONTROL_M} m, {HOPS} hops, rtol {:e} (default {:e}); stepping loop {}",
        rtol.unwrap_or(default_rtol),
        default_rtol,
        hopper_core::sim::stepping_loop()
    );

    for height in [0.0, 0.05] {
        println!("initial foot height {height} m:");
        let reference = simulate(
            &params,
            options(Some(1e-11), height, MethodChoice::Rodas5P),
            HOPS,
            &[CONTROL_M],
        )
        .expect("reference");
        assert_eq!(reference.hops.len(), HOPS, "the reference completes {HOPS} hops");
        let mut rates = Vec::new();
        for method in [MethodChoice::Auto, MethodChoice::Rodas5P] {
            rates.push(measure(&params, rtol, height, method, &reference, seconds));
        }
        println!(
            "  auto / rodas5p: {:.2}x the hops/s (median batches)",
            rates[0] / rates[1]
        );
    }
}

/// Prints one method's accuracy and throughput; returns its median-batch hops/s.
fn measure(
    params: &Params,
    rtol: Option<f64>,
    height: f64,
    method: MethodChoice,
    reference: &hopper_core::sim::RunResult,
    seconds: f64,
) -> f64 {
    let run = simulate(params, options(rtol, height, method), HOPS, &[CONTROL_M]).expect("run");
    assert_eq!(run.hops.len(), HOPS, "the run completes {HOPS} hops");
    let apex_error = run
        .hops
        .iter()
        .zip(&reference.hops)
        .map(|(a, b)| (a.apex_foot_height_m - b.apex_foot_height_m).abs())
        .fold(0.0, f64::max);
    // Throughput: repeated whole runs (construction included) for `seconds`.
    let start = Instant::now();
    let mut runs = 0usize;
    let mut batches = Vec::new();
    while start.elapsed().as_secs_f64() < seconds {
        let batch = Instant::now();
        for _ in 0..10 {
            let r = simulate(
                params,
                black_box(options(rtol, height, method)),
                HOPS,
                &[CONTROL_M],
            )
            .expect("run");
            black_box(&r);
        }
        runs += 10;
        batches.push(batch.elapsed().as_secs_f64() / (10 * HOPS) as f64);
    }
    let total = start.elapsed().as_secs_f64();
    batches.sort_by(f64::total_cmp);
    let median = batches[batches.len() / 2];
    let s = run.stats;
    let per_hop = |n: u64| n as f64 / HOPS as f64;
    println!(
        "  {:8} {:.0} hops/s median batch ({:.0} mean, {} runs in {:.2} s); max apex error vs reference {apex_error:.2e} m",
        method.name(),
        1.0 / median,
        (runs * HOPS) as f64 / total,
        runs,
        total
    );
    println!(
        "           per hop: {:.1} steps, {:.1} rejected, {:.1} rhs, {:.1} jacobians, {:.1} events ({:.0} ns/step)",
        per_hop(s.steps),
        per_hop(s.rejected_steps),
        per_hop(s.rhs_evaluations),
        per_hop(s.jacobian_evaluations),
        per_hop(s.events),
        median * 1e9 / per_hop(s.steps),
    );
    1.0 / median
}
