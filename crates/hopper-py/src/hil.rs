//! `HopLaw`: a built-in controller (P, PD, PID, Neuro-PD) stepped one hop at a time, for control
//! loops that run outside the simulator (hardware in the loop).

use hopper_core::sim::{ControlVariable, Controller, HopRecord};
use pyo3::prelude::*;
use pyo3::types::PyDict;

use crate::control::built_in;
use crate::errors::to_pyerr;
use crate::params::PyParams;

/// A built-in hop-to-hop controller from its spec dict (`hopper.control.P(...).spec()`),
/// stepped by the caller: `control(index, measured_apex_m, apex_time_s)` after each apex gives
/// the next hop's control (the same law, clamps and anti-windup as inside `simulate`).
#[pyclass(name = "HopLaw", module = "hopper._core")]
pub struct PyHopLaw {
    inner: hopper_core::control::BuiltIn,
    last_control: f64,
}

#[pymethods]
impl PyHopLaw {
    #[new]
    #[pyo3(signature = (spec, params, control_variable = "stroke"))]
    fn new(
        py: Python<'_>,
        spec: &Bound<'_, PyDict>,
        params: &PyParams,
        control_variable: &str,
    ) -> PyResult<Self> {
        let variable = ControlVariable::parse(control_variable).map_err(|e| to_pyerr(py, e))?;
        Ok(PyHopLaw {
            inner: built_in(py, spec, &params.inner, variable)?,
            last_control: f64::NAN,
        })
    }

    /// The control of hop `index`: the initial control for the first hop (`measured_apex_m`
    /// None), else the law's update from the apex that ended hop `index - 1` (NaN: a dropout,
    /// the last control is kept). `applied_control` is what that hop really applied (default:
    /// this law's last output), which a Neuro-PD learns from.
    #[pyo3(signature = (index, measured_apex_m = None, apex_time_s = 0.0, applied_control = None))]
    fn control(
        &mut self,
        index: usize,
        measured_apex_m: Option<f64>,
        apex_time_s: f64,
        applied_control: Option<f64>,
    ) -> f64 {
        let next = match measured_apex_m {
            None => self.inner.control(index, None),
            Some(h) => {
                let mut record = HopRecord::new(index.saturating_sub(1), f64::NAN, f64::NAN);
                record.measured_apex_m = h;
                record.apex_time_s = apex_time_s;
                record.control = applied_control.unwrap_or(self.last_control);
                self.inner.control(index, Some(&record))
            }
        };
        self.last_control = next;
        next
    }

    /// The set-point (m) of hop `index` starting at `start_s`.
    #[pyo3(signature = (index, start_s = 0.0))]
    fn setpoint(&self, index: usize, start_s: f64) -> f64 {
        self.inner.setpoint(index, start_s)
    }
}
