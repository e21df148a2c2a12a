//! The inverse-dynamics network: a tanh MLP read from a safetensors file and evaluated per hop.

mod features;

use std::collections::BTreeMap;

use safetensors::tensor::TensorView;
use safetensors::{Dtype, SafeTensors};

pub use features::{Feature, HopHistory};

use crate::error::{HopperError, Result};

/// Value of the `format` metadata key of a hopper network file.
pub const FORMAT: &str = "hopper-mlp";
/// Version of the file layout (`format_version`); a reader refuses any other.
pub const FORMAT_VERSION: &str = "1";

/// One affine layer, `y = W x + b`, with `W` stored row-major (`outputs x inputs`).
#[derive(Debug, Clone, PartialEq)]
pub struct Layer {
    pub weight: Vec<f64>,
    pub bias: Vec<f64>,
    pub inputs: usize,
}

impl Layer {
    pub fn outputs(&self) -> usize {
        self.bias.len()
    }

    fn apply(&self, x: &[f64], out: &mut Vec<f64>) {
        out.clear();
        if self.inputs == 0 {
            out.extend_from_slice(&self.bias);
            return;
        }
        for (row, b) in self.weight.chunks_exact(self.inputs).zip(&self.bias) {
            out.push(b + row.iter().zip(x).map(|(w, xi)| w * xi).sum::<f64>());
        }
    }
}

/// A feed-forward net: tanh hidden layers and one linear output, with the normalisation of
/// its inputs and output (`x_n = (x - mean) / std`, `u = mean + std * y_n`). Use it where a
/// control must come from a trained inverse model; load it with [`Mlp::from_safetensors`].
#[derive(Debug, Clone, PartialEq)]
pub struct Mlp {
    pub layers: Vec<Layer>,
    pub inputs: Vec<Feature>,
    pub input_mean: Vec<f64>,
    pub input_std: Vec<f64>,
    pub output_mean: f64,
    pub output_std: f64,
    /// `stroke` or `duty`: what the output controls.
    pub control_variable: String,
    /// Every metadata entry of the file (preset, hashes, training metrics, ...).
    pub metadata: BTreeMap<String, String>,
}

fn tensor(st: &SafeTensors<'_>, name: &str, shape: &[usize]) -> Result<Vec<f64>> {
    let view = st
        .tensor(name)
        .map_err(|_| HopperError::bad_model(format!("tensor `{name}` is missing")))?;
    if view.shape() != shape {
        return Err(HopperError::bad_model(format!(
            "tensor `{name}` has shape {:?}, expected {shape:?}",
            view.shape()
        )));
    }
    let data = view.data();
    let values: Vec<f64> = match view.dtype() {
        Dtype::F64 => data
            .chunks_exact(8)
            .map(|c| f64::from_le_bytes(c.try_into().expect("8 bytes")))
            .collect(),
        Dtype::F32 => data
            .chunks_exact(4)
            .map(|c| f64::from(f32::from_le_bytes(c.try_into().expect("4 bytes"))))
            .collect(),
        other => {
            return Err(HopperError::bad_model(format!(
                "tensor `{name}` has dtype {other:?}; F64 or F32 expected"
            )))
        }
    };
    if let Some(bad) = values.iter().position(|v| !v.is_finite()) {
        return Err(HopperError::bad_model(format!(
            "tensor `{name}` holds a non-finite value at flat index {bad}"
        )));
    }
    Ok(values)
}

fn shape_of(st: &SafeTensors<'_>, name: &str) -> Result<Vec<usize>> {
    st.tensor(name)
        .map(|v| v.shape().to_vec())
        .map_err(|_| HopperError::bad_model(format!("tensor `{name}` is missing")))
}

/// The nets shipped with hopper, by name, as the bytes of their weights files: `default` (the
/// duty cycle) and `default-stroke` (the pressurisation stroke), both trained on the `default`
/// preset at stroke timing (docs/neural.md gives the commands that recreate them).
pub const SHIPPED_NETS: [(&str, &[u8]); 2] = [
    ("default", include_bytes!("../../models/default.safetensors")),
    (
        "default-stroke",
        include_bytes!("../../models/default-stroke.safetensors"),
    ),
];

impl Mlp {
    /// A net shipped with hopper (see [`SHIPPED_NETS`]): use it for a Neuro-PD on the `default`
    /// robot without training one. An unknown name is an `InvalidParameter` naming `name`.
    pub fn shipped(name: &str) -> Result<Mlp> {
        let (_, bytes) = SHIPPED_NETS
            .iter()
            .find(|(known, _)| *known == name)
            .ok_or_else(|| {
                let known: Vec<&str> = SHIPPED_NETS.iter().map(|(known, _)| *known).collect();
                HopperError::invalid("name", format!("no shipped net {name:?} (shipped: {known:?})"))
            })?;
        Mlp::from_safetensors(bytes)
    }

