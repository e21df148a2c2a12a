//! `simulate`: one run, extracted and validated while attached, integrated detached.

use std::sync::atomic::AtomicBool;

use hopper_core::model::STATE_LEN;
use hopper_core::sim::{
    ControlVariable, Controller, FixedControls, HopRecord, RunOptions, RunResult, SensorModel, Simulation,
    Timing,
};
use hopper_core::solver::MethodChoice;
use hopper_core::HopperError;
use numpy::{IntoPyArray, PyReadonlyArray1};
use pyo3::prelude::*;
use pyo3::types::PyDict;

use crate::control;
use crate::errors::to_pyerr;
use crate::interrupt::detached_with_ctrl_c;
use crate::params::PyParams;

/// A per-hop column: its name and how to read it from a record.
type HopColumn = (&'static str, fn(&HopRecord) -> f64);

/// The numeric fields of a hop record as they appear in Python (besides `hop` and `events`).
pub const HOP_FLOATS: [HopColumn; 17] = [
    ("control", |h| h.control),
    ("setpoint_m", |h| h.setpoint_m),
    ("measured_apex_m", |h| h.measured_apex_m),
    ("start_time_s", |h| h.start_time_s),
    ("touchdown_time_s", |h| h.touchdown_time_s),
    ("pressurise_time_s", |h| h.pressurise_time_s),
    ("liftoff_time_s", |h| h.liftoff_time_s),
    ("exhaust_time_s", |h| h.exhaust_time_s),
    ("apex_time_s", |h| h.apex_time_s),
    ("apex_foot_height_m", |h| h.apex_foot_height_m),
    ("apex_body_height_m", |h| h.apex_body_height_m),
    ("apex_stroke_m", |h| h.apex_stroke_m),
    ("min_stroke_m", |h| h.min_stroke_m),
    ("max_stroke_m", |h| h.max_stroke_m),
    ("peak_pressure_pa", |h| h.peak_pressure_pa),
    ("apex_energy_j", |h| h.apex_energy_j),
    ("steps", |h| h.steps as f64),
];

/// Hop records as columns: one numpy array per field.
pub fn hop_columns<'py>(py: Python<'py>, hops: &[HopRecord]) -> PyResult<Bound<'py, PyDict>> {
    let d = PyDict::new(py);
    d.set_item(
        "hop",
        hops.iter()
            .map(|h| h.index as i64)
            .collect::<Vec<i64>>()
            .into_pyarray(py),
    )?;
    for (name, f) in HOP_FLOATS {
        d.set_item(name, hops.iter().map(f).collect::<Vec<f64>>().into_pyarray(py))?;
    }
    d.set_item(
        "events",
        hops.iter()
            .map(|h| h.events as i64)
            .collect::<Vec<i64>>()
            .into_pyarray(py),
    )?;
    Ok(d)
}

const STATE_NAMES: [&str; STATE_LEN] = [
    "foot_height_m",
    "foot_velocity_m_s",
    "body_height_m",
    "body_velocity_m_s",
    "pressure_pa",
];

fn result_dict<'py>(py: Python<'py>, result: RunResult) -> PyResult<Bound<'py, PyDict>> {
    let d = PyDict::new(py);
    d.set_item("hops", hop_columns(py, &result.hops)?)?;
    d.set_item("status", result.status.as_str())?;
    d.set_item("final_time_s", result.final_time_s)?;
    d.set_item("final_state", result.final_state.to_vec().into_pyarray(py))?;
    let s = result.stats;
    let stats = PyDict::new(py);
    stats.set_item("steps", s.steps)?;
    stats.set_item("rejected_steps", s.rejected_steps)?;
    stats.set_item("rhs_evaluations", s.rhs_evaluations)?;
    stats.set_item("jacobian_evaluations", s.jacobian_evaluations)?;
    stats.set_item("events", s.events)?;
    d.set_item("stats", stats)?;
    if let Some(traj) = result.trajectory {
        let t = PyDict::new(py);
        for (i, name) in STATE_NAMES.iter().enumerate() {
            t.set_item(
                *name,
                traj.state
                    .iter()
                    .map(|s| s[i])
                    .collect::<Vec<f64>>()
                    .into_pyarray(py),
            )?;
        }
        t.set_item("time_s", traj.time_s.into_pyarray(py))?;
        t.set_item("stroke_m", traj.stroke_m.into_pyarray(py))?;
        t.set_item("valve", traj.valve.into_pyarray(py))?;
        t.set_item("ground_contact", traj.ground_contact.into_pyarray(py))?;
        t.set_item("energy_j", traj.energy_j.into_pyarray(py))?;
        d.set_item("trajectory", t)?;
    } else {
        d.set_item("trajectory", py.None())?;
    }
    Ok(d)
}

/// The sensor model from its Python tuple `(ir_rate_hz, ir_noise_m, ir_cutoff_hz,
/// encoder_resolution_m)` (see `hopper.control.Sensors`) and the run's seed.
pub fn sensor_model(sensors: Option<(f64, f64, f64, f64)>, seed: u64) -> Option<SensorModel> {
    sensors.map(
        |(ir_rate_hz, ir_noise_m, ir_cutoff_hz, encoder_resolution_m)| SensorModel {
            ir_rate_hz,
            ir_noise_m,
            ir_cutoff_hz,
            encoder_resolution_m,
            seed,
        },
    )
}

