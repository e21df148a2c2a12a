use super::*;
use crate::neural::Feature;
use crate::sim::HopRecord;
use std::collections::BTreeMap;

/// A net without a hidden layer on the normalised inputs `[apex, target]` (mean 0.1 m,
/// std 0.05 m), so that its output, `weight . normalised + bias`, and the expected controls are
/// exact.
fn net_on_apex_and_target(weight: [f64; 2], bias: f64) -> Arc<Mlp> {
    let (mean, std) = (0.1, 0.05);
    Arc::new(Mlp {
        layers: vec![Layer {
            weight: weight.to_vec(),
            bias: vec![bias],
            inputs: 2,
        }],
        inputs: vec![Feature::Apex, Feature::TargetApex],
        input_mean: vec![mean, mean],
        input_std: vec![std, std],
        output_mean: 0.0,
        output_std: 1.0,
        control_variable: "stroke".into(),
        metadata: BTreeMap::new(),
    })
}

/// A net whose output is `a * target + b`.
fn linear_net(a: f64, b: f64) -> Arc<Mlp> {
    let (mean, std) = (0.1, 0.05);
    net_on_apex_and_target([0.0, a * std], b + a * mean)
}

fn settings(mode: NeuroMode, adaptation: Option<Rls>) -> NeuroSettings {
    NeuroSettings {
        mode,
        kp: 0.5,
        kd: 0.25,
        sign: -1.0,
        initial_control: 0.13,
        limits: (0.12, 0.145),
        initial_apex_m: None,
        band: (0.05, 0.01),
        adaptation,
    }
}

fn hop(index: usize, control: f64, apex: f64) -> HopRecord {
    let mut r = HopRecord::new(index, index as f64, control);
    r.measured_apex_m = apex;
    r.apex_time_s = index as f64 + 1.0;
    r
}

fn steps() -> Schedule {
    Schedule::new(crate::control::ScheduleBasis::Hop, vec![(0.0, 0.2), (4.0, 0.15)]).unwrap()
}

fn constant() -> Schedule {
    Schedule::new(crate::control::ScheduleBasis::Hop, vec![(0.0, 0.2)]).unwrap()
}

#[test]
fn the_net_acts_on_set_point_changes_and_pd_takes_over() {
    let net = linear_net(0.1, 0.12); // u = 0.1 * target + 0.12: a higher target, more control
    let rising = NeuroSettings {
        sign: 1.0,
        ..settings(NeuroMode::OnSetpointChange, None)
    };
    let mut c = NeuroController::new(net, steps(), rising).unwrap();
    assert_eq!(c.control(0, None), 0.13);
    let u1 = c.control(1, Some(&hop(0, 0.13, 0.1)));
    assert!((u1 - 0.14).abs() < 1e-15, "net at the first measured hop: {u1}");
    // Still 2 cm short: the net again; then in the band: the net's (holding) control once more.
    let u2 = c.control(2, Some(&hop(1, u1, 0.175)));
    assert!((u2 - 0.14).abs() < 1e-15, "{u2}");
    let u2 = c.control(2, Some(&hop(1, u2, 0.195)));
    assert!((u2 - 0.14).abs() < 1e-15, "{u2}");
    // PD from there. Its first derivative term is the apex change over the net's holding hop
    // (0.195 -> 0.19), never the jump's.
    let u3 = c.control(3, Some(&hop(2, u2, 0.19)));
    assert!(
        (u3 - (u2 + (0.5 * (0.2 - 0.19) + 0.25 * 0.005)).min(0.145)).abs() < 1e-15,
        "{u3}"
    );
    // The step to 0.15 m at hop 4: the net again.
    let u4 = c.control(4, Some(&hop(3, u3, 0.2)));
    assert!((u4 - 0.135).abs() < 1e-15, "{u4}");
    assert_eq!(c.net_hops(), 4);
}

/// A net whose output is `u0 + gain * (target - apex)`.
fn jump_net(u0: f64, gain: f64) -> Arc<Mlp> {
    let std = 0.05;
    net_on_apex_and_target([-gain * std, gain * std], u0)
}

#[test]
fn hops_at_the_limit_toward_the_set_point_do_not_use_up_the_net() {
    // A weak robot: the jump from 0.1 m to 0.2 m takes four hops at the limit that raises the
    // apex (the smallest stroke), then the net holds the set-point from inside the band.
    let net = jump_net(0.13, -0.5); // u = 0.13 - 0.5 (target - apex)
    let mut c = NeuroController::new(net, constant(), settings(NeuroMode::OnSetpointChange, None)).unwrap();
    c.control(0, None);
    let mut u = 0.13;
    for (k, apex) in [0.1, 0.13, 0.15, 0.17].into_iter().enumerate() {
        u = c.control(k + 1, Some(&hop(k, u, apex)));
        assert_eq!(u, 0.12, "hop {k}: at the limit");
    }
    let hold = c.control(5, Some(&hop(4, u, 0.195)));
    assert!(
        (hold - (0.13 - 0.5 * 0.005)).abs() < 1e-15,
        "the net's hold: {hold}"
    );
    assert_eq!(c.net_hops(), 5);
    // Then the PD, from the hold.
    let next = c.control(6, Some(&hop(5, hold, 0.2)));
    assert!((next - (hold - 0.25 * -0.005)).abs() < 1e-15, "{next}");
    assert_eq!(c.net_hops(), 5);
}

