//! `Simulator`: a robot stepped hop by hop or up to a time, for control loops, environments and
//! real-time devices.

use std::sync::atomic::{AtomicBool, Ordering};

use hopper_core::model::{FOOT_Y, STATE_LEN};
use hopper_core::sim::{ControlVariable, RunOptions, Simulation, Stop, Timing};
use hopper_core::HopperError;
use numpy::IntoPyArray;
use pyo3::prelude::*;
use pyo3::types::PyDict;

use crate::batch::check_threads;
use crate::control::{hop_dict, is_bool, number};
use crate::errors::{parameter_error, to_pyerr, to_pyerr_noted, usage_error};
use crate::interrupt::detached_with_ctrl_c;
use crate::params::PyParams;
use crate::run::{check_finite, parse_method, sensor_model};

/// The longest stretch of simulated time (s) `advance_to` integrates on the calling thread.
const INLINE_SPAN_S: f64 = 0.05;

/// A simulated robot that the caller steps: `begin_hop(control)` at an apex, then
/// `advance_to(t_s)` (real-time loops) or `finish_hop()` (hop-level loops). `hop(control)` does
/// both. A solver failure raises a `SolverError` and ends the robot: every later stepping call
/// raises it again (`failed` says so; make a new one). A robot that stops hopping reports
/// "stalled".
#[pyclass(name = "Simulator", module = "hopper._core")]
pub struct PySimulator {
    sim: Simulation,
    in_hop: bool,
    /// Closed timing: the hop cycle commands nothing, so a hop's control may be None.
    closed: bool,
    /// The solver failure that ended this robot: every later call raises it again.
    failure: Option<HopperError>,
}

impl PySimulator {
    /// `advance_to`'s work: to `t_s` or the end of the hop (past command stops when
    /// `skip_commands`, all in one detached call so that Ctrl-C is seen however often the
    /// robot stops), with the hop's bookkeeping.
    fn advance_stop(&mut self, py: Python<'_>, t_s: f64, skip_commands: bool) -> PyResult<Stop> {
        self.check_usable(py)?;
        if !self.in_hop {
            return Err(usage_error(
                py,
                "no hop in progress: begin_hop(control) first".into(),
            ));
        }
        let inline = t_s - self.sim.time_s() <= INLINE_SPAN_S;
        let sim = &mut self.sim;
        let cancel = AtomicBool::new(false);
        let mut run = |cancel: Option<&AtomicBool>| loop {
            match sim.advance(t_s, cancel) {
                Ok(Stop::Command) if skip_commands => continue,
                other => return other,
            }
        };
        // A real-time loop asks for a few milliseconds at a time, microseconds of work: it runs
        // here. A longer stretch (a whole hop) runs on a worker, so that Ctrl-C can stop it.
        let stop = if inline {
            py.detach(|| run(None))
        } else {
            detached_with_ctrl_c(py, &cancel, || run(Some(&cancel)))
        };
        let stop = match stop {
            Ok(stop) => stop,
            Err(error) => {
                self.failure = Some(error.clone());
                return Err(to_pyerr(py, error));
            }
        };
        if matches!(stop, Stop::Interrupted) {
            // The hop stays in progress: advancing again continues it.
            return Err(pyo3::exceptions::PyKeyboardInterrupt::new_err(format!(
                "interrupted at t = {} s; the hop is still in progress",
                self.sim.time_s()
            )));
        }
        if !matches!(stop, Stop::Time | Stop::Command) {
            self.in_hop = false;
        }
        Ok(stop)
    }
}

/// A count argument in [1, `max`] (an integer, not a bool), else a `ParameterError` naming it.
fn count(name: &str, value: &Bound<'_, PyAny>, max: u64) -> PyResult<u64> {
    let n = (!is_bool(value)?).then(|| value.extract::<u64>().ok()).flatten();
    match n {
        Some(n) if (1..=max).contains(&n) => Ok(n),
        _ => {
            let range = if max == u64::MAX {
                ">= 1 (64 bits)".to_string()
            } else {
                format!("in [1, {max}]")
            };
            let reason = format!("must be an integer {range}, got {}", value.repr()?);
            Err(parameter_error(value.py(), name, reason))
        }
    }
}

