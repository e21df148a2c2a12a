//! `replay` and `record_experiment`: the model driven by logged valve commands for many
//! parameter sets in parallel (system identification), and experiments logged as a device does.

use hopper_core::identify::{self, Experiment, ReplaySpec, Restart, ValveStep};
use hopper_core::model::{Valve, STATE_LEN};
use hopper_core::HopperError;
use numpy::{IntoPyArray, PyArray3, PyArrayMethods, PyReadonlyArray1, PyReadonlyArray2, PyReadonlyArray3};
use pyo3::prelude::*;
use pyo3::types::PyDict;

use crate::errors::to_pyerr;
use crate::params::PyParams;
use crate::run::sensor_model;

/// The replayed states (parameter sets, samples, 5) and one error message (or None) per set.
type Replayed<'py> = (Bound<'py, PyArray3<f64>>, Vec<Option<String>>);

fn invalid(name: &str, reason: String) -> HopperError {
    HopperError::InvalidParameter {
        name: name.into(),
        reason,
    }
}

/// A valve code (0 closed, 1 supply, 2 exhaust) as a state; an error naming `valve` otherwise.
pub(crate) fn valve_from_code(code: i64) -> Result<Valve, HopperError> {
    match code {
        0 => Ok(Valve::Closed),
        1 => Ok(Valve::Supply),
        2 => Ok(Valve::Exhaust),
        other => Err(invalid(
            "valve",
            format!("codes are 0 closed, 1 supply, 2 exhaust; got {other}"),
        )),
    }
}

/// Replays a valve-command schedule through the model for every parameter set, in parallel on
/// `threads` threads (0: one per core) with the interpreter detached. The robot starts at rest
/// (`initial_foot_height_m` 0 with no `initial_stroke_m`: standing), the physical valve in
/// `initial_valve`; `valve_states[i]` is commanded at `valve_times_s[i]` (it acts
/// `valve_delay_s` later); at `restart_times_s[j]` the positions and velocities are reset to
/// `restart_motion[j]` (foot height, foot velocity, body height, body velocity). `motion_each`
/// (parameter sets, restarts, 4) and `initial_heights_m` (one per set) give each set its own
/// restart states and initial foot height instead. Returns the states at `sample_times_s`,
/// shape (parameter sets, samples, 5), NaN for a failed set, and one error message (or None)
/// per set.
#[pyfunction]
#[pyo3(signature = (
    params_list, sample_times_s, valve_times_s, valve_states, restart_times_s, restart_motion, *,
    initial_foot_height_m = 0.0, initial_stroke_m = None, initial_valve = 0, rtol = 1e-8, threads = 0,
    motion_each = None, initial_heights_m = None
))]
#[allow(clippy::too_many_arguments)]
pub fn replay<'py>(
    py: Python<'py>,
    params_list: Vec<PyRef<'py, PyParams>>,
    sample_times_s: PyReadonlyArray1<'py, f64>,
    valve_times_s: PyReadonlyArray1<'py, f64>,
    valve_states: PyReadonlyArray1<'py, i64>,
    restart_times_s: PyReadonlyArray1<'py, f64>,
    restart_motion: PyReadonlyArray2<'py, f64>,
    initial_foot_height_m: f64,
    initial_stroke_m: Option<f64>,
    initial_valve: i64,
    rtol: f64,
    threads: usize,
    motion_each: Option<PyReadonlyArray3<'py, f64>>,
    initial_heights_m: Option<Vec<f64>>,
) -> PyResult<Replayed<'py>> {
    let err = |e| to_pyerr(py, e);
    let valve_times = valve_times_s.as_slice()?;
    let codes = valve_states.as_slice()?;
    if valve_times.len() != codes.len() {
        return Err(err(invalid(
            "valve_states",
            format!("{} states for {} times", codes.len(), valve_times.len()),
        )));
    }
    let valve_steps = valve_times
        .iter()
        .zip(codes)
        .map(|(&t_s, &c)| valve_from_code(c).map(|valve| ValveStep { t_s, valve }))
        .collect::<Result<Vec<_>, _>>()
        .map_err(err)?;
    let restart_times = restart_times_s.as_slice()?;
    let motion = restart_motion.as_array();
    if motion.nrows() != restart_times.len() || (motion.nrows() > 0 && motion.ncols() != 4) {
        return Err(err(invalid(
            "restart_motion",
            format!(
                "needs shape ({}, 4), got {:?}",
                restart_times.len(),
                motion.shape()
            ),
        )));
    }
    let restarts: Vec<Restart> = restart_times
        .iter()
        .enumerate()
        .map(|(j, &t_s)| Restart {
            t_s,
            motion: std::array::from_fn(|i| motion[[j, i]]),
        })
        .collect();
    let spec = ReplaySpec {
        initial_foot_height_m,
        initial_stroke_m,
        initial_valve: valve_from_code(initial_valve).map_err(err)?,
        valve_steps,
        restarts,
        sample_times_s: sample_times_s.as_slice()?.to_vec(),
        rtol,
    };
    let params: Vec<_> = params_list.iter().map(|p| p.inner.clone()).collect();
    let variants = variant_specs(&spec, params.len(), motion_each, initial_heights_m).map_err(err)?;
    let results = py
        .detach(|| match &variants {
            None => identify::replay_many(&params, &spec, threads),
            Some(specs) => identify::replay_each(&params, specs, threads),
        })
        .map_err(err)?;
    let n = spec.sample_times_s.len();
    let mut flat = Vec::with_capacity(results.len() * n * STATE_LEN);
    let mut errors = Vec::with_capacity(results.len());
    for result in &results {
        match result {
            Ok(states) => {
                flat.extend(states.iter().flatten());
                errors.push(None);
            }
            Err(e) => {
                flat.extend(std::iter::repeat_n(f64::NAN, n * STATE_LEN));
                errors.push(Some(e.to_string()));
            }
        }
    }
    let array = flat.into_pyarray(py).reshape([results.len(), n, STATE_LEN])?;
    Ok((array, errors))
}

