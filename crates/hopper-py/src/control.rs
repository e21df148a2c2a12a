//! Controllers from Python: a built-in law given as a dict (runs in Rust), or any Python object
//! with a `control(index, last_hop)` method (called back with the interpreter re-attached).

use std::sync::Mutex;

use hopper_core::control::{
    BuiltIn, HopController, Law, NeuroController, NeuroMode, NeuroSettings, Rls, Schedule, ScheduleBasis,
    Windup,
};
use hopper_core::sim::{ControlVariable, Controller, HopRecord};
use hopper_core::{HopperError, Params};
use pyo3::prelude::*;
use pyo3::types::PyDict;

use crate::errors::to_pyerr;
use crate::neural::PyNetwork;
use crate::run::HOP_FLOATS;

fn invalid(name: &str, reason: impl Into<String>) -> HopperError {
    HopperError::InvalidParameter {
        name: name.into(),
        reason: reason.into(),
    }
}

/// `spec[key]` as a number; missing or None: `default` (a `ParameterError` naming `key` if there
/// is none); a value that is not a real number (a string, a bool) is a `ParameterError` naming it.
fn get_f64(spec: &Bound<'_, PyDict>, key: &str, default: Option<f64>) -> PyResult<f64> {
    match spec.get_item(key)? {
        Some(v) if !v.is_none() => number(key, &v),
        _ => default.ok_or_else(|| to_pyerr(spec.py(), invalid(key, "is required"))),
    }
}

/// A gain: a real number, never None (None is no gain, not the default one).
fn get_gain(spec: &Bound<'_, PyDict>, key: &str) -> PyResult<f64> {
    match spec.get_item(key)? {
        Some(v) => number(key, &v),
        None => Ok(0.0),
    }
}

/// Whether `value` is a bool: Python's, or NumPy's (`numpy.bool_`, which converts to a float).
pub(crate) fn is_bool(value: &Bound<'_, PyAny>) -> PyResult<bool> {
    if value.is_instance_of::<pyo3::types::PyBool>() {
        return Ok(true);
    }
    let kind = value.get_type();
    Ok(kind.module()?.to_str()? == "numpy" && matches!(kind.name()?.to_str()?, "bool" | "bool_"))
}

/// `value` as a real number (not a bool), else a `ParameterError` naming `key`.
pub(crate) fn number(key: &str, value: &Bound<'_, PyAny>) -> PyResult<f64> {
    let is_bool = is_bool(value)?;
    match value.extract::<f64>() {
        Ok(x) if !is_bool => Ok(x),
        _ => Err(to_pyerr(
            value.py(),
            invalid(key, format!("must be a real number, got {}", value.repr()?)),
        )),
    }
}

/// `spec[key]`, or a `ParameterError` naming `name` with `reason` when it is missing.
fn required<'py>(
    spec: &Bound<'py, PyDict>,
    key: &str,
    name: &str,
    reason: &str,
) -> PyResult<Bound<'py, PyAny>> {
    spec.get_item(key)?
        .ok_or_else(|| to_pyerr(spec.py(), invalid(name, reason)))
}

fn get_str(spec: &Bound<'_, PyDict>, key: &str, default: &str) -> PyResult<String> {
    match spec.get_item(key)? {
        Some(v) if !v.is_none() => v.extract::<String>(),
        _ => Ok(default.to_string()),
    }
}

fn choice<T: Copy>(py: Python<'_>, key: &str, value: &str, options: &[(&str, T)]) -> PyResult<T> {
    match options.iter().find(|(name, _)| *name == value) {
        Some((_, v)) => Ok(*v),
        None => {
            let names: Vec<_> = options.iter().map(|(n, _)| format!("{n:?}")).collect();
            Err(to_pyerr(
                py,
                invalid(key, format!("{value:?} is not one of {}", names.join(", "))),
            ))
        }
    }
}