/// Runs `hops` hops with the interpreter detached; Ctrl-C stops the run within a few steps and
/// the hops finished are kept.
fn run_detached<C: Controller + Send>(
    py: Python<'_>,
    sim: &mut Simulation,
    hops: usize,
    controller: C,
) -> (C, hopper_core::Result<RunResult>) {
    let cancel = AtomicBool::new(false);
    detached_with_ctrl_c(py, &cancel, || {
        let mut controller = controller;
        let result = sim.run(hops, &mut controller, Some(&cancel));
        (controller, result)
    })
}

/// A `ParameterError` naming `name[i]` for the first value that is not finite.
pub(crate) fn check_finite(py: Python<'_>, name: &str, values: &[f64]) -> PyResult<()> {
    match values.iter().enumerate().find(|(_, v)| !v.is_finite()) {
        Some((i, v)) => Err(to_pyerr(
            py,
            HopperError::InvalidParameter {
                name: name.into(),
                reason: format!("{name}[{i}] must be finite, got {v}"),
            },
        )),
        None => Ok(()),
    }
}

/// The integration method named `name` (`auto`, `rodas5p`, `tsit5` or `dopri5`), or a
/// `ParameterError` naming `method`.
pub(crate) fn parse_method(py: Python<'_>, name: &str) -> PyResult<MethodChoice> {
    MethodChoice::from_name(name).ok_or_else(|| {
        to_pyerr(
            py,
            HopperError::InvalidParameter {
                name: "method".into(),
                reason: format!(
                    "must be one of {}, got {name:?}",
                    MethodChoice::ALL.map(|m| format!("'{}'", m.name())).join(", ")
                ),
            },
        )
    })
}

/// Runs one simulation of `hops` hops; returns a dict with `hops` (columns), `trajectory` (or
/// None), `status`, `stats`. The per-hop control comes from `controller` if given (a dict
/// describing a built-in law, which runs in Rust, or an object with a
/// `control(index, last_hop)` method, called back for every hop), otherwise from `controls`
/// (one value per hop, the last repeating).
#[pyfunction]
#[pyo3(signature = (
    params, hops, controls, *, controller = None, timing = "stroke", control_variable = None,
    rtol = 1e-6, atol = None, method = "auto",
    initial_foot_height_m = 0.0, initial_stroke_m = None, exhaust_delay_after_liftoff_s = 0.0,
    hop_timeout_s = 5.0, max_time_s = None, max_steps_per_hop = 200_000, max_events_per_instant = 64,
    record = false, sensors = None, seed = 0
))]
#[allow(clippy::too_many_arguments)]
pub fn simulate<'py>(
    py: Python<'py>,
    params: &PyParams,
    hops: usize,
    controls: PyReadonlyArray1<'py, f64>,
    controller: Option<&Bound<'py, PyAny>>,
    timing: &str,
    control_variable: Option<&str>,
    rtol: f64,
    atol: Option<[f64; STATE_LEN]>,
    method: &str,
    initial_foot_height_m: f64,
    initial_stroke_m: Option<f64>,
    exhaust_delay_after_liftoff_s: f64,
    hop_timeout_s: f64,
    max_time_s: Option<f64>,
    max_steps_per_hop: u64,
    max_events_per_instant: u32,
    record: bool,
    sensors: Option<(f64, f64, f64, f64)>,
    seed: u64,
) -> PyResult<Bound<'py, PyDict>> {
    let controls = controls.as_slice()?.to_vec();
    let timing = Timing::parse(timing).map_err(|e| to_pyerr(py, e))?;
    let method = parse_method(py, method)?;
    let control_variable = control_variable
        .map(ControlVariable::parse)
        .transpose()
        .map_err(|e| to_pyerr(py, e))?;
    if controller.is_none() && timing != Timing::Closed {
        if controls.is_empty() {
            return Err(to_pyerr(
                py,
                HopperError::InvalidParameter {
                    name: "control".into(),
                    reason: "needs at least one value".into(),
                },
            ));
        }
        check_finite(py, "control", &controls)?;
    }
    let options = RunOptions {
        timing,
        control_variable,
        rtol,
        atol,
        method,
        initial_foot_height_m,
        initial_stroke_m,
        exhaust_delay_after_liftoff_s,
        hop_timeout_s,
        max_time_s: max_time_s.unwrap_or(f64::INFINITY),
        max_steps_per_hop,
        max_events_per_instant,
        record,
        sensors: sensor_model(sensors, seed),
        ..RunOptions::default()
    };
    let options_variable = options.variable();
    let mut sim = Simulation::new(&params.inner, options).map_err(|e| to_pyerr(py, e))?;
    let result = match controller {
        None => run_detached(py, &mut sim, hops, FixedControls(controls)).1,
        Some(spec) if spec.is_instance_of::<PyDict>() => {
            let spec = spec.cast::<PyDict>()?;
            let law = control::built_in(py, spec, &params.inner, options_variable)?;
            run_detached(py, &mut sim, hops, law).1
        }
        Some(object) => {
            if !object.hasattr("control")? {
                return Err(to_pyerr(
                    py,
                    HopperError::InvalidParameter {
                        name: "controller".into(),
                        reason: "needs a control(index, last_hop) method or a built-in law dict".into(),
                    },
                ));
            }
            let (python, result) = run_detached(
                py,
                &mut sim,
                hops,
                control::PythonController::new(object.clone().unbind()),
            );
            if let Some(err) = python.error.into_inner().ok().flatten() {
                return Err(err);
            }
            result
        }
    };
    let result = result.map_err(|e| to_pyerr(py, e))?;
    result_dict(py, result)
}