    /// Parses a hopper network file (safetensors: tensors `layers.{i}.weight`,
    /// `layers.{i}.bias`, `input_mean`, `input_std`, `output_mean`, `output_std`; metadata
    /// `format`, `format_version`, `inputs`, `activation`, `control_variable`). Every
    /// inconsistency is a [`HopperError::BadModel`] naming it; nothing is executed or unpickled.
    pub fn from_safetensors(bytes: &[u8]) -> Result<Mlp> {
        let (_, header) = SafeTensors::read_metadata(bytes)
            .map_err(|e| HopperError::bad_model(format!("not a safetensors file: {e}")))?;
        let st = SafeTensors::deserialize(bytes)
            .map_err(|e| HopperError::bad_model(format!("not a safetensors file: {e}")))?;
        let metadata: BTreeMap<String, String> = header
            .metadata()
            .as_ref()
            .map(|m| m.iter().map(|(k, v)| (k.clone(), v.clone())).collect())
            .unwrap_or_default();
        let meta = |key: &str| {
            metadata
                .get(key)
                .cloned()
                .ok_or_else(|| HopperError::bad_model(format!("metadata `{key}` is missing")))
        };
        let format = meta("format")?;
        if format != FORMAT {
            return Err(HopperError::bad_model(format!(
                "format is `{format}`, expected `{FORMAT}`"
            )));
        }
        let version = meta("format_version")?;
        if version != FORMAT_VERSION {
            return Err(HopperError::bad_model(format!(
                "format_version {version} is not supported (this hopper reads {FORMAT_VERSION})"
            )));
        }
        let activation = meta("activation")?;
        if activation != "tanh" {
            return Err(HopperError::bad_model(format!(
                "activation `{activation}` is not supported (tanh)"
            )));
        }
        // Its value, the layers' sizes and the normalisation are checked by `validate` below.
        let control_variable = meta("control_variable")?;
        let inputs = meta("inputs")?
            .split(',')
            .map(|name| Feature::from_name(name.trim()))
            .collect::<Result<Vec<_>>>()?;
        if inputs.is_empty() {
            return Err(HopperError::bad_model("metadata `inputs` is empty"));
        }
        let n_layers = st
            .names()
            .iter()
            .filter(|n| n.starts_with("layers.") && n.ends_with(".weight"))
            .count();
        if n_layers == 0 {
            return Err(HopperError::bad_model("no `layers.{i}.weight` tensors"));
        }
        let mut layers = Vec::with_capacity(n_layers);
        let mut width = inputs.len();
        for i in 0..n_layers {
            let shape = shape_of(&st, &format!("layers.{i}.weight"))?;
            if shape.len() != 2 || shape[1] != width {
                return Err(HopperError::bad_model(format!(
                    "layers.{i}.weight has shape {shape:?}; it must take {width} inputs"
                )));
            }
            let outputs = shape[0];
            let weight = tensor(&st, &format!("layers.{i}.weight"), &[outputs, width])?;
            let bias = tensor(&st, &format!("layers.{i}.bias"), &[outputs])?;
            layers.push(Layer {
                weight,
                bias,
                inputs: width,
            });
            width = outputs;
        }
        let n_in = inputs.len();
        let input_mean = tensor(&st, "input_mean", &[n_in])?;
        let input_std = tensor(&st, "input_std", &[n_in])?;
        let output_mean = tensor(&st, "output_mean", &[1])?[0];
        let output_std = tensor(&st, "output_std", &[1])?[0];
        let net = Mlp {
            layers,
            inputs,
            input_mean,
            input_std,
            output_mean,
            output_std,
            control_variable,
            metadata,
        };
        net.validate()?;
        Ok(net)
    }

    /// Checks that the fields make a net (what [`Mlp::from_safetensors`] checks of a file): at
    /// least one layer, each taking the previous one's outputs with a weight of matching size
    /// and at least one output, the last with exactly one; one finite mean and positive finite
    /// std per input; `control_variable` stroke or duty. Call it on a net built by hand; the
    /// controllers do. Every inconsistency is a [`HopperError::BadModel`] naming it.
    pub fn validate(&self) -> Result<()> {
        let bad = |what: String| Err(HopperError::bad_model(what));
        if self.inputs.is_empty() {
            return bad("the net has no inputs".into());
        }
        if self.layers.is_empty() {
            return bad("the net has no layers".into());
        }
        let mut width = self.inputs.len();
        for (i, layer) in self.layers.iter().enumerate() {
            if layer.inputs != width {
                return bad(format!(
                    "layers.{i} takes {} inputs; it must take {width}",
                    layer.inputs
                ));
            }
            if layer.bias.is_empty() {
                return bad(format!("layers.{i} has no outputs"));
            }
            if layer.weight.len() != layer.bias.len() * width {
                return bad(format!(
                    "layers.{i}.weight has {} values; {} outputs of {width} inputs need {}",
                    layer.weight.len(),
                    layer.bias.len(),
                    layer.bias.len() * width
                ));
            }
            if !layer.weight.iter().chain(&layer.bias).all(|v| v.is_finite()) {
                return bad(format!("layers.{i} has a non-finite weight or bias"));
            }
            width = layer.bias.len();
        }
        if width != 1 {
            return bad(format!(
                "the last layer has {width} outputs; the inverse model has one"
            ));
        }
        let n = self.inputs.len();
        if self.input_mean.len() != n || self.input_std.len() != n {
            return bad(format!(
                "{} input means and {} stds for {n} inputs",
                self.input_mean.len(),
                self.input_std.len()
            ));
        }
        let stds_ok = self
            .input_std
            .iter()
            .chain([&self.output_std])
            .all(|s| s.is_finite() && *s > 0.0);
        if !stds_ok {
            return bad("a normalisation std is not positive and finite".into());
        }
        if !self
            .input_mean
            .iter()
            .chain([&self.output_mean])
            .all(|m| m.is_finite())
        {
            return bad("a normalisation mean is not finite".into());
        }
        if self.control_variable != "stroke" && self.control_variable != "duty" {
            return bad(format!(
                "control_variable `{}` is not stroke or duty",
                self.control_variable
            ));
        }
        Ok(())
    }