/// Builds a built-in controller from its spec dict (see `hopper.control`): `law` ("incremental",
/// "pid" or "neuro"), gains `kp`, `ki`, `kd`, `windup` ("clamp" or "none"), `setpoints` (a list of
/// `(from, height_m)`), `basis` ("hop" or "time"), `sign` (+1 or -1), `initial` and `limits`; a
/// "neuro" law adds `model` (a `Network`), `mode` ("on_change" or "feedforward"),
/// `initial_apex_m` and `adapt` (None or `{"forgetting": .., "initial_covariance": ..}`).
pub fn built_in(
    py: Python<'_>,
    spec: &Bound<'_, PyDict>,
    params: &Params,
    variable: ControlVariable,
) -> PyResult<BuiltIn> {
    let law_name: String = required(spec, "law", "law", "is required")?.extract()?;
    let kp = get_gain(spec, "kp")?;
    let kd = get_gain(spec, "kd")?;
    let basis_name = get_str(spec, "basis", "hop")?;
    let basis = choice(
        py,
        "basis",
        &basis_name,
        &[("hop", ScheduleBasis::Hop), ("time", ScheduleBasis::Time)],
    )?;
    let points: Vec<(f64, f64)> = required(spec, "setpoints", "setpoint", "is required")?.extract()?;
    let schedule = Schedule::new(basis, points).map_err(|e| to_pyerr(py, e))?;
    let (default_sign, default_limits) = (variable.plant_sign(), variable.limits(params));
    let sign = get_f64(spec, "sign", Some(default_sign))?;
    let limits = match spec.get_item("limits")? {
        Some(v) if !v.is_none() => v.extract::<(f64, f64)>()?,
        _ => default_limits,
    };
    let initial = get_f64(spec, "initial", Some(0.5 * (limits.0 + limits.1)))?;
    let law = match law_name.as_str() {
        "incremental" => Law::Incremental { kp, kd },
        "pid" => {
            let windup_name = get_str(spec, "windup", "clamp")?;
            let windup = choice(
                py,
                "windup",
                &windup_name,
                &[("clamp", Windup::Clamp), ("none", Windup::None)],
            )?;
            Law::Pid {
                kp,
                ki: get_gain(spec, "ki")?,
                kd,
                windup,
            }
        }
        "neuro" => {
            return neuro(py, spec, variable, schedule, (kp, kd, sign, initial, limits)).map(Into::into)
        }
        other => {
            let reason = format!("{other:?} is not \"incremental\", \"pid\" or \"neuro\"");
            return Err(to_pyerr(py, invalid("law", reason)));
        }
    };
    let c = HopController::new(law, schedule, sign, initial, limits).map_err(|e| to_pyerr(py, e))?;
    Ok(c.into())
}

fn neuro(
    py: Python<'_>,
    spec: &Bound<'_, PyDict>,
    variable: ControlVariable,
    schedule: Schedule,
    (kp, kd, sign, initial, limits): (f64, f64, f64, f64, (f64, f64)),
) -> PyResult<NeuroController> {
    let net = required(spec, "model", "model", "is required for a neuro law")?
        .extract::<PyRef<'_, PyNetwork>>()?
        .inner
        .clone();
    let wanted = match variable {
        ControlVariable::Stroke => "stroke",
        ControlVariable::Duty => "duty",
    };
    if net.control_variable != wanted {
        let reason = format!(
            "the net predicts the {}, the run controls the {wanted}",
            net.control_variable
        );
        return Err(to_pyerr(py, HopperError::BadModel { reason }));
    }
    let mode_name = get_str(spec, "mode", "on_change")?;
    let modes = [
        ("on_change", NeuroMode::OnSetpointChange),
        ("feedforward", NeuroMode::FeedForward),
    ];
    let mode = choice(py, "mode", &mode_name, &modes)?;
    let adaptation = match spec.get_item("adapt")? {
        Some(v) if !v.is_none() => {
            let d = v.cast::<PyDict>()?;
            let forgetting = get_f64(d, "forgetting", Some(0.95))?;
            let covariance = get_f64(d, "initial_covariance", Some(1.0))?;
            Some(Rls::new(forgetting, covariance).map_err(|e| to_pyerr(py, e))?)
        }
        _ => None,
    };
    let initial_apex_m = match spec.get_item("initial_apex_m")? {
        Some(v) if !v.is_none() => Some(v.extract::<f64>()?),
        _ => None,
    };
    let settings = NeuroSettings {
        mode,
        kp,
        kd,
        sign,
        initial_control: initial,
        limits,
        initial_apex_m,
        band: (
            get_f64(spec, "band_relative", Some(0.05))?,
            get_f64(spec, "band_absolute_m", Some(0.01))?,
        ),
        adaptation,
    };
    NeuroController::new(net, schedule, settings).map_err(|e| to_pyerr(py, e))
}

/// The record of a hop as the dict a Python controller receives.
pub fn hop_dict<'py>(py: Python<'py>, h: &HopRecord) -> PyResult<Bound<'py, PyDict>> {
    let d = PyDict::new(py);
    d.set_item("hop", h.index)?;
    for (name, f) in HOP_FLOATS {
        d.set_item(name, f(h))?;
    }
    d.set_item("events", h.events)?;
    Ok(d)
}

/// A Python object used as a controller: `control(index, last_hop_dict_or_None) -> float` and
/// optionally `setpoint(index, start_s) -> float`. The first exception it raises stops the run
/// and is re-raised afterwards.
pub struct PythonController {
    object: Py<PyAny>,
    pub error: Mutex<Option<PyErr>>,
}

