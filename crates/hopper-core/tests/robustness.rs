//! Property tests: no parameter set, control, initial height or slicing of a run reaches a panic or a silent NaN, and the methods agree.

use hopper_core::params::{ParamValue, FIELDS};
use hopper_core::sim::{
    simulate, ControlVariable, HopRecord, RunOptions, RunStatus, Simulation, Stop, Timing,
};
use hopper_core::solver::MethodChoice;
use hopper_core::{HopperError, Params};
use proptest::prelude::*;

fn perturbed_params() -> impl Strategy<Value = Params> {
    proptest::collection::vec((0..FIELDS.len(), 0.3f64..3.0), 1..8).prop_map(|changes| {
        let mut p = Params::default();
        for (index, factor) in changes {
            let spec = &FIELDS[index];
            let value = spec.get(&p) * factor;
            // Invalid combinations are rejected by `set` and leave the set unchanged.
            let _ = p.set(spec.name, ParamValue::Float(value));
        }
        p
    })
}

/// The fields that `Params::validate` checks `name` against (the rules between two fields).
fn cross_field_partners(name: &str) -> &'static [&'static str] {
    match name {
        "heat_capacity_ratio" => &[
            "polytropic_chamber",
            "polytropic_inflow",
            "polytropic_exhaust",
            "flow_linearisation_ratio",
        ],
        "polytropic_chamber" | "polytropic_inflow" | "polytropic_exhaust" => &["heat_capacity_ratio"],
        "flow_linearisation_ratio" => &["heat_capacity_ratio"],
        "static_friction_n" => &["dynamic_friction_n"],
        "dynamic_friction_n" => &["static_friction_n"],
        "atmospheric_pressure_pa" => &["supply_pressure_pa"],
        "supply_pressure_pa" => &["atmospheric_pressure_pa"],
        "control_stroke_min_m" => &["control_stroke_max_m"],
        "control_stroke_max_m" => &["control_stroke_min_m"],
        "stroke_m" => &["control_stroke_max_m", "pressurise_stroke_m"],
        "pressurise_stroke_m" => &["stroke_m"],
        "duty_cycle_min" => &["duty_cycle_max"],
        "duty_cycle_max" => &["duty_cycle_min"],
        _ => &[],
    }
}

fn timing() -> impl Strategy<Value = Timing> {
    prop_oneof![
        Just(Timing::Stroke),
        Just(Timing::Touchdown),
        Just(Timing::Closed)
    ]
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 48, ..ProptestConfig::default() })]

    #[test]
    fn runs_end_in_a_result_or_a_solver_error(
        params in perturbed_params(),
        timing in timing(),
        control in -1.0f64..2.0,
        height in 0.0f64..0.6,
    ) {
        let options = RunOptions { timing, initial_foot_height_m: height, hop_timeout_s: 2.0, ..RunOptions::default() };
        match simulate(&params, options, 3, &[control]) {
            Ok(result) => {
                prop_assert!(matches!(result.status, RunStatus::Completed | RunStatus::Stalled));
                prop_assert!(result.final_state.iter().all(|v| v.is_finite()));
                for hop in &result.hops {
                    prop_assert!(hop.apex_foot_height_m.is_finite());
                    prop_assert!(hop.apex_time_s > hop.start_time_s);
                    prop_assert!(hop.peak_pressure_pa.is_finite());
                }
            }
            Err(HopperError::InvalidParameter { name, .. }) => {
                prop_assert!(false, "valid parameters rejected at run time: {}", name);
            }
            Err(solver_error) => {
                prop_assert!(solver_error.time_s().is_some_and(f64::is_finite));
                prop_assert!(solver_error.state().is_some());
            }
        }
    }

    /// The explicit and the stiff method agree on random robots (the comparison that found a
    /// missed ground bounce when short steps were sampled at their end only). Runs where the
    /// two end with different hop counts are near-ties of an apex and a touchdown, and skipped.
    #[test]
    fn auto_and_rodas5p_agree_on_random_robots(
        params in perturbed_params(),
        control in 0.0f64..1.5,
        height in 0.0f64..0.6,
    ) {
        let run = |method: MethodChoice| {
            let options = RunOptions { initial_foot_height_m: height, hop_timeout_s: 2.0, method, ..RunOptions::default() };
            simulate(&params, options, 3, &[control])
        };
        if let (Ok(auto), Ok(rodas)) = (run(MethodChoice::Auto), run(MethodChoice::Rodas5P)) {
            if auto.hops.len() == rodas.hops.len() {
                for (a, r) in auto.hops.iter().zip(&rodas.hops) {
                    prop_assert!(
                        (a.apex_foot_height_m - r.apex_foot_height_m).abs() < 1e-3,
                        "apex {} m (auto) against {} m (rodas5p)", a.apex_foot_height_m, r.apex_foot_height_m
                    );
                }
            }
        }
    }

    /// Any value, or one near the default (mostly in range, some breaking a cross-field rule):
    /// accepted and stored, or rejected naming the field (or, for a rule between two fields,
    /// the field or its partner) with the set left unchanged.
    #[test]
    fn any_value_for_any_field_is_checked(
        index in 0..FIELDS.len(),
        any_value in proptest::num::f64::ANY,
        factor in 0.0f64..4.0,
        near_default in any::<bool>(),
    ) {
        let original = Params::default();
        let spec = &FIELDS[index];
        let name = spec.name;
        let value = if near_default { spec.get(&original) * factor } else { any_value };
        let mut p = original.clone();
        match p.set(name, ParamValue::Float(value)) {
            Ok(()) => {
                prop_assert!(p.validate().is_ok());
                prop_assert!(spec.check(value).is_ok());
                prop_assert_eq!(spec.get(&p).to_bits(), value.to_bits());
            }
            Err(HopperError::InvalidParameter { name: reported, .. }) => {
                if spec.check(value).is_err() {
                    // Outside the field's own range: the error names exactly this field.
                    prop_assert_eq!(reported.as_str(), name);
                } else {
                    prop_assert!(
                        reported == name || cross_field_partners(name).contains(&reported.as_str()),
                        "set {} = {}, error names {}", name, value, reported
                    );
                }
                prop_assert_eq!(&p, &original, "a rejected value changed the set");
            }
            Err(other) => prop_assert!(false, "unexpected {}", other),
        }
    }
}