// The constructor's numbers, each checked as `simulate` checks it (a real number or a count, not
// a bool), with the error naming the argument; the ranges are the core's to check.
fn rtol_arg(v: &Bound<'_, PyAny>) -> PyResult<f64> {
    number("rtol", v)
}
fn height_arg(v: &Bound<'_, PyAny>) -> PyResult<f64> {
    number("initial_foot_height_m", v)
}
fn stroke_arg(v: &Bound<'_, PyAny>) -> PyResult<Option<f64>> {
    (!v.is_none()).then(|| number("initial_stroke_m", v)).transpose()
}
fn delay_arg(v: &Bound<'_, PyAny>) -> PyResult<f64> {
    number("exhaust_delay_after_liftoff_s", v)
}
fn timeout_arg(v: &Bound<'_, PyAny>) -> PyResult<f64> {
    number("hop_timeout_s", v)
}
fn steps_arg(v: &Bound<'_, PyAny>) -> PyResult<u64> {
    count("max_steps_per_hop", v, u64::MAX)
}
fn events_arg(v: &Bound<'_, PyAny>) -> PyResult<u32> {
    count("max_events_per_instant", v, u32::MAX.into()).map(|n| n as u32)
}
fn stop_on_command_arg(v: &Bound<'_, PyAny>) -> PyResult<bool> {
    if is_bool(v)? {
        return v.extract();
    }
    let reason = format!("must be True or False, got {}", v.repr()?);
    Err(parameter_error(v.py(), "stop_on_command", reason))
}

/// Absolute tolerances: one number for every state component or five, one each (as
/// `hopper.simulate` takes them), else a `ParameterError` naming `name`.
fn tolerances(name: &str, value: &Bound<'_, PyAny>) -> PyResult<[f64; STATE_LEN]> {
    if let Ok(one) = number(name, value) {
        return Ok([one; STATE_LEN]);
    }
    let items: Option<Vec<Bound<'_, PyAny>>> = value.extract().ok();
    match items {
        Some(items) if items.len() == 1 => Ok([number(name, &items[0])?; STATE_LEN]),
        Some(items) if items.len() == STATE_LEN => {
            let mut out = [0.0; STATE_LEN];
            for (slot, item) in out.iter_mut().zip(&items) {
                *slot = number(name, item)?;
            }
            Ok(out)
        }
        _ => {
            let reason = format!(
                "must be one number or {STATE_LEN} (one per state component), got {}",
                value.repr()?
            );
            Err(parameter_error(value.py(), name, reason))
        }
    }
}

fn stop_tuple<'py>(py: Python<'py>, stop: Stop) -> PyResult<(&'static str, Option<Bound<'py, PyDict>>)> {
    Ok(match stop {
        Stop::Hop(record) => ("hop", Some(hop_dict(py, &record)?)),
        Stop::Time => ("time", None),
        Stop::Stalled => ("stalled", None),
        Stop::Interrupted => ("interrupted", None),
        Stop::Command => ("command", None),
    })
}