/// One spec per parameter set when the sets have their own restart states or initial heights.
fn variant_specs(
    spec: &ReplaySpec,
    sets: usize,
    motion_each: Option<PyReadonlyArray3<'_, f64>>,
    initial_heights_m: Option<Vec<f64>>,
) -> Result<Option<Vec<ReplaySpec>>, HopperError> {
    if motion_each.is_none() && initial_heights_m.is_none() {
        return Ok(None);
    }
    let restarts = spec.restarts.len();
    let motion = motion_each.as_ref().map(|m| m.as_array());
    if let Some(m) = &motion {
        if m.shape() != [sets, restarts, 4] {
            return Err(invalid(
                "motion_each",
                format!("needs shape ({sets}, {restarts}, 4), got {:?}", m.shape()),
            ));
        }
    }
    if let Some(h) = &initial_heights_m {
        if h.len() != sets {
            return Err(invalid(
                "initial_heights_m",
                format!("needs {sets} heights (one per parameter set), got {}", h.len()),
            ));
        }
    }
    Ok(Some(
        (0..sets)
            .map(|k| {
                let mut own = spec.clone();
                if let Some(m) = &motion {
                    for (j, r) in own.restarts.iter_mut().enumerate() {
                        r.motion = std::array::from_fn(|i| m[[k, j, i]]);
                    }
                }
                if let Some(h) = &initial_heights_m {
                    own.initial_foot_height_m = h[k];
                }
                own
            })
            .collect(),
    ))
}

/// Runs an experiment as a device logs it: a loop at the IR rate reads the encoder, commands
/// the valve on its ticks and records the readings. `experiment` is "drop" (valve closed,
/// released at rest from `height_m`) or "hops" (open-loop stroke timing from standing, one
/// control per hop, the last repeating). Returns the log's columns (`t_s`, `stroke_m`,
/// `body_height_m`, `valve`, `hop`) and `hops` (one dict of lists).
#[pyfunction]
#[pyo3(signature = (params, experiment, *, duration_s, height_m = 0.2, controls = vec![0.13], sensors, seed = 0))]
#[allow(clippy::too_many_arguments)]
pub fn record_experiment<'py>(
    py: Python<'py>,
    params: &PyParams,
    experiment: &str,
    duration_s: f64,
    height_m: f64,
    controls: Vec<f64>,
    sensors: (f64, f64, f64, f64),
    seed: u64,
) -> PyResult<Bound<'py, PyDict>> {
    let experiment = match experiment {
        "drop" => Experiment::Drop { height_m },
        "hops" => Experiment::Hops { controls },
        other => {
            return Err(to_pyerr(
                py,
                invalid(
                    "experiment",
                    format!("{other:?} is not one of [\"drop\", \"hops\"]"),
                ),
            ))
        }
    };
    let model = sensor_model(Some(sensors), seed).expect("sensors given");
    let inner = params.inner.clone();
    let log = py
        .detach(|| identify::record_experiment(&inner, &experiment, model, duration_s))
        .map_err(|e| to_pyerr(py, e))?;
    let d = PyDict::new(py);
    d.set_item("t_s", log.t_s.into_pyarray(py))?;
    d.set_item("stroke_m", log.stroke_m.into_pyarray(py))?;
    d.set_item("body_height_m", log.body_height_m.into_pyarray(py))?;
    d.set_item("valve", log.valve.into_pyarray(py))?;
    d.set_item("hop", log.hop.into_pyarray(py))?;
    let hops = PyDict::new(py);
    hops.set_item(
        "index",
        log.hops.iter().map(|h| h.index as i64).collect::<Vec<_>>(),
    )?;
    hops.set_item("control", log.hops.iter().map(|h| h.control).collect::<Vec<_>>())?;
    hops.set_item(
        "touchdown_time_s",
        log.hops.iter().map(|h| h.touchdown_time_s).collect::<Vec<_>>(),
    )?;
    hops.set_item(
        "liftoff_time_s",
        log.hops.iter().map(|h| h.liftoff_time_s).collect::<Vec<_>>(),
    )?;
    d.set_item("hops", hops)?;
    Ok(d)
}
