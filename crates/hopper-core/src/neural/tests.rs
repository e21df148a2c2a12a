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