#[test]
fn nan_controls_are_rejected_not_simulated() {
    let err = simulate(&Params::default(), RunOptions::default(), 2, &[f64::NAN]).unwrap_err();
    assert!(
        matches!(err, HopperError::InvalidParameter { ref name, .. } if name == "control"),
        "{err}"
    );
}

/// Runs one hop in slices ending at `limits` (then to the apex) and returns its record.
fn sliced_hop(options: RunOptions, control: f64, limits: impl Iterator<Item = f64>) -> HopRecord {
    let mut sim = Simulation::new(&Params::default(), options).unwrap();
    sim.begin_hop(control).unwrap();
    for t in limits {
        if let Stop::Hop(record) = sim.advance(t, None).unwrap() {
            return record;
        }
    }
    match sim.advance(f64::INFINITY, None).unwrap() {
        Stop::Hop(record) => record,
        other => panic!("the hop did not end at an apex: {other:?}"),
    }
}

#[test]
fn slices_ending_a_few_ulp_from_an_event_do_not_stall_the_solver() {
    // The valve opens at 0.012 s (its delay after the command at t = 0): a 2 ms grid shifted so
    // one slice ends 1e-17 s before it (found by the virtual device).
    let whole = sliced_hop(RunOptions::default(), 0.1325, std::iter::empty());
    let grid = (230..1000).map(|k| k as f64 * 0.002 - 0.458);
    let sliced = sliced_hop(RunOptions::default(), 0.1325, grid);
    assert!((sliced.apex_foot_height_m - whole.apex_foot_height_m).abs() < 1e-5);
    // The duty cycle's PWM edges, with slice ends drifting by a few ulp.
    let duty = RunOptions {
        control_variable: Some(ControlVariable::Duty),
        ..RunOptions::default()
    };
    let drifting = (1..2000).map(|k| k as f64 * 0.002 - 4e-18 * k as f64);
    let sliced = sliced_hop(duty.clone(), 0.6, drifting);
    let whole = sliced_hop(duty, 0.6, std::iter::empty());
    assert!((sliced.apex_foot_height_m - whole.apex_foot_height_m).abs() < 1e-5);
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(24))]
    #[test]
    fn any_slicing_gives_the_same_hop(
        ends in proptest::collection::vec(0.0f64..0.6, 1..60),
        control in 0.12f64..0.145,
    ) {
        let mut ends = ends;
        ends.sort_by(f64::total_cmp);
        let whole = sliced_hop(RunOptions::default(), control, std::iter::empty());
        let sliced = sliced_hop(RunOptions::default(), control, ends.into_iter());
        prop_assert!((sliced.apex_foot_height_m - whole.apex_foot_height_m).abs() < 1e-5);
    }
}

