//! Development probe of the hop cycle: per-hop apex table, step profile (PROFILE=1), trajectory dump
//! (DUMP=1) and error against a tight reference (ERR=1). `cargo run --release --example explore -- default stroke 0.12 10`
use hopper_core::sim::{simulate, RunOptions, Timing};
use hopper_core::Params;

fn main() {
    let args: Vec<String> = std::env::args().collect();
    let preset = args.get(1).map(String::as_str).unwrap_or("default");
    let timing = Timing::parse(args.get(2).map(String::as_str).unwrap_or("stroke")).unwrap();
    let control: f64 = args.get(3).and_then(|s| s.parse().ok()).unwrap_or(0.1);
    let hops: usize = args.get(4).and_then(|s| s.parse().ok()).unwrap_or(10);
    let rtol: f64 = args.get(5).and_then(|s| s.parse().ok()).unwrap_or(1e-6);
    if std::env::var("PROFILE").is_ok() {
        steps_profile(preset, control, rtol);
        return;
    }
    if std::env::var("DUMP").is_ok() {
        dump(preset, timing, control, 1.0);
        return;
    }
    if std::env::var("ERR").is_ok() {
        error_vs_reference(preset, timing, control, hops, rtol);
        return;
    }
    let p = Params::preset(preset).unwrap();
    let height: f64 = std::env::var("HEIGHT")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(0.05);
    let opts = RunOptions {
        timing,
        rtol,
        initial_foot_height_m: height,
        ..RunOptions::default()
    };
    let t0 = std::time::Instant::now();
    let r = simulate(&p, opts, hops, &[control]).unwrap();
    let dt = t0.elapsed().as_secs_f64();
    for h in &r.hops {
        println!("{:3} apex t={:.4} foot={:.5} body={:.4} td={:.4} lo={:.4} minx={:.4} maxx={:.4} Pmax={:.0} steps={} ev={}",
          h.index, h.apex_time_s, h.apex_foot_height_m, h.apex_body_height_m, h.touchdown_time_s, h.liftoff_time_s, h.min_stroke_m, h.max_stroke_m, h.peak_pressure_pa, h.steps, h.events);
    }
    println!(
        "status {:?} stats {:?} time {:.3} ms  hops/s {:.0}",
        r.status,
        r.stats,
        dt * 1e3,
        r.hops.len() as f64 / dt
    );
}

#[allow(dead_code)]
pub fn dump(preset: &str, timing: Timing, control: f64, t_max: f64) {
    let p = Params::preset(preset).unwrap();
    let opts = RunOptions {
        timing,
        initial_foot_height_m: 0.05,
        record: true,
        max_time_s: t_max,
        ..RunOptions::default()
    };
    let r = simulate(&p, opts, 3, &[control]).unwrap();
    let tr = r.trajectory.unwrap();
    let mut last_valve = 99;
    let mut last_contact = false;
    for i in 0..tr.len() {
        let s = tr.state[i];
        if i % 10 == 0 || tr.valve[i] != last_valve || tr.ground_contact[i] != last_contact {
            println!(
                "t={:.5} yf={:.5} vf={:.4} yb={:.4} vb={:.4} x={:.5} P={:.0} valve={} gc={}",
                tr.time_s[i], s[0], s[1], s[2], s[3], tr.stroke_m[i], s[4], tr.valve[i], tr.ground_contact[i]
            );
        }
        last_valve = tr.valve[i];
        last_contact = tr.ground_contact[i];
    }
}

#[allow(dead_code)]
pub fn steps_profile(preset: &str, control: f64, rtol: f64) {
    let p = Params::preset(preset).unwrap();
    let opts = RunOptions {
        timing: Timing::Stroke,
        rtol,
        initial_foot_height_m: 0.05,
        record: true,
        ..RunOptions::default()
    };
    let r = simulate(&p, opts, 6, &[control]).unwrap();
    let tr = r.trajectory.unwrap();
    let h = &r.hops[5];
    let (t0, t1) = (h.start_time_s, h.apex_time_s);
    let mut last_t = t0;
    for i in 0..tr.len() {
        let t = tr.time_s[i];
        if t <= t0 || t > t1 {
            continue;
        }
        let s = tr.state[i];
        println!(
            "t={:.5} dt={:.2e} gc={} valve={} x={:.4} xd={:.4} P={:.0} vf={:.3}",
            t,
            t - last_t,
            tr.ground_contact[i],
            tr.valve[i],
            tr.stroke_m[i],
            s[3] - s[1],
            s[4],
            s[1]
        );
        last_t = t;
    }
}

/// Apex foot-height error against an rtol = 1e-10 reference; ATOL="s0,s1,s2,s3,s4" sets the
/// absolute tolerance scales (atol_i = rtol * s_i).
#[allow(dead_code)]
pub fn error_vs_reference(preset: &str, timing: Timing, control: f64, hops: usize, rtol: f64) {
    let p = Params::preset(preset).unwrap();
    let height: f64 = std::env::var("HEIGHT")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(0.05);
    let atol = std::env::var("ATOL").ok().map(|s| {
        let v: Vec<f64> = s.split(',').map(|x| x.parse::<f64>().unwrap() * rtol).collect();
        [v[0], v[1], v[2], v[3], v[4]]
    });
    let opts = RunOptions {
        timing,
        rtol,
        atol,
        initial_foot_height_m: height,
        ..RunOptions::default()
    };
    let reference = RunOptions {
        rtol: 1e-10,
        atol: None,
        ..opts.clone()
    };
    let r = simulate(&p, opts, hops, &[control]).unwrap();
    let q = simulate(&p, reference, hops, &[control]).unwrap();
    let err = r
        .hops
        .iter()
        .zip(&q.hops)
        .map(|(a, b)| (a.apex_foot_height_m - b.apex_foot_height_m).abs())
        .fold(0.0, f64::max);
    let terr = r
        .hops
        .iter()
        .zip(&q.hops)
        .map(|(a, b)| (a.apex_time_s - b.apex_time_s).abs())
        .fold(0.0, f64::max);
    println!("rtol {rtol:e} atol {atol:?}: apex err {err:.3e} m, time err {terr:.3e} s, steps/hop {:.1}, rejected/hop {:.1}, hops {}",
        r.stats.steps as f64 / r.hops.len() as f64, r.stats.rejected_steps as f64 / r.hops.len() as f64, r.hops.len());
}