#[test]
fn a_net_beyond_the_limit_away_from_the_set_point_gives_the_limit_toward_it() {
    // The apex is below the set-point but the net asks for a stroke beyond the one that lowers
    // it most (outside what it was trained on): the limit that raises the apex is applied.
    let net = jump_net(0.2, 0.0);
    let mut c = NeuroController::new(net, constant(), settings(NeuroMode::OnSetpointChange, None)).unwrap();
    c.control(0, None);
    let mut u = 0.13;
    for k in 0..6 {
        u = c.control(k + 1, Some(&hop(k, u, 0.1)));
        assert_eq!(u, 0.12, "hop {k}");
    }
}

#[test]
fn climbing_from_rest_a_net_that_moves_away_from_the_set_point_gives_way_to_the_pd() {
    // Within the limits, but before any apex reached the band, after a hop 5 cm short, the net
    // asks for less push (a larger stroke) than the last hop had: the PD step from the last
    // control is applied instead.
    let net = jump_net(0.14, 0.0);
    let mut c = NeuroController::new(net, constant(), settings(NeuroMode::OnSetpointChange, None)).unwrap();
    c.control(0, None);
    let u = c.control(1, Some(&hop(0, 0.13, 0.15)));
    assert_eq!(u, 0.12, "the PD step 0.13 - 0.5 * 0.05, clamped at the limit");
    // Inside the band the net may move either way: it holds the set-point.
    let mut c = NeuroController::new(
        jump_net(0.14, 0.0),
        constant(),
        settings(NeuroMode::OnSetpointChange, None),
    )
    .unwrap();
    c.control(0, None);
    assert_eq!(c.control(1, Some(&hop(0, 0.13, 0.195))), 0.14);
}

#[test]
fn feed_forward_integrates_the_model_error() {
    let net = linear_net(0.0, 0.13); // a net that always says 0.13
    let mut c = NeuroController::new(net, steps(), settings(NeuroMode::FeedForward, None)).unwrap();
    c.control(0, None);
    // The first measured hop: the net alone (nothing intended yet).
    let mut u = c.control(1, Some(&hop(0, 0.13, 0.1)));
    assert_eq!(u, 0.13);
    // The plant stays 5 mm below what each hop was meant to reach: the correction keeps
    // lowering the stroke (sign -1) by kp * 5 mm per hop.
    for k in 2..4 {
        let next = c.control(k, Some(&hop(k - 1, u, 0.195)));
        assert!((next - (u - 0.5 * 0.005)).abs() < 1e-15, "{next} after {u}");
        u = next;
    }
    // Saturation: the correction stops at the lower limit and leaves it when the error turns.
    for k in 4..40 {
        u = c.control(k, Some(&hop(k - 1, u, 0.10)));
    }
    assert_eq!(u, 0.12);
    let back = c.control(40, Some(&hop(39, u, 0.2)));
    assert!(back > 0.12, "leaves the limit as soon as the error turns: {back}");
}

#[test]
fn rls_learns_the_inverse_of_a_plant_unlike_the_net() {
    // The net believes u = 0.12 for every target; the plant needs u = 0.1 * target + 0.12.
    let net = linear_net(0.0, 0.12);
    let rls = Rls::new(0.98, 10.0).unwrap();
    let mut c = NeuroController::new(net, steps(), settings(NeuroMode::OnSetpointChange, Some(rls))).unwrap();
    c.control(0, None);
    for k in 1..30 {
        let u = 0.12 + 0.01 * (k % 5) as f64 * 0.5;
        let reached = (u - 0.12) / 0.1;
        // Whatever the net and the PD ask for, the controller commands within its limits.
        let commanded = c.control(k, Some(&hop(k - 1, u, reached)));
        assert!((0.12..=0.145).contains(&commanded), "hop {k}: {commanded}");
    }
    for target in [0.05, 0.12, 0.18] {
        let u = c.net_control(target).unwrap();
        assert!(
            (u - (0.1 * target + 0.12)).abs() < 2e-4,
            "target {target}: {u} from {:?}",
            c.output_layer()
        );
    }
}

#[test]
fn bad_settings_are_rejected() {
    let mut s = settings(NeuroMode::FeedForward, None);
    s.kp = f64::NAN;
    assert!(NeuroController::new(linear_net(0.0, 0.1), steps(), s).is_err());
    assert!(Rls::new(1.5, 1.0).is_err());
    assert!(Rls::new(0.9, 0.0).is_err());
}

#[test]
fn a_net_or_settings_that_cannot_run_are_refused_when_the_controller_is_made() {
    let name = |result: Result<NeuroController>| match result {
        Err(HopperError::InvalidParameter { name, .. }) => name,
        Err(HopperError::BadModel { reason }) => format!("bad model: {reason}"),
        other => panic!("expected an error, got {other:?}"),
    };
    let base = || settings(NeuroMode::OnSetpointChange, None);
    let mut empty = (*linear_net(1.0, 0.0)).clone();
    empty.layers.clear();
    assert!(name(NeuroController::new(Arc::new(empty), steps(), base())).contains("no layers"));
    let nan_apex = NeuroSettings {
        initial_apex_m: Some(f64::NAN),
        ..base()
    };
    assert_eq!(
        name(NeuroController::new(linear_net(1.0, 0.0), steps(), nan_apex)),
        "initial_apex_m"
    );
    let nan_band = NeuroSettings {
        band: (f64::NAN, -1.0),
        ..base()
    };
    assert_eq!(
        name(NeuroController::new(linear_net(1.0, 0.0), steps(), nan_band)),
        "band_relative"
    );
    let zero_band = NeuroSettings {
        band: (0.0, 0.0),
        ..base()
    };
    assert_eq!(
        name(NeuroController::new(linear_net(1.0, 0.0), steps(), zero_band)),
        "band_absolute_m"
    );
}