    /// The file form of the net (F64 tensors and the metadata, `inputs` and
    /// `control_variable` updated from the fields), readable by [`Mlp::from_safetensors`] and by
    /// `hopper.neural` in Python.
    pub fn to_safetensors(&self) -> Result<Vec<u8>> {
        let bytes = |v: &[f64]| v.iter().flat_map(|x| x.to_le_bytes()).collect::<Vec<u8>>();
        let mut owned: Vec<(String, Vec<usize>, Vec<u8>)> = Vec::new();
        for (i, layer) in self.layers.iter().enumerate() {
            let shape = vec![layer.outputs(), layer.inputs];
            owned.push((format!("layers.{i}.weight"), shape, bytes(&layer.weight)));
            owned.push((
                format!("layers.{i}.bias"),
                vec![layer.outputs()],
                bytes(&layer.bias),
            ));
        }
        let n = self.n_inputs();
        owned.push(("input_mean".into(), vec![n], bytes(&self.input_mean)));
        owned.push(("input_std".into(), vec![n], bytes(&self.input_std)));
        owned.push(("output_mean".into(), vec![1], bytes(&[self.output_mean])));
        owned.push(("output_std".into(), vec![1], bytes(&[self.output_std])));
        let views = owned
            .iter()
            .map(|(name, shape, data)| {
                TensorView::new(Dtype::F64, shape.clone(), data)
                    .map(|v| (name.clone(), v))
                    .map_err(|e| HopperError::bad_model(e.to_string()))
            })
            .collect::<Result<Vec<_>>>()?;
        let mut metadata: std::collections::HashMap<String, String> = self
            .metadata
            .iter()
            .map(|(k, v)| (k.clone(), v.clone()))
            .collect();
        metadata.insert("format".into(), FORMAT.into());
        metadata.insert("format_version".into(), FORMAT_VERSION.into());
        metadata.insert("activation".into(), "tanh".into());
        metadata.insert("control_variable".into(), self.control_variable.clone());
        let names: Vec<_> = self.inputs.iter().map(|f| f.name()).collect();
        metadata.insert("inputs".into(), names.join(","));
        safetensors::serialize(views, Some(metadata)).map_err(|e| HopperError::bad_model(e.to_string()))
    }

    /// Number of inputs.
    pub fn n_inputs(&self) -> usize {
        self.inputs.len()
    }

    /// Activations of the last hidden layer for raw inputs `x` (the regressors of the output
    /// layer, which online adaptation updates); for a net without hidden layers, the normalised
    /// inputs.
    pub fn features(&self, x: &[f64]) -> Vec<f64> {
        let mut a: Vec<f64> = x
            .iter()
            .zip(self.input_mean.iter().zip(&self.input_std))
            .map(|(v, (m, s))| (v - m) / s)
            .collect();
        let mut next = Vec::new();
        for layer in &self.layers[..self.layers.len().saturating_sub(1)] {
            layer.apply(&a, &mut next);
            next.iter_mut().for_each(|v| *v = v.tanh());
            std::mem::swap(&mut a, &mut next);
        }
        a
    }

    /// The net's output (the control, in its units) for raw inputs `x`; NaN if any input is NaN
    /// or the net has no layer (a net built by hand: [`Mlp::validate`] it).
    pub fn predict(&self, x: &[f64]) -> f64 {
        let Some(output) = self.layers.last() else {
            return f64::NAN;
        };
        let phi = self.features(x);
        self.output_mean + self.output_std * output_from(output, &phi)
    }
}

/// The normalised output of a one-output linear layer for the regressors `phi`.
pub fn output_from(layer: &Layer, phi: &[f64]) -> f64 {
    let Some(bias) = layer.bias.first() else {
        return f64::NAN;
    };
    bias + layer.weight.iter().zip(phi).map(|(w, p)| w * p).sum::<f64>()
}

#[cfg(test)]
mod tests;
