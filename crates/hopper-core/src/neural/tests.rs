use super::*;

/// A 3-2-1 net with hand-picked weights.
pub(crate) fn small_net() -> Mlp {
    Mlp {
        layers: vec![
            Layer {
                weight: vec![0.5, -0.25, 1.0, 0.1, 0.2, -0.3],
                bias: vec![0.05, -0.1],
                inputs: 3,
            },
            Layer {
                weight: vec![0.7, -1.2],
                bias: vec![0.3],
                inputs: 2,
            },
        ],
        inputs: vec![Feature::Apex, Feature::ApexChange, Feature::TargetApex],
        input_mean: vec![0.1, 0.0, 0.15],
        input_std: vec![0.05, 0.02, 0.04],
        output_mean: 0.13,
        output_std: 0.01,
        control_variable: "stroke".into(),
        metadata: BTreeMap::from([("preset".to_string(), "default".to_string())]),
    }
}

#[test]
fn prediction_matches_the_formula() {
    let net = small_net();
    let x = [0.12, 0.01, 0.2];
    let n: Vec<f64> = (0..3)
        .map(|i| (x[i] - net.input_mean[i]) / net.input_std[i])
        .collect();
    let h0 = (0.05 + 0.5 * n[0] - 0.25 * n[1] + 1.0 * n[2]).tanh();
    let h1 = (-0.1 + 0.1 * n[0] + 0.2 * n[1] - 0.3 * n[2]).tanh();
    let expected = 0.13 + 0.01 * (0.3 + 0.7 * h0 - 1.2 * h1);
    assert!((net.predict(&x) - expected).abs() < 1e-15);
    assert!(net.predict(&[f64::NAN, 0.0, 0.2]).is_nan());
}

#[test]
fn file_round_trip_is_exact() {
    let net = small_net();
    let bytes = net.to_safetensors().unwrap();
    let back = Mlp::from_safetensors(&bytes).unwrap();
    assert_eq!(back.layers, net.layers);
    assert_eq!(back.inputs, net.inputs);
    assert_eq!(back.metadata["preset"], "default");
    assert_eq!(
        back.predict(&[0.1, 0.0, 0.2]).to_bits(),
        net.predict(&[0.1, 0.0, 0.2]).to_bits()
    );
}

fn reason(bytes: &[u8]) -> String {
    match Mlp::from_safetensors(bytes) {
        Err(HopperError::BadModel { reason }) => reason,
        other => panic!("expected BadModel, got {other:?}"),
    }
}

#[test]
fn corrupt_and_mismatched_files_are_rejected_with_a_reason() {
    let good = small_net().to_safetensors().unwrap();
    assert!(reason(&good[..good.len() - 3]).contains("safetensors"));
    assert!(reason(b"not a file").contains("safetensors"));
    let mut wrong_inputs = small_net();
    wrong_inputs.inputs.pop();
    wrong_inputs.input_mean.pop();
    wrong_inputs.input_std.pop();
    assert!(reason(&wrong_inputs.to_safetensors().unwrap()).contains("inputs"));
    let mut wrong_format = small_net();
    wrong_format.control_variable = "torque".into();
    assert!(reason(&wrong_format.to_safetensors().unwrap()).contains("control_variable"));
    let mut nan = small_net();
    nan.layers[1].bias[0] = f64::NAN;
    assert!(reason(&nan.to_safetensors().unwrap()).contains("non-finite"));
}

#[test]
fn nets_that_do_not_fit_together_are_bad_models_not_panics() {
    let bad = |net: &Mlp| match net.validate() {
        Err(HopperError::BadModel { reason }) => reason,
        other => panic!("expected BadModel, got {other:?}"),
    };
    assert!(small_net().validate().is_ok());
    // A zero-width hidden layer made a file that loaded and then panicked in the simulation.
    let mut zero_width = small_net();
    zero_width.layers = vec![
        Layer {
            weight: vec![],
            bias: vec![],
            inputs: 3,
        },
        Layer {
            weight: vec![],
            bias: vec![0.3],
            inputs: 0,
        },
    ];
    assert!(reason(&zero_width.to_safetensors().unwrap()).contains("no outputs"));
    assert!(bad(&zero_width).contains("no outputs"));
    let mut no_layers = small_net();
    no_layers.layers.clear();
    assert!(bad(&no_layers).contains("no layers"));
    assert!(no_layers.predict(&[0.1, 0.0, 0.2]).is_nan());
    assert_eq!(no_layers.features(&[0.1, 0.0, 0.15]), vec![0.0, 0.0, 0.0]);
    let mut short_weight = small_net();
    short_weight.layers[0].weight.pop();
    assert!(bad(&short_weight).contains("layers.0.weight has 5 values"));
    let mut short_mean = small_net();
    short_mean.input_mean.pop();
    assert!(bad(&short_mean).contains("2 input means"));
    let mut nan_std = small_net();
    nan_std.output_std = f64::NAN;
    assert!(bad(&nan_std).contains("std"));
    assert!(output_from(
        &Layer {
            weight: vec![],
            bias: vec![],
            inputs: 1
        },
        &[]
    )
    .is_nan());
}

#[test]
fn history_gives_features_once_known() {
    let mut h = HopHistory::starting_at(Some(0.1));
    let features = [Feature::Apex, Feature::ApexChange, Feature::TargetApex];
    let mut out = Vec::new();
    assert!(!h.inputs(&features, 0.2, &mut out), "no change known yet");
    h.record(0.13, 0.15);
    assert!(h.inputs(&features, 0.2, &mut out));
    assert!((out[1] - 0.05).abs() < 1e-15 && out[0] == 0.15 && out[2] == 0.2);
    assert!(Feature::from_name("apex_speed").is_err());
}

#[test]
fn shipped_nets_load_by_name_and_an_unknown_name_is_named() {
    // From an apex to a target inside what each net was trained on: a duty cycle, or a stroke
    // inside the actuator's 0.15 m.
    let cases = [
        ("default", "duty", (0.0, 1.0), 0.10, 0.15),
        ("default-stroke", "stroke", (0.10, 0.15), 0.20, 0.19),
    ];
    for (name, variable, range, apex_m, target_m) in cases {
        let net = Mlp::shipped(name).unwrap();
        assert_eq!(net.control_variable, variable, "{name}");
        assert_eq!(net.metadata["preset"], "default", "{name}");
        assert_eq!(net.layers.last().unwrap().outputs(), 1, "{name}");
        let x: Vec<f64> = net
            .inputs
            .iter()
            .map(|f| match f {
                Feature::Apex | Feature::PreviousApex => apex_m,
                Feature::ApexChange => 0.0,
                Feature::PreviousControl => (range.0 + range.1) / 2.0,
                Feature::TargetApex => target_m,
            })
            .collect();
        let control = net.predict(&x);
        assert!(range.0 <= control && control <= range.1, "{name}: {control}");
    }
    match Mlp::shipped("paper") {
        Err(HopperError::InvalidParameter { name, reason }) => {
            assert_eq!(name, "name");
            assert!(reason.contains("default-stroke"), "{reason}");
        }
        other => panic!("{other:?}"),
    }
}