#[pymethods]
impl PySimulator {
    #[new]
    #[pyo3(signature = (
        params, *, timing = "stroke", control_variable = None, rtol = 1e-6, atol = None, method = "auto",
        initial_foot_height_m = 0.0, initial_stroke_m = None, exhaust_delay_after_liftoff_s = 0.0,
        hop_timeout_s = 5.0, max_steps_per_hop = 200_000, max_events_per_instant = 64, sensors = None,
        seed = None, stop_on_command = false
    ))]
    #[allow(clippy::too_many_arguments)]
    fn new(
        py: Python<'_>,
        params: &PyParams,
        timing: &str,
        control_variable: Option<&str>,
        #[pyo3(from_py_with = rtol_arg)] rtol: f64,
        atol: Option<&Bound<'_, PyAny>>,
        method: &str,
        #[pyo3(from_py_with = height_arg)] initial_foot_height_m: f64,
        #[pyo3(from_py_with = stroke_arg)] initial_stroke_m: Option<f64>,
        #[pyo3(from_py_with = delay_arg)] exhaust_delay_after_liftoff_s: f64,
        #[pyo3(from_py_with = timeout_arg)] hop_timeout_s: f64,
        #[pyo3(from_py_with = steps_arg)] max_steps_per_hop: u64,
        #[pyo3(from_py_with = events_arg)] max_events_per_instant: u32,
        sensors: Option<&Bound<'_, PyAny>>,
        seed: Option<&Bound<'_, PyAny>>,
        #[pyo3(from_py_with = stop_on_command_arg)] stop_on_command: bool,
    ) -> PyResult<Self> {
        let invalid = |name: &str, reason: String| parameter_error(py, name, reason);
        // A `hopper.control.Sensors` (as `simulate` takes it) or its `as_tuple()`.
        let sensors: Option<(f64, f64, f64, f64)> = match sensors {
            Some(s) => {
                let tuple = if s.hasattr("as_tuple")? {
                    s.call_method0("as_tuple")?
                } else {
                    s.clone()
                };
                Some(tuple.extract().map_err(|_| {
                    invalid(
                        "sensors",
                        format!("must be a hopper.control.Sensors or None, got {s}"),
                    )
                })?)
            }
            None => None,
        };
        // Any 64-bit seed, signed or not, as `simulate` takes it (a negative one wraps; None is
        // 0); an integer, not a bool.
        let seed: i128 = match seed {
            None => 0,
            Some(s) => match s.extract::<i128>() {
                Ok(v) if !is_bool(s)? => v,
                _ => {
                    return Err(invalid(
                        "seed",
                        format!("must be an integer or None, got {}", s.repr()?),
                    ))
                }
            },
        };
        if !(-(1i128 << 63)..1i128 << 64).contains(&seed) {
            return Err(invalid(
                "seed",
                format!("must lie in [-2^63, 2^64 - 1], got {seed}"),
            ));
        }
        let seed = seed.rem_euclid(1i128 << 64) as u64;
        let timing = Timing::parse(timing).map_err(|e| to_pyerr(py, e))?;
        let control_variable = control_variable
            .map(ControlVariable::parse)
            .transpose()
            .map_err(|e| to_pyerr(py, e))?;
        let options = RunOptions {
            timing,
            control_variable,
            rtol,
            atol: atol.map(|a| tolerances("atol", a)).transpose()?,
            method: parse_method(py, method)?,
            initial_foot_height_m,
            initial_stroke_m,
            exhaust_delay_after_liftoff_s,
            hop_timeout_s,
            max_steps_per_hop,
            max_events_per_instant,
            sensors: sensor_model(sensors, seed),
            ..RunOptions::default()
        };
        let mut sim = Simulation::new(&params.inner, options).map_err(|e| to_pyerr(py, e))?;
        sim.set_stop_on_command(stop_on_command);
        Ok(PySimulator {
            sim,
            in_hop: false,
            closed: timing == Timing::Closed,
            failure: None,
        })
    }

    /// Starts the next hop with `control` (clamped to the actuator limits; the applied value is
    /// returned). Call at an apex: after construction or after a hop ended. With
    /// `timing="closed"` the control is ignored and may be None (as in `simulate`).
    fn begin_hop(&mut self, py: Python<'_>, control: &Bound<'_, PyAny>) -> PyResult<f64> {
        let control = if self.closed && control.is_none() {
            f64::NAN
        } else {
            number("control", control)?
        };
        self.check_usable(py)?;
        self.check_at_apex(py)?;
        let applied = self.sim.begin_hop(control).map_err(|e| to_pyerr(py, e))?;
        self.in_hop = true;
        Ok(applied)
    }

    /// Replaces the control of the hop in progress (clamped; the applied value is returned), as
    /// a device applies a command that arrives during the descent. Returns None once the hop has
    /// touched down (or began on the ground): its control may be in use; keep the command for
    /// the next `begin_hop`.
    fn set_control(&mut self, py: Python<'_>, control: &Bound<'_, PyAny>) -> PyResult<Option<f64>> {
        let control = number("control", control)?;
        self.check_usable(py)?;
        if !self.in_hop {
            return Err(usage_error(
                py,
                "no hop in progress: begin_hop(control) first".into(),
            ));
        }
        self.sim.set_control(control).map_err(|e| to_pyerr(py, e))
    }

    /// Integrates until `t_s` or the end of the hop in progress, whichever comes first; returns
    /// `("time", None)`, `("hop", record)` (begin the next hop before advancing again) or
    /// `("stalled", None)`; with `stop_on_command=True` also `("command", None)` right after each
    /// valve command of the hop cycle, at its time (advance again to go on). A `t_s` at or before
    /// `time_s` returns `("time", None)` and leaves the robot where it is; `inf` runs to the
    /// hop's end.
    fn advance_to<'py>(
        &mut self,
        py: Python<'py>,
        t_s: &Bound<'py, PyAny>,
    ) -> PyResult<(&'static str, Option<Bound<'py, PyDict>>)> {
        let t_s = number("t_s", t_s)?;
        if t_s.is_nan() || t_s == f64::NEG_INFINITY {
            return Err(parameter_error(
                py,
                "t_s",
                format!("must be a time (s) or inf, got {t_s}"),
            ));
        }
        let stop = self.advance_stop(py, t_s, false)?;
        stop_tuple(py, stop)
    }

    /// Integrates to the end of the hop in progress; returns its record, or None if the robot
    /// stalled.
    fn finish_hop<'py>(&mut self, py: Python<'py>) -> PyResult<Option<Bound<'py, PyDict>>> {
        let stop = self.advance_stop(py, f64::INFINITY, true)?;
        Ok(stop_tuple(py, stop)?.1)
    }

    /// `begin_hop(control)` then `finish_hop()`.
    fn hop<'py>(
        &mut self,
        py: Python<'py>,
        control: &Bound<'py, PyAny>,
    ) -> PyResult<Option<Bound<'py, PyDict>>> {
        self.begin_hop(py, control)?;
        self.finish_hop(py)
    }

    /// Simulated time (s).
    #[getter]
    fn time_s(&self) -> f64 {
        self.sim.time_s()
    }

    /// State [foot height m, foot velocity m/s, body height m, body velocity m/s, pressure Pa].
    #[getter]
    fn state<'py>(&self, py: Python<'py>) -> Bound<'py, numpy::PyArray1<f64>> {
        let y: [f64; STATE_LEN] = self.sim.state().into();
        y.to_vec().into_pyarray(py)
    }

    /// Stroke (m).
    #[getter]
    fn stroke_m(&self) -> f64 {
        self.sim.model().stroke(&self.sim.state())
    }

    /// Foot height (m).
    #[getter]
    fn foot_height_m(&self) -> f64 {
        self.sim.state()[FOOT_Y]
    }

    /// Valve state: 0 closed, 1 supply, 2 exhaust.
    #[getter]
    fn valve(&self) -> u8 {
        self.sim.modes().valve.code()
    }

    /// The commanded valve state (the controller's output; the valve follows after its delay).
    #[getter]
    fn commanded_valve(&self) -> u8 {
        self.sim.commanded_valve().code()
    }

    /// Whether the foot touches the ground.
    #[getter]
    fn ground_contact(&self) -> bool {
        self.sim.modes().ground
    }

    /// Whether a solver failure ended this robot (every stepping call raises it again).
    #[getter]
    fn failed(&self) -> bool {
        self.failure.is_some()
    }

    /// Whether a hop is in progress (`begin_hop` called, its apex not reached yet).
    #[getter]
    fn in_hop(&self) -> bool {
        self.in_hop
    }

    /// Sets the physical valve now, without delay, dropping pending commands and PWM: 0 closed,
    /// 1 supply, 2 exhaust. With `timing="closed"` the hop cycle commands nothing, so the valve
    /// stays as set (a robot vented on a fault: 2).
    fn set_valve_now(&mut self, py: Python<'_>, valve: &Bound<'_, PyAny>) -> PyResult<()> {
        let code = match valve.extract::<i64>() {
            Ok(v) if !is_bool(valve)? => v,
            _ => {
                let reason = format!("must be 0 closed, 1 supply or 2 exhaust, got {}", valve.repr()?);
                let error = HopperError::InvalidParameter {
                    name: "valve".to_string(),
                    reason,
                };
                return Err(to_pyerr(py, error));
            }
        };
        let state = crate::replay::valve_from_code(code).map_err(|e| to_pyerr(py, e))?;
        self.check_usable(py)?;
        self.sim.set_valve_now(state).map_err(|e| to_pyerr(py, e))
    }
}

