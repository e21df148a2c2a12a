//! Maps core errors to the Python exception hierarchy defined in `hopper.errors`.

use hopper_core::HopperError;
use pyo3::exceptions::PyRuntimeError;
use pyo3::prelude::*;

/// Converts a core error into the matching `hopper.errors` exception, with `t` and `state`
/// attributes on solver failures and `name` on parameter errors.
pub fn to_pyerr(py: Python<'_>, err: HopperError) -> PyErr {
    to_pyerr_noted(py, err, "")
}

/// A `hopper.errors.ParameterError` naming `name`.
pub fn parameter_error(py: Python<'_>, name: &str, reason: impl Into<String>) -> PyErr {
    let name = name.to_string();
    to_pyerr(
        py,
        HopperError::InvalidParameter {
            name,
            reason: reason.into(),
        },
    )
}

/// `to_pyerr` with `note` in front of the error's message (for an error raised again).
pub fn to_pyerr_noted(py: Python<'_>, err: HopperError, note: &str) -> PyErr {
    match build(py, &err, note) {
        Ok(e) => e,
        Err(lookup) => PyRuntimeError::new_err(format!("{err} (and hopper.errors failed: {lookup})")),
    }
}

/// An instance of the class `class_name` of `hopper.errors`, made with `message`.
fn new_error<'py>(py: Python<'py>, class_name: &str, message: &str) -> PyResult<Bound<'py, PyAny>> {
    py.import("hopper.errors")?.getattr(class_name)?.call1((message,))
}

fn build(py: Python<'_>, err: &HopperError, note: &str) -> PyResult<PyErr> {
    let class_name = match err {
        HopperError::InvalidParameter { .. } => "ParameterError",
        HopperError::StepSizeTooSmall { .. } => "StepSizeTooSmallError",
        HopperError::TooManySteps { .. } => "TooManyStepsError",
        HopperError::Chattering { .. } => "ChatteringError",
        HopperError::NonFiniteState { .. } => "NonFiniteStateError",
        HopperError::VolumeCollapsed { .. } => "VolumeCollapsedError",
        HopperError::Interrupted { .. } => "InterruptedRun",
        HopperError::BadModel { .. } => "ModelFileError",
    };
    let instance = new_error(py, class_name, &format!("{note}{err}"))?;
    if let HopperError::InvalidParameter { name, .. } = err {
        instance.setattr("name", name)?;
    }
    if let Some(t) = err.time_s() {
        instance.setattr("t", t)?;
    }
    if let Some(state) = err.state() {
        instance.setattr("state", state.to_vec())?;
    }
    Ok(PyErr::from_value(instance))
}

/// A `hopper.errors.InterruptedRun` carrying what was finished in its `result`.
pub fn interrupted(py: Python<'_>, message: &str, result: Bound<'_, PyAny>) -> PyResult<PyErr> {
    let instance = new_error(py, "InterruptedRun", message)?;
    instance.setattr("result", result)?;
    Ok(PyErr::from_value(instance))
}

/// A `hopper.errors.UsageError` (a `RuntimeError` too): a method called in a state that does
/// not allow it.
pub fn usage_error(py: Python<'_>, message: String) -> PyErr {
    match new_error(py, "UsageError", &message) {
        Ok(instance) => PyErr::from_value(instance),
        Err(lookup) => PyRuntimeError::new_err(format!("{message} (and hopper.errors failed: {lookup})")),
    }
}