impl PythonController {
    pub fn new(object: Py<PyAny>) -> Self {
        PythonController {
            object,
            error: Mutex::new(None),
        }
    }

    fn failed(&self) -> bool {
        self.error.lock().map(|e| e.is_some()).unwrap_or(true)
    }

    fn store(&self, err: PyErr) {
        if let Ok(mut slot) = self.error.lock() {
            slot.get_or_insert(err);
        }
    }
}

impl Controller for PythonController {
    fn control(&mut self, index: usize, last: Option<&HopRecord>) -> f64 {
        if self.failed() {
            return f64::NAN;
        }
        let result = Python::attach(|py| -> PyResult<f64> {
            let last = match last {
                Some(h) => hop_dict(py, h)?.into_any(),
                None => py.None().into_bound(py),
            };
            let value = self.object.bind(py).call_method1("control", (index, last))?;
            number("controller.control()", &value).map_err(|_| {
                to_pyerr(
                    py,
                    invalid(
                        "controller",
                        format!(
                            "control({index}, last_hop) must return a real number, got {}",
                            value.repr().map(|r| r.to_string()).unwrap_or_else(|_| "?".into())
                        ),
                    ),
                )
            })
        });
        result.unwrap_or_else(|err| {
            self.store(err);
            f64::NAN
        })
    }

    fn setpoint(&self, index: usize, start_s: f64) -> f64 {
        Python::attach(|py| {
            let object = self.object.bind(py);
            if !object.hasattr("setpoint").unwrap_or(false) {
                return f64::NAN;
            }
            // A setpoint() that fails fails the run (at the next control), not silently NaN.
            match object
                .call_method1("setpoint", (index, start_s))
                .and_then(|v| number("controller.setpoint()", &v))
            {
                Ok(v) => v,
                Err(err) => {
                    self.store(err);
                    f64::NAN
                }
            }
        })
    }
}

/// Hops after `start` until the apex heights enter the settling band around their set-points
/// and stay there (the one definition of settling); None if they never do.
#[pyfunction]
#[pyo3(signature = (heights, setpoints, start = 0, relative = 0.05, absolute_m = 0.01))]
pub fn settling_hop(
    heights: numpy::PyReadonlyArray1<'_, f64>,
    setpoints: numpy::PyReadonlyArray1<'_, f64>,
    start: usize,
    relative: f64,
    absolute_m: f64,
) -> PyResult<Option<usize>> {
    let band = hopper_core::control::Band { relative, absolute_m };
    Ok(hopper_core::control::settling_hop(
        heights.as_slice()?,
        setpoints.as_slice()?,
        start,
        band,
    ))
}

/// Checks what a built-in law's spec says without a robot (set-points, gains, sign, limits,
/// initial control, windup, mode, adaptation): a bad value is a `ParameterError` naming it.
/// The controllers call it when they are made, so that a mistake shows where it was written;
/// what depends on the robot (its actuator limits, the run's control variable) is checked when
/// a run starts.
#[pyfunction]
pub fn check_law(py: Python<'_>, spec: &Bound<'_, PyDict>) -> PyResult<()> {
    // Any robot serves: it only fills the defaults the spec leaves out (the limits, which clamp
    // the initial control rather than reject it, and the sign). A net is checked against its
    // own control variable.
    let variable = match spec.get_item("model")? {
        Some(model) if !model.is_none() => match model.extract::<PyRef<'_, PyNetwork>>() {
            Ok(net) if net.inner.control_variable == "duty" => ControlVariable::Duty,
            _ => ControlVariable::Stroke,
        },
        _ => ControlVariable::Stroke,
    };
    let robot = Params::preset("default").map_err(|e| to_pyerr(py, e))?;
    built_in(py, spec, &robot, variable).map(|_| ())
}

/// Checks an RLS adaptation's settings (`forgetting` in (0, 1], `initial_covariance` > 0).
#[pyfunction]
pub fn check_rls(py: Python<'_>, forgetting: f64, initial_covariance: f64) -> PyResult<()> {
    Rls::new(forgetting, initial_covariance)
        .map(|_| ())
        .map_err(|e| to_pyerr(py, e))
}

/// Checks a sensor model's settings (rates, noise, cut-off, resolution).
#[pyfunction]
pub fn check_sensors(
    py: Python<'_>,
    ir_rate_hz: f64,
    ir_noise_m: f64,
    ir_cutoff_hz: f64,
    encoder_resolution_m: f64,
) -> PyResult<()> {
    let model = hopper_core::sim::SensorModel {
        ir_rate_hz,
        ir_noise_m,
        ir_cutoff_hz,
        encoder_resolution_m,
        seed: 0,
    };
    model.validate().map_err(|e| to_pyerr(py, e))
}
