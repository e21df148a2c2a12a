//! `simulate_batch`: many independent runs on a rayon pool, detached, stoppable with Ctrl-C.

use std::sync::atomic::{AtomicBool, Ordering};

use hopper_core::model::STATE_LEN;
use hopper_core::sim::{ControlVariable, RunOptions, Timing};
use hopper_core::sweep::{run_batch_on, ControlSpec, Job};
use hopper_core::HopperError;
use pyo3::prelude::*;
use pyo3::types::{PyDict, PyList};

use crate::control;
use crate::errors::to_pyerr;
use crate::interrupt::detached_with_ctrl_c;
use crate::params::PyParams;
use crate::run::hop_columns;

pub use hopper_core::sweep::MAX_THREADS;

/// A `ParameterError` naming `threads` above [`MAX_THREADS`].
pub fn check_threads(py: Python<'_>, threads: usize) -> PyResult<()> {
    if threads > MAX_THREADS {
        return Err(to_pyerr(
            py,
            HopperError::InvalidParameter {
                name: "threads".into(),
                reason: format!("must be at most {MAX_THREADS}, got {threads}"),
            },
        ));
    }
    Ok(())
}

/// Runs one simulation per parameter set, in parallel on `threads` threads (0: one per core),
/// the interpreter detached; Ctrl-C stops the batch (runs not finished report "interrupted").
/// Every run gets the same options and either its fixed `controls` (one list per run, or one
/// list for all) or its own copy of the built-in `controller` (a dict, see `hopper.control`);
/// `initial_foot_height_m` is one height per run or one for all. Returns one dict per run, in
/// order: `hops` (columns), `status`, and `error` (None, or the error's message).
#[pyfunction]
#[pyo3(signature = (
    params_list, hops, controls, *, controller = None, timing = "stroke", control_variable = None,
    rtol = 1e-6, atol = None, method = "auto", initial_foot_height_m = vec![0.0],
    exhaust_delay_after_liftoff_s = vec![0.0], hop_timeout_s = 5.0, threads = 0
))]
#[allow(clippy::too_many_arguments)]
pub fn simulate_batch<'py>(
    py: Python<'py>,
    params_list: Vec<PyRef<'py, PyParams>>,
    hops: usize,
    controls: Vec<Vec<f64>>,
    controller: Option<&Bound<'py, PyDict>>,
    timing: &str,
    control_variable: Option<&str>,
    rtol: f64,
    atol: Option<[f64; STATE_LEN]>,
    method: &str,
    initial_foot_height_m: Vec<f64>,
    exhaust_delay_after_liftoff_s: Vec<f64>,
    hop_timeout_s: f64,
    threads: usize,
) -> PyResult<Bound<'py, PyList>> {
    check_threads(py, threads)?;
    let timing = Timing::parse(timing).map_err(|e| to_pyerr(py, e))?;
    let method = crate::run::parse_method(py, method)?;
    let control_variable = control_variable
        .map(ControlVariable::parse)
        .transpose()
        .map_err(|e| to_pyerr(py, e))?;
    let n = params_list.len();
    let per_run = |name: &str, len: usize| -> PyResult<()> {
        if len == 1 || len == n {
            Ok(())
        } else {
            Err(to_pyerr(
                py,
                HopperError::InvalidParameter {
                    name: name.into(),
                    reason: format!("needs 1 or {n} entries (one per run), got {len}"),
                },
            ))
        }
    };
    per_run("initial_foot_height_m", initial_foot_height_m.len())?;
    per_run(
        "exhaust_delay_after_liftoff_s",
        exhaust_delay_after_liftoff_s.len(),
    )?;
    if controller.is_none() {
        per_run("control", controls.len())?;
        let fixed = timing != Timing::Closed;
        if fixed
            && controls
                .iter()
                .any(|c| c.is_empty() || !c.iter().all(|v| v.is_finite()))
        {
            return Err(to_pyerr(
                py,
                HopperError::InvalidParameter {
                    name: "control".into(),
                    reason: "every run needs at least one control, all finite".into(),
                },
            ));
        }
    }
    let pick = |len: usize, i: usize| i.min(len.saturating_sub(1));
    let mut jobs = Vec::with_capacity(n);
    for (i, params) in params_list.iter().enumerate() {
        let options = RunOptions {
            timing,
            control_variable,
            rtol,
            atol,
            method,
            initial_foot_height_m: initial_foot_height_m[pick(initial_foot_height_m.len(), i)],
            exhaust_delay_after_liftoff_s: exhaust_delay_after_liftoff_s
                [pick(exhaust_delay_after_liftoff_s.len(), i)],
            hop_timeout_s,
            ..RunOptions::default()
        };
        params.inner.validate().map_err(|e| to_pyerr(py, e))?;
        options.validate(&params.inner).map_err(|e| to_pyerr(py, e))?;
        let control = match controller {
            Some(spec) => {
                ControlSpec::Closed(control::built_in(py, spec, &params.inner, options.variable())?)
            }
            None => ControlSpec::Fixed(controls.get(pick(controls.len(), i)).cloned().unwrap_or_default()),
        };
        jobs.push(Job {
            params: params.inner.clone(),
            options,
            hops,
            control,
        });
    }
    let cancel = AtomicBool::new(false);
    let results = detached_with_ctrl_c(py, &cancel, || run_batch_on(&jobs, threads, Some(&cancel)));
    let results = results.map_err(|e| to_pyerr(py, e))?;
    let out = PyList::empty(py);
    for result in results {
        let d = PyDict::new(py);
        match result {
            Ok(run) => {
                d.set_item("hops", hop_columns(py, &run.hops)?)?;
                d.set_item("status", run.status.as_str())?;
                d.set_item("error", py.None())?;
            }
            Err(err) => {
                d.set_item("hops", hop_columns(py, &[])?)?;
                let status = if matches!(err, HopperError::Interrupted { .. }) {
                    "interrupted"
                } else {
                    "failed"
                };
                d.set_item("status", status)?;
                d.set_item("error", err.to_string())?;
            }
        }
        out.append(d)?;
    }
    if cancel.load(Ordering::Relaxed) {
        // Re-raise the KeyboardInterrupt after the finished runs are collected.
        let err = crate::errors::interrupted(py, "batch interrupted", out.clone().into_any())?;
        return Err(err);
    }
    Ok(out)
}