/// Runs three hops of `control` from `height`, stopping at each valve command when `stops`;
/// the records and the number of command stops, or the error's text.
fn run_stopping(
    params: &Params,
    timing: Timing,
    control: f64,
    height: f64,
    stops: bool,
) -> Result<(Vec<HopRecord>, usize), String> {
    let options = RunOptions {
        timing,
        initial_foot_height_m: height,
        hop_timeout_s: 2.0,
        ..RunOptions::default()
    };
    let mut sim = Simulation::new(params, options).map_err(|e| e.to_string())?;
    sim.set_stop_on_command(stops);
    let (mut records, mut commands) = (Vec::new(), 0);
    for _ in 0..3 {
        sim.begin_hop(control).map_err(|e| e.to_string())?;
        loop {
            match sim.advance(f64::INFINITY, None).map_err(|e| e.to_string())? {
                Stop::Command => commands += 1,
                Stop::Hop(record) => {
                    records.push(record);
                    break;
                }
                _ => return Ok((records, commands)),
            }
        }
    }
    Ok((records, commands))
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 24, ..ProptestConfig::default() })]

    /// Stopping at the valve commands (a device's log samples there) changes no number on any
    /// robot at duty 1 (no PWM edges), in either timing: the same records bit for bit, or the
    /// same error.
    #[test]
    fn command_stops_change_nothing_on_random_robots(
        params in perturbed_params(),
        timing in prop_oneof![Just(Timing::Stroke), Just(Timing::Touchdown)],
        control in 0.0f64..1.5,
        height in 0.0f64..0.6,
    ) {
        // Duty 1: stroke timing's from the parameters, touchdown timing's from the control.
        let mut params = params;
        params.duty_cycle = 1.0;
        params.duty_cycle_max = 1.0;
        let control = if timing == Timing::Touchdown { 1.0 } else { control };
        let plain = run_stopping(&params, timing, control, height, false);
        let stopping = run_stopping(&params, timing, control, height, true);
        match (plain, stopping) {
            (Ok((a, none)), Ok((b, commands))) => {
                prop_assert_eq!(none, 0);
                prop_assert_eq!(format!("{a:?}"), format!("{b:?}"));
                // A supply and an exhaust a hop at most (three hops begun; the one that does not
                // end, if any, commanded too).
                prop_assert!(commands <= 6, "{} commands in {} hops", commands, b.len());
            }
            (Err(a), Err(b)) => prop_assert_eq!(a, b),
            (a, b) => prop_assert!(false, "{:?} against {:?}", a.map(|r| r.1), b.map(|r| r.1)),
        }
    }
}

/// The value of a field at one end of its range: the end itself when included, else the
/// nearest representable value inside.
fn range_end(spec: &hopper_core::params::FieldSpec, upper: bool) -> f64 {
    match (upper, spec.max_inclusive, spec.min_inclusive) {
        (true, true, _) => spec.max,
        (true, false, _) => f64::from_bits(spec.max.to_bits() - 1), // below a positive end
        (false, _, true) => spec.min,
        (false, _, false) => {
            // The next value above: every exclusive lower end is >= 0.
            f64::from_bits(spec.min.to_bits() + 1)
        }
    }
}

/// The partner values that let `name` reach one end of its range past a rule between two
/// fields (static friction >= dynamic, supply above atmospheric, polytropic factors <= k, the
/// control strokes within the stroke).
fn partners_for_end(name: &str, upper: bool) -> Vec<(&'static str, f64)> {
    let polytropic_at_one = vec![
        ("polytropic_chamber", 1.0),
        ("polytropic_inflow", 1.0),
        ("polytropic_exhaust", 1.0),
    ];
    match (name, upper) {
        ("dynamic_friction_n", true) => vec![("static_friction_n", 1e6)],
        ("static_friction_n", false) => vec![("dynamic_friction_n", 0.0)],
        ("atmospheric_pressure_pa", true) => vec![("supply_pressure_pa", 1e8)],
        ("polytropic_chamber" | "polytropic_inflow" | "polytropic_exhaust", true) => {
            vec![("heat_capacity_ratio", 2.0)]
        }
        ("heat_capacity_ratio", false) => polytropic_at_one,
        ("stroke_m", false) => vec![
            ("pressurise_stroke_m", 0.0),
            ("control_stroke_min_m", 0.0),
            ("control_stroke_max_m", 0.0),
        ],
        ("pressurise_stroke_m" | "control_stroke_max_m", true) => vec![("stroke_m", 5.0)],
        ("control_stroke_min_m", true) => vec![("stroke_m", 5.0), ("control_stroke_max_m", 5.0)],
        ("control_stroke_max_m", false) => vec![("control_stroke_min_m", 0.0)],
        _ => Vec::new(),
    }
}