impl PySimulator {
    /// After a solver failure the robot's state is the one it failed in: nothing can go on from
    /// it, so every stepping call raises the failure again (the same class, time and state).
    fn check_usable(&self, py: Python<'_>) -> PyResult<()> {
        match &self.failure {
            Some(error) => Err(to_pyerr_noted(
                py,
                error.clone(),
                "this Simulator failed earlier and cannot go on (make a new one): ",
            )),
            None => Ok(()),
        }
    }

    /// A hop starts at an apex: beginning one while another is in progress would rewrite the
    /// record of a hop that another control has been driving.
    fn check_at_apex(&self, py: Python<'_>) -> PyResult<()> {
        if self.in_hop {
            let message = format!(
                "a hop is in progress at t = {} s: advance_to() or finish_hop() to its apex before begin_hop()",
                self.sim.time_s()
            );
            return Err(usage_error(py, message));
        }
        Ok(())
    }
}

/// Runs one hop of every simulator, in parallel on `threads` threads (0: one per core), the
/// interpreter detached; returns each hop's record (None where that robot stalled). For
/// vectorised environments: many robots advance in one call.
#[pyfunction]
#[pyo3(signature = (simulators, controls, threads = 0))]
pub fn hop_many<'py>(
    py: Python<'py>,
    simulators: Vec<Bound<'py, PySimulator>>,
    controls: Vec<Bound<'py, PyAny>>,
    threads: i64,
) -> PyResult<Vec<Option<Bound<'py, PyDict>>>> {
    use rayon::prelude::*;
    let invalid = |name: &str, reason: String| parameter_error(py, name, reason);
    if controls.len() != simulators.len() {
        let reason = format!("{} controls for {} simulators", controls.len(), simulators.len());
        return Err(invalid("controls", reason));
    }
    // Everything is checked before any robot moves, so a bad input leaves all of them as they were.
    let controls = controls
        .iter()
        .map(|c| number("controls", c))
        .collect::<PyResult<Vec<f64>>>()?;
    check_finite(py, "controls", &controls)?;
    let threads =
        usize::try_from(threads).map_err(|_| invalid("threads", format!("must be >= 0, got {threads}")))?;
    check_threads(py, threads)?;
    let mut seen = std::collections::HashSet::new();
    if let Some(twice) = simulators.iter().position(|s| !seen.insert(s.as_ptr())) {
        let reason = format!("simulator {twice} is in the list twice: each robot hops once per call");
        return Err(invalid("simulators", reason));
    }
    let simulators = simulators
        .iter()
        .map(|s| s.try_borrow_mut().map_err(PyErr::from))
        .collect::<PyResult<Vec<PyRefMut<'py, PySimulator>>>>()?;
    for simulator in &simulators {
        simulator.check_usable(py)?;
        simulator.check_at_apex(py)?;
    }
    let mut simulators = simulators;
    // Each robot's state is moved out for the parallel section and written back after it; a
    // Ctrl-C or a failure leaves every robot as it was before the call.
    let mut states: Vec<Simulation> = simulators.iter().map(|s| s.sim.clone()).collect();
    let pool = hopper_core::sweep::pool(threads).map_err(|e| to_pyerr(py, e))?;
    let cancel = AtomicBool::new(false);
    let stops: Vec<hopper_core::Result<Stop>> = detached_with_ctrl_c(py, &cancel, || {
        let one_hop = |(sim, &control): (&mut Simulation, &f64)| {
            sim.begin_hop(control)?;
            loop {
                match sim.advance(f64::INFINITY, Some(&cancel))? {
                    Stop::Command => continue,
                    stop => return Ok(stop),
                }
            }
        };
        if states.len() == 1 {
            // One robot: waking a pool thread would cost more than the hop.
            states.iter_mut().zip(controls.iter()).map(one_hop).collect()
        } else {
            pool.install(|| {
                states
                    .par_iter_mut()
                    .zip(controls.par_iter())
                    .map(one_hop)
                    .collect()
            })
        }
    });
    if cancel.load(Ordering::Relaxed) {
        return Err(pyo3::exceptions::PyKeyboardInterrupt::new_err(
            "hop_many interrupted: no robot was moved",
        ));
    }
    let stops = stops
        .into_iter()
        .collect::<hopper_core::Result<Vec<Stop>>>()
        .map_err(|e| to_pyerr(py, e))?;
    let mut out = Vec::with_capacity(stops.len());
    for ((handle, state), stop) in simulators.iter_mut().zip(states).zip(stops) {
        handle.sim = state;
        handle.in_hop = false;
        match stop {
            Stop::Hop(record) => out.push(Some(hop_dict(py, &record)?)),
            _ => out.push(None),
        }
    }
    Ok(out)
}