/// Every field at either end of its range (one at a time, the others at the default, moved
/// only where a rule between two fields requires it) runs to a result whose numbers, energies
/// included, are all finite, or fails with a solver error or, standing, the missing chamber
/// volume; none reaches a panic. (Infinite upper ends once let `dead_volume_m3 = 1e303` report
/// an infinite energy, and a viscous friction of 1e100 sink the foot through the ground.) Three
/// ends no parameter set can have: a supply pressure near 0 (it must exceed the atmospheric
/// pressure, which starts at 1 kPa), a linearisation ratio near 0 (it must exceed the critical
/// ratio) and a heat capacity ratio within rounding of 1 (where the critical ratio rounds to 1).
#[test]
fn every_field_at_the_ends_of_its_range_runs_or_fails_cleanly() {
    let mut unreachable = Vec::new();
    for spec in FIELDS {
        assert!(spec.max.is_finite(), "{} has no finite upper end", spec.name);
        for upper in [false, true] {
            let value = range_end(spec, upper);
            let mut params = Params::default();
            for (partner, v) in partners_for_end(spec.name, upper) {
                params.set(partner, ParamValue::Float(v)).unwrap();
            }
            if params.set(spec.name, ParamValue::Float(value)).is_err() {
                unreachable.push((spec.name, upper));
                continue;
            }
            let starts = [
                (Timing::Stroke, 0.13, 0.1),
                (Timing::Touchdown, 1.0, 0.1),
                (Timing::Stroke, 0.13, 0.0),
            ];
            for (timing, control, height) in starts {
                let options = RunOptions {
                    timing,
                    initial_foot_height_m: height,
                    hop_timeout_s: 1.0,
                    max_steps_per_hop: 20_000,
                    ..RunOptions::default()
                };
                let case = format!("{} = {value:e}, {timing:?} from {height} m", spec.name);
                match simulate(&params, options, 3, &[control]) {
                    Ok(result) => {
                        assert!(result.final_state.iter().all(|v| v.is_finite()), "{case}");
                        for hop in &result.hops {
                            assert!(hop.apex_foot_height_m.is_finite(), "{case}");
                            assert!(
                                hop.apex_energy_j.is_finite(),
                                "{case}: energy {}",
                                hop.apex_energy_j
                            );
                            assert!(hop.peak_pressure_pa.is_finite(), "{case}");
                        }
                    }
                    Err(HopperError::InvalidParameter { name, .. }) => {
                        assert!(height == 0.0 && name == "dead_volume_m3", "{case}: {name}");
                    }
                    Err(error) => assert!(
                        error.time_s().is_some() && error.state().is_some(),
                        "{case}: {error}"
                    ),
                }
            }
        }
    }
    assert_eq!(
        unreachable,
        [
            ("supply_pressure_pa", false),
            ("heat_capacity_ratio", false),
            ("flow_linearisation_ratio", false)
        ],
        "ends no parameter set can have"
    );
}

/// Standing, the body's weight pushes the stroke into the bottom stop; with too little dead
/// volume that leaves no chamber. It is the parameters' fault, named before any step (it
/// used to be a `VolumeCollapsed` solver error at t = 1e-4 s).
#[test]
fn a_standing_start_without_chamber_volume_is_a_parameter_error() {
    let params = Params {
        dead_volume_m3: 1e-7,
        ..Params::default()
    };
    match Simulation::new(&params, RunOptions::default()) {
        Err(HopperError::InvalidParameter { name, reason }) => {
            assert_eq!(name, "dead_volume_m3");
            assert!(reason.contains("initial_foot_height_m > 0"), "{reason}");
        }
        other => panic!("expected a parameter error, got {other:?}"),
    }
    let released = RunOptions {
        initial_foot_height_m: 0.05,
        ..RunOptions::default()
    };
    assert_eq!(simulate(&params, released, 2, &[0.13]).unwrap().hops.len(), 2);
}

#[test]
fn a_run_of_fixed_controls_needs_a_control() {
    match simulate(&Params::default(), RunOptions::default(), 3, &[]) {
        Err(HopperError::InvalidParameter { name, .. }) => assert_eq!(name, "controls"),
        other => panic!("expected a parameter error, got {other:?}"),
    }
    let closed = RunOptions {
        timing: Timing::Closed,
        initial_foot_height_m: 0.2,
        hop_timeout_s: 1.0,
        ..RunOptions::default()
    };
    assert_eq!(
        simulate(&Params::default(), closed, 1, &[]).unwrap().hops.len(),
        1
    );
}

/// A run serializes (serde) with the names Python and the sweep files use.
#[test]
fn a_run_serializes_with_its_field_names() {
    let options = RunOptions {
        record: true,
        ..RunOptions::default()
    };
    let result = simulate(&Params::default(), options, 2, &[0.13]).unwrap();
    let text = toml::to_string(&result).unwrap();
    let table: toml::Table = text.parse().unwrap();
    assert_eq!(table["status"].as_str(), Some("completed"));
    let hops = table["hops"].as_array().unwrap();
    assert_eq!(hops.len(), 2);
    let apex = hops[1]["apex_foot_height_m"].as_float().unwrap();
    assert_eq!(apex, result.hops[1].apex_foot_height_m);
    assert!(table["trajectory"]["time_s"].as_array().unwrap().len() > 10);
}
