//! The hybrid hop cycle: integrates between events, applies mode changes and valve logic, records hops.

mod bounds;
mod manual;
mod options;
mod record;
mod sensors;
mod valve;

pub use manual::Probe;
pub use options::{ControlVariable, Controller, FixedControls, RunOptions, Timing, ATOL_SCALE};
pub use record::{HopRecord, RunResult, RunStatus, Stats, Trajectory};
pub use sensors::{SensorModel, Sensors, MAX_IR_RATE_HZ};
pub use valve::{Command, ValveDriver};

use std::sync::atomic::{AtomicBool, Ordering};

use crate::error::{HopperError, Result, Shown};
use crate::model::{
    Friction, Jacobian, Model, Modes, State, Valve, BODY_Y, FOOT_Y, PHYSICAL_GUARDS, PRESSURE,
};
use crate::params::Params;
use crate::solver::{locate_first, refine_root, Dense, Integrator, StepOutcome, System, Tolerance};

/// Guards: the physical ones, then the stroke trigger and the apex.
const GUARDS: usize = PHYSICAL_GUARDS + 2;
const STROKE_TRIGGER: usize = PHYSICAL_GUARDS;
const APEX: usize = PHYSICAL_GUARDS + 1;
/// Points per step at which the dense output is checked for guard crossings.
const SAMPLES: usize = 4;
/// Width (s) to which event times are located.
const EVENT_TIME_TOL_S: f64 = 1e-12;
/// Discrete-update iterations allowed at one event before the modes are declared inconsistent.
const MAX_UPDATE_ITERATIONS: u32 = 16;

struct InModes<'a> {
    model: &'a Model,
    modes: Modes,
}

impl System for InModes<'_> {
    #[inline(always)]
    fn rhs(&self, y: &State) -> State {
        self.model.rhs(&self.modes, y)
    }
    fn jacobian(&self, y: &State) -> Jacobian {
        self.model.jacobian(&self.modes, y)
    }
}

/// Bookkeeping of the hop in progress.
#[derive(Debug, Clone)]
struct HopState {
    record: HopRecord,
    touched_down: bool,
    supply_commanded: bool,
    exhaust_commanded: bool,
    apex_armed: bool,
    /// The stroke has been decreasing since touchdown (the compression is under way).
    compressing: bool,
    /// Stroke (m) at which the supply is commanded under stroke timing.
    trigger_stroke_m: f64,
    /// PWM duty cycle of the supply.
    duty: f64,
    exhaust_due_s: f64,
}

impl HopState {
    fn new(record: HopRecord, touched_down: bool) -> Self {
        HopState {
            record,
            touched_down,
            supply_commanded: false,
            exhaust_commanded: false,
            apex_armed: false,
            compressing: false,
            trigger_stroke_m: f64::NAN,
            duty: 1.0,
            exhaust_due_s: f64::INFINITY,
        }
    }
}

/// Why [`Simulation::advance`] returned.
#[derive(Debug, Clone, PartialEq)]
pub enum Stop {
    /// A hop ended at its apex.
    Hop(HopRecord),
    /// The requested time was reached.
    Time,
    /// The hop in progress did not reach its apex within the hop timeout.
    Stalled,
    /// The cancel flag was raised.
    Interrupted,
    /// The commanded valve has just changed: a command of the hop cycle (supply or exhaust;
    /// the valve acts `valve_delay_s` later) or an edge of its PWM. Only with
    /// [`Simulation::set_stop_on_command`]: a device's log samples there, so that each change
    /// shows at its own time.
    Command,
}

#[cfg(target_arch = "x86_64")]
fn has_avx2_fma() -> bool {
    std::arch::is_x86_feature_detected!("avx2") && std::arch::is_x86_feature_detected!("fma")
}

/// Which build of the stepping loop this CPU runs, `"avx2+fma"` or `"portable"`: for timing
/// reports (both give the same numbers bit for bit; the first is about 8 % faster).
pub fn stepping_loop() -> &'static str {
    #[cfg(target_arch = "x86_64")]
    if has_avx2_fma() {
        return "avx2+fma";
    }
    "portable"
}

/// A robot being simulated: its continuous state, modes, valve and the hop in progress.
/// Use [`Simulation::run`] for a whole run, or [`Simulation::begin_hop`] and
/// [`Simulation::advance`] to step it yourself (real-time loops).
#[derive(Debug, Clone)]
pub struct Simulation {
    model: Model,
    options: RunOptions,
    solver: Integrator,
    t: f64,
    y: State,
    f0: State,
    modes: Modes,
    valve: ValveDriver,
    h: f64,
    h_max: f64,
    hop: HopState,
    hops_done: usize,
    last_event_t: f64,
    events_at_instant: u32,
    events: u64,
    steps: u64,
    rejected: u64,
    /// Right-hand sides evaluated outside the stepper (step ends, after discrete updates).
    extra_rhs: u64,
    trajectory: Option<Trajectory>,
    sensors: Option<Sensors>,
    /// Output times requested with [`Simulation::set_probe_times`] and the outputs taken so far.
    probe: Option<manual::Probe>,
    /// Whether [`Simulation::advance`] returns [`Stop::Command`] at each change of the
    /// commanded valve.
    stop_on_command: bool,
    /// The commanded valve changed and it was not yet reported (only with `stop_on_command`).
    command_issued: bool,
    /// The next PWM edge of the commanded valve (infinite unless `stop_on_command`).
    next_pin_edge_s: f64,
}

impl Simulation {
    /// Validates the parameters and options and places the robot at its initial apex.
    pub fn new(params: &Params, options: RunOptions) -> Result<Self> {
        params.validate()?;
        options.validate(params)?;
        let model = Model::new(params);
        let initial_valve = match options.timing {
            Timing::Closed => Valve::Closed,
            _ => Valve::Exhaust,
        };
        let mut y = match options.initial_stroke_m {
            None if options.initial_foot_height_m == 0.0 => model.state_standing(),
            stroke => model.state_at_rest(options.initial_foot_height_m, stroke.unwrap_or(params.stroke_m)),
        };
        let volume_m3 = model.volume(&y);
        if volume_m3 <= 0.0 {
            // Standing, the body's weight pushes the stroke below zero into the bottom stop.
            return Err(HopperError::invalid(
                "dead_volume_m3",
                format!(
                    "standing, the body's weight (body_mass_kg x gravity_m_s2 = {} N) presses the \
                     stroke {} m into the bottom stop (stop_stiffness_n_m), which with \
                     piston_area_m2 leaves no chamber beyond dead_volume_m3 = {} m^3; raise \
                     dead_volume_m3 or stop_stiffness_n_m, or start above the ground \
                     (initial_foot_height_m > 0)",
                    Shown(params.body_mass_kg * params.gravity_m_s2),
                    Shown(-model.stroke(&y)),
                    Shown(params.dead_volume_m3),
                ),
            ));
        }
        let modes = model.consistent_modes(&mut y, initial_valve);
        let valve = ValveDriver::new(
            initial_valve,
            params.valve_delay_s,
            params.pwm_frequency_hz,
            model.pwm_off_valve(),
        );
        // Sample spacing inside a step stays below half of the shortest contact half-period,
        // so no contact can open and close between two samples.
        let reduced_mass =
            params.leg_mass_kg * params.body_mass_kg / (params.leg_mass_kg + params.body_mass_kg);
        let half_periods = [
            std::f64::consts::PI * (params.leg_mass_kg / params.ground_stiffness_n_m).sqrt(),
            std::f64::consts::PI * (reduced_mass / params.stop_stiffness_n_m).sqrt(),
        ];
        let h_max = options
            .max_step_s
            .min(0.5 * SAMPLES as f64 * half_periods[0].min(half_periods[1]));
        let tolerance = Tolerance {
            rtol: options.rtol,
            atol: options.atol(),
        };
        let trajectory = options.record.then(Trajectory::default);
        if let Some(model) = &options.sensors {
            model.validate()?;
        }
        let sensors = options.sensors.map(|m| Sensors::new(m, y[BODY_Y]));
        let f0 = model.rhs(&modes, &y);
        let mut sim = Simulation {
            solver: Integrator::new(tolerance, options.method),
            t: 0.0,
            y,
            f0,
            modes,
            valve,
            h: 1e-4_f64.min(h_max),
            h_max,
            hop: HopState::new(HopRecord::new(0, 0.0, f64::NAN), false),
            hops_done: 0,
            last_event_t: f64::NEG_INFINITY,
            events_at_instant: 0,
            events: 0,
            steps: 0,
            rejected: 0,
            extra_rhs: 1,
            trajectory,
            sensors,
            probe: None,
            stop_on_command: false,
            command_issued: false,
            next_pin_edge_s: f64::INFINITY,
            options,
            model,
        };
        sim.record_point();
        Ok(sim)
    }

    /// The model being integrated.
    pub fn model(&self) -> &Model {
        &self.model
    }

    /// Current time (s).
    pub fn time_s(&self) -> f64 {
        self.t
    }

    /// Current continuous state.
    pub fn state(&self) -> State {
        self.y
    }

    /// Current modes (contacts, friction, valve).
    pub fn modes(&self) -> Modes {
        self.modes
    }

    /// The valve state the controller commands now (its output pin, PWM included); the valve
    /// in [`Simulation::modes`] follows it after the actuation delay. What a device logs.
    pub fn commanded_valve(&self) -> Valve {
        self.valve.commanded_at(self.t)
    }

    /// Starts the next hop with a control (clamped to the actuator limits); call at an apex.
    pub fn begin_hop(&mut self, control: f64) -> Result<f64> {
        let control = self.options.clamp_control(&self.model.params, control)?;
        self.hop = HopState::new(HopRecord::new(self.hops_done, self.t, control), self.modes.ground);
        self.use_control(control);
        let valve_before = self.modes.valve;
        if self.hop.touched_down {
            self.hop.record.touchdown_time_s = self.t;
            self.on_touchdown_command();
        }
        self.update_extremes(&self.y.clone());
        self.discrete_update()?;
        if self.modes.valve != valve_before {
            self.record_point();
        }
        Ok(control)
    }

    /// Makes `control` (clamped) the hop's: its trigger stroke and duty cycle.
    fn use_control(&mut self, control: f64) {
        let p = &self.model.params;
        self.hop.record.control = control;
        (self.hop.trigger_stroke_m, self.hop.duty) = match self.options.variable() {
            ControlVariable::Stroke => (control, p.duty_cycle),
            ControlVariable::Duty => (p.pressurise_stroke_m, control),
        };
    }

    /// Runs `hops` hops, asking `controller` for each hop's control at each apex. Ends early,
    /// without error, when the robot stalls, the time limit passes, or `cancel` is raised, with
    /// the hops finished kept. An error (a bad control, a solver failure) returns only the
    /// error: run a few hops per call to keep what came before it. A second call goes on from
    /// where the first ended: the records' indices and the statistics go on counting, the
    /// controller is asked again from index 0 with no last hop, and a recorded trajectory
    /// holds the second call's points, from the apex it starts at.
    pub fn run(
        &mut self,
        hops: usize,
        controller: &mut dyn Controller,
        cancel: Option<&AtomicBool>,
    ) -> Result<RunResult> {
        if self.options.record && self.trajectory.is_none() {
            // A second run records its own trajectory, from the apex it starts at.
            self.trajectory = Some(Trajectory::default());
            self.record_point();
        }
        // Grown as hops finish: a run asked for 10^12 hops that stalls after 3 holds 3.
        let mut records = Vec::with_capacity(hops.min(1024));
        let mut status = RunStatus::Completed;
        while records.len() < hops {
            let last = records.last();
            let control = controller.control(records.len(), last);
            self.begin_hop(control)?;
            self.hop.record.setpoint_m = controller.setpoint(records.len(), self.t);
            let mut stop = self.advance(self.options.max_time_s, cancel)?;
            while stop == Stop::Command {
                stop = self.advance(self.options.max_time_s, cancel)?;
            }
            match stop {
                Stop::Hop(record) => records.push(record),
                Stop::Command => unreachable!("the loop above advances past commands"),
                Stop::Time => {
                    status = RunStatus::TimeLimit;
                    break;
                }
                Stop::Stalled => {
                    status = RunStatus::Stalled;
                    break;
                }
                Stop::Interrupted => {
                    status = RunStatus::Interrupted;
                    break;
                }
            }
        }
        Ok(RunResult {
            hops: records,
            trajectory: self.trajectory.take(),
            status,
            final_time_s: self.t,
            final_state: self.y.into(),
            stats: self.stats(),
        })
    }

    /// Work done so far.
    pub fn stats(&self) -> Stats {
        Stats {
            steps: self.steps,
            rejected_steps: self.rejected,
            rhs_evaluations: self.solver.rhs_evaluations() + self.extra_rhs,
            jacobian_evaluations: self.solver.jacobian_evaluations(),
            events: self.events,
        }
    }

    #[inline(always)]
    fn all_guards(model: &Model, modes: &Modes, hop: &HopState, timing: Timing, y: &State) -> [f64; GUARDS] {
        let physical = model.guards(modes, y);
        let mut g = [-1.0; GUARDS];
        g[..PHYSICAL_GUARDS].copy_from_slice(&physical);
        if timing == Timing::Stroke && hop.touched_down && !hop.supply_commanded {
            // The commanded stroke is reached, or the compression ends above it.
            let bottom = if hop.compressing {
                model.stroke_rate(y)
            } else {
                -1.0
            };
            g[STROKE_TRIGGER] = (hop.trigger_stroke_m - model.stroke(y)).max(bottom);
        }
        if hop.apex_armed {
            g[APEX] = -model.com_velocity(y);
        }
        g
    }

    /// Integrates until `t_limit_s`, the end of the hop in progress, a stall, or `cancel`.
    /// Runs the build of the loop [`stepping_loop`] names.
    pub fn advance(&mut self, t_limit_s: f64, cancel: Option<&AtomicBool>) -> Result<Stop> {
        #[cfg(target_arch = "x86_64")]
        if has_avx2_fma() {
            // SAFETY: the CPU has the features `advance_avx2` is compiled for.
            return unsafe { self.advance_avx2(t_limit_s, cancel) };
        }
        self.advance_portable(t_limit_s, cancel)
    }

    /// [`Simulation::advance`] compiled for AVX2 and FMA (three-operand and wider vector
    /// instructions: about 8 % faster). The numbers are bit for bit those of the portable
    /// build: Rust never contracts `a * b + c` into a fused multiply-add on its own.
    ///
    /// # Safety
    /// The CPU must support AVX, AVX2 and FMA.
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx,avx2,fma")]
    unsafe fn advance_avx2(&mut self, t_limit_s: f64, cancel: Option<&AtomicBool>) -> Result<Stop> {
        self.advance_portable(t_limit_s, cancel)
    }

    #[inline(always)]
    fn advance_portable(&mut self, t_limit_s: f64, cancel: Option<&AtomicBool>) -> Result<Stop> {
        let mut since_check = 0u32;
        // A command issued before this call (by `begin_hop`) is the caller's own.
        self.command_issued = false;
        loop {
            if self.command_issued {
                // Reported at the command's instant, before the next step: the integration
                // goes on from the same state and step size, so stopping changes no number.
                // A caller that stops often (a PWM's edges) may never reach the step count
                // between cancel checks: check here too.
                self.command_issued = false;
                if cancel.is_some_and(|c| c.load(Ordering::Relaxed)) {
                    return Ok(Stop::Interrupted);
                }
                return Ok(Stop::Command);
            }
            since_check += 1;
            if since_check >= 64 {
                since_check = 0;
                if cancel.is_some_and(|c| c.load(Ordering::Relaxed)) {
                    return Ok(Stop::Interrupted);
                }
            }
            let deadline = self.hop.record.start_time_s + self.options.hop_timeout_s;
            let t_event = self
                .valve
                .next_event_s()
                .min(self.hop.exhaust_due_s)
                .min(self.next_pin_edge_s);
            let t_stop = t_event.min(deadline).min(t_limit_s);
            if self.t >= t_stop {
                if self.t >= t_event {
                    if let Some(record) = self.time_events()? {
                        return Ok(Stop::Hop(record));
                    }
                    continue;
                }
                return Ok(if self.t >= deadline {
                    Stop::Stalled
                } else {
                    Stop::Time
                });
            }
            if self.hop.record.steps >= self.options.max_steps_per_hop {
                return Err(HopperError::TooManySteps {
                    t: self.t,
                    steps: self.hop.record.steps,
                    state: self.y.into(),
                });
            }
            let remaining = t_stop - self.t;
            let mut h = self.h.min(self.step_limit());
            let untruncated = h;
            let hits_stop = h >= remaining;
            if hits_stop {
                h = remaining;
            }
            let h_min = 1e-14 * self.t.abs().max(1.0);
            if hits_stop && remaining < h_min {
                // An event located within rounding of the stop time: a step this short cannot
                // be factorised, and the motion over it is below rounding. Move to the stop.
                self.t = t_stop;
                self.probe_now();
                continue;
            }
            if h < h_min && !hits_stop {
                return Err(HopperError::StepSizeTooSmall {
                    t: self.t,
                    h,
                    state: self.y.into(),
                });
            }
            let system = InModes {
                model: &self.model,
                modes: self.modes,
            };
            let attempt = self.solver.step(&system, self.t, &self.y, &self.f0, h);
            match attempt.outcome {
                StepOutcome::Rejected { error } => {
                    self.rejected += 1;
                    self.h = self.solver.next_step_size(h, error, false);
                    if self.h < h_min {
                        let state = self.y.into();
                        return Err(if error.is_finite() {
                            HopperError::StepSizeTooSmall {
                                t: self.t,
                                h: self.h,
                                state,
                            }
                        } else {
                            HopperError::NonFiniteState { t: self.t, state }
                        });
                    }
                }
                StepOutcome::Accepted { mut dense, error } => {
                    if hits_stop {
                        dense.t1 = t_stop;
                    }
                    self.steps += 1;
                    self.hop.record.steps += 1;
                    // A step cut short to land on a stop (an event time, a caller's time limit)
                    // says nothing against the step size it replaced: keep the larger one, so a
                    // limit a few ulp before an event does not leave a step of 1e-17 s.
                    let proposal = self.solver.next_step_size(h, error, true);
                    self.h = if hits_stop {
                        proposal.max(untruncated)
                    } else {
                        proposal
                    };
                    if let Some(stop) = self.accept(&dense, attempt.f1)? {
                        return Ok(stop);
                    }
                }
            }
        }
    }

    /// Largest step allowed now. The contact-period bound (`h_max`) keeps a contact from opening
    /// and closing between two guard samples. Airborne with leg and body stuck together the
    /// stroke is frozen, so the end stops cannot change, and the only contact left is the
    /// touchdown, which a falling foot crosses once: the bound is lifted to `max_step_s`.
    fn step_limit(&self) -> f64 {
        let m = &self.modes;
        if m.friction == Friction::Stick && !m.ground {
            self.options.max_step_s
        } else {
            self.h_max
        }
    }

    /// Locates the extremes of pressure and stroke inside `[0, theta_end]` of a step (a sign
    /// change of their rates between the two ends) by root finding on the dense output's
    /// derivative, and adds them to the hop record. Steps are short against the pressure and
    /// stroke oscillations, so an extremum pair inside one step does not occur.
    #[inline(always)]
    fn locate_extremes(&mut self, dense: &Dense, theta_end: f64) {
        let rate = |theta: f64, component: usize| {
            if component == 0 {
                dense.derivative_component(theta, PRESSURE)
            } else {
                dense.derivative_component(theta, BODY_Y) - dense.derivative_component(theta, FOOT_Y)
            }
        };
        let tol = EVENT_TIME_TOL_S / dense.h;
        for component in 0..2 {
            let (a, b) = (rate(0.0, component), rate(theta_end, component));
            if a == 0.0 || b == 0.0 || (a > 0.0) == (b > 0.0) {
                continue;
            }
            // Orient so the refined function rises through zero.
            let sign = if a < 0.0 { 1.0 } else { -1.0 };
            let root = refine_root(
                |th| sign * rate(th, component),
                0.0,
                sign * a,
                theta_end,
                sign * b,
                tol,
            );
            let y = dense.at_fraction(root);
            self.update_extremes(&y);
        }
    }

    /// Takes the sensor samples due in `(t0, t_end]` of a step from the dense output.
    fn sample_sensors(&mut self, dense: &Dense, t_end: f64) {
        let Some(sensors) = self.sensors.as_mut() else {
            return;
        };
        let tracking = !self.modes.ground && !self.hop.record.liftoff_time_s.is_nan();
        while sensors.next_sample_s() <= t_end {
            let theta = ((sensors.next_sample_s() - dense.t0) / dense.h).clamp(0.0, 1.0);
            let y = dense.at_fraction(theta);
            sensors.sample(y[BODY_Y], self.model.stroke(&y), tracking);
        }
    }

    /// Moves to the end of an accepted step or to the first event inside it.
    #[inline(always)]
    fn accept(&mut self, dense: &Dense, f1: Option<State>) -> Result<Option<Stop>> {
        let (model, modes, hop, timing) = (&self.model, self.modes, &self.hop, self.options.timing);
        let tol = EVENT_TIME_TOL_S / dense.h;
        // Every step is sampled at SAMPLES points, however short: the contact bound covers
        // contacts that close and open, not a brief separation (a foot bouncing off the ground
        // for a millisecond), which fewer samples of a short step miss. The interior sample
        // states are kept for the extremes of the hop record.
        let mut sampled = [None; SAMPLES];
        // Most steps are far from every guard: a bound on the dense output proves it without
        // samples (bounds.rs), and only the others are sampled.
        let safe = bounds::no_guard_fires(model, &modes, hop, timing, dense);
        // Debug builds (every `cargo test`) check each skipped step densely.
        #[cfg(debug_assertions)]
        if safe {
            for k in 0..=64 {
                let theta = f64::from(k) / 64.0;
                let g = Self::all_guards(model, &modes, hop, timing, &dense.at_fraction(theta));
                assert!(
                    g.iter().all(|v| *v <= 0.0),
                    "bound missed a guard {g:?} at {theta} of a step"
                );
            }
        }
        let located = if safe {
            None
        } else {
            locate_first::<GUARDS, _>(
                |theta, out| {
                    let y = dense.at_fraction(theta);
                    let index = theta * SAMPLES as f64;
                    if index.fract() == 0.0 && index >= 1.0 && index < SAMPLES as f64 {
                        sampled[index as usize] = Some(y);
                    }
                    *out = Self::all_guards(model, &modes, hop, timing, &y);
                },
                SAMPLES,
                tol,
            )
        };
        let theta_end = located.unwrap_or(1.0);
        self.locate_extremes(dense, theta_end);
        self.sample_sensors(dense, dense.time_at(theta_end));
        self.sample_probe(dense, dense.time_at(theta_end));
        for (s, y) in sampled.iter().enumerate().skip(1) {
            let theta = s as f64 / SAMPLES as f64;
            if theta < theta_end {
                let y = y.unwrap_or_else(|| dense.at_fraction(theta));
                self.update_extremes(&y);
            }
        }
        self.t = dense.time_at(theta_end);
        self.y = dense.at_fraction(theta_end);
        self.check_state()?;
        self.update_extremes(&self.y.clone());
        if located.is_some() {
            self.solver.reset_history();
            let record = self.discrete_update()?;
            self.record_point();
            Ok(record.map(Stop::Hop))
        } else {
            // The explicit method's last stage is f at the step end (first same as last).
            self.f0 = match f1 {
                Some(f1) => f1,
                None => {
                    self.extra_rhs += 1;
                    self.model.rhs(&self.modes, &self.y)
                }
            };
            self.record_point();
            // Stuck, the stroke rate is rounding noise about zero: a negative one is no compression.
            let sliding = self.modes.friction != Friction::Stick;
            if self.hop.touched_down
                && !self.hop.compressing
                && sliding
                && self.model.stroke_rate(&self.y) < 0.0
            {
                self.hop.compressing = true;
            }
            Ok(None)
        }
    }

    fn check_state(&self) -> Result<()> {
        if !self.y.iter().all(|v| v.is_finite()) {
            return Err(HopperError::NonFiniteState {
                t: self.t,
                state: self.y.into(),
            });
        }
        let volume = self.model.volume(&self.y);
        if volume <= 0.0 {
            return Err(HopperError::VolumeCollapsed {
                t: self.t,
                volume_m3: volume,
                state: self.y.into(),
            });
        }
        Ok(())
    }

    fn update_extremes(&mut self, y: &State) {
        let r = &mut self.hop.record;
        let stroke = self.model.stroke(y);
        r.min_stroke_m = r.min_stroke_m.min(stroke);
        r.max_stroke_m = r.max_stroke_m.max(stroke);
        r.peak_pressure_pa = r.peak_pressure_pa.max(y[PRESSURE]);
    }

    fn count_event(&mut self) -> Result<()> {
        self.events += 1;
        self.hop.record.events += 1;
        if self.t - self.last_event_t <= EVENT_TIME_TOL_S * self.t.abs().max(1.0) {
            self.events_at_instant += 1;
        } else {
            self.events_at_instant = 1;
            self.last_event_t = self.t;
        }
        if self.events_at_instant > self.options.max_events_per_instant {
            return Err(HopperError::Chattering {
                t: self.t,
                events: self.events_at_instant,
                window: EVENT_TIME_TOL_S * self.t.abs().max(1.0),
                limit: self.options.max_events_per_instant,
                state: self.y.into(),
            });
        }
        Ok(())
    }

    /// Applies every guard that fires at the current state, in priority order (contacts,
    /// friction, stroke trigger, apex), until none fires. Returns the hop record if the apex fired.
    fn discrete_update(&mut self) -> Result<Option<HopRecord>> {
        for _ in 0..MAX_UPDATE_ITERATIONS {
            let g = Self::all_guards(&self.model, &self.modes, &self.hop, self.options.timing, &self.y);
            let Some(fired) = g.iter().position(|v| *v > 0.0) else {
                self.f0 = self.model.rhs(&self.modes, &self.y);
                self.extra_rhs += 1;
                return Ok(None);
            };
            self.count_event()?;
            match fired {
                0..=2 => {
                    Model::toggle_contact(&mut self.modes, fired);
                    if fired == 0 {
                        if self.modes.ground {
                            self.on_touchdown();
                        } else {
                            self.on_liftoff();
                        }
                    }
                }
                3 => {
                    let before = self.modes.friction;
                    self.model.resolve_friction(&mut self.modes, &mut self.y);
                    let bottom_reached = before == Friction::SlipRetracting && self.modes.friction != before;
                    if bottom_reached
                        && self.options.timing == Timing::Stroke
                        && self.hop.touched_down
                        && !self.hop.supply_commanded
                    {
                        self.command_supply(self.hop.duty);
                    }
                }
                STROKE_TRIGGER => self.command_supply(self.hop.duty),
                _ => {
                    self.f0 = self.model.rhs(&self.modes, &self.y);
                    self.extra_rhs += 1;
                    return Ok(Some(self.finish_hop()));
                }
            }
        }
        Err(HopperError::Chattering {
            t: self.t,
            events: MAX_UPDATE_ITERATIONS,
            window: 0.0,
            limit: MAX_UPDATE_ITERATIONS,
            state: self.y.into(),
        })
    }

    /// Valve changes and delayed commands due now.
    fn time_events(&mut self) -> Result<Option<HopRecord>> {
        if self.next_pin_edge_s <= self.t {
            self.command_issued = true;
            self.next_pin_edge_s = self.valve.next_pin_edge_s(self.t);
        }
        if self.hop.exhaust_due_s <= self.t {
            self.hop.exhaust_due_s = f64::INFINITY;
            self.command_exhaust();
        }
        if self.valve.advance(self.t) {
            self.modes.valve = self.valve.state();
            self.count_event()?;
        }
        let record = self.discrete_update()?;
        self.record_point();
        Ok(record)
    }

    fn on_touchdown(&mut self) {
        self.hop.apex_armed = false;
        if !self.hop.touched_down {
            self.hop.touched_down = true;
            self.hop.record.touchdown_time_s = self.t;
            self.on_touchdown_command();
        }
    }

    fn on_touchdown_command(&mut self) {
        if self.options.timing == Timing::Touchdown && !self.hop.supply_commanded {
            self.command_supply(self.hop.duty);
        }
    }

    fn on_liftoff(&mut self) {
        self.hop.record.liftoff_time_s = self.t;
        self.hop.apex_armed = self.model.com_velocity(&self.y) > 0.0;
        if self.hop.supply_commanded && !self.hop.exhaust_commanded {
            let delay = self.options.exhaust_delay_after_liftoff_s;
            if delay == 0.0 {
                self.command_exhaust();
            } else {
                self.hop.exhaust_due_s = self.t + delay;
            }
        }
    }

    fn command_supply(&mut self, duty: f64) {
        self.hop.supply_commanded = true;
        self.command_issued = self.stop_on_command;
        self.hop.record.pressurise_time_s = self.t;
        if self.valve.command(self.t, Command::Supply { duty }) {
            self.modes.valve = self.valve.state();
        }
        if self.stop_on_command {
            self.next_pin_edge_s = self.valve.next_pin_edge_s(self.t);
        }
    }

    fn command_exhaust(&mut self) {
        self.hop.exhaust_commanded = true;
        self.command_issued = self.stop_on_command;
        self.next_pin_edge_s = f64::INFINITY;
        self.hop.record.exhaust_time_s = self.t;
        if self.valve.command(self.t, Command::Exhaust) {
            self.modes.valve = self.valve.state();
        }
    }

    fn finish_hop(&mut self) -> HopRecord {
        let r = &mut self.hop.record;
        r.apex_time_s = self.t;
        r.apex_foot_height_m = self.y[FOOT_Y];
        r.measured_apex_m = match self.sensors.as_mut() {
            Some(sensors) => sensors.take_apex(self.model.params.body_cog_offset_m),
            None => r.apex_foot_height_m,
        };
        r.apex_body_height_m = self.y[BODY_Y];
        r.apex_stroke_m = self.model.stroke(&self.y);
        r.apex_energy_j = self.model.energy(&self.modes, &self.y);
        self.hop.apex_armed = false;
        self.hops_done += 1;
        self.hop.record
    }

    fn record_point(&mut self) {
        if let Some(traj) = self.trajectory.as_mut() {
            traj.push(
                self.t,
                &self.y,
                self.model.stroke(&self.y),
                self.modes.valve.code(),
                self.modes.ground,
                self.model.energy(&self.modes, &self.y),
            );
        }
    }
}

/// Runs one simulation with a fixed control per hop (a convenience over [`Simulation::run`]);
/// the last of `controls` repeats, and under closed timing they are ignored.
pub fn simulate(params: &Params, options: RunOptions, hops: usize, controls: &[f64]) -> Result<RunResult> {
    if controls.is_empty() && options.timing != Timing::Closed && hops > 0 {
        return Err(HopperError::invalid("controls", "must hold at least one value"));
    }
    let mut sim = Simulation::new(params, options)?;
    sim.run(hops, &mut FixedControls(controls.to_vec()), None)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The AVX2 build of the stepping loop, where the CPU has it, gives the portable build's
    /// numbers bit for bit (results must not depend on the machine a sweep chunk runs on).
    #[test]
    fn dispatched_and_portable_loops_agree_bit_for_bit() {
        let params = Params::default();
        for timing in [Timing::Stroke, Timing::Touchdown] {
            let options = RunOptions {
                timing,
                initial_foot_height_m: 0.05,
                ..RunOptions::default()
            };
            let control = if timing == Timing::Stroke { 0.135 } else { 0.8 };
            let mut dispatched = Simulation::new(&params, options.clone()).unwrap();
            let mut portable = Simulation::new(&params, options).unwrap();
            for _ in 0..8 {
                dispatched.begin_hop(control).unwrap();
                portable.begin_hop(control).unwrap();
                let a = dispatched.advance(f64::INFINITY, None).unwrap();
                let b = portable.advance_portable(f64::INFINITY, None).unwrap();
                assert!(matches!((&a, &b), (Stop::Hop(_), Stop::Hop(_))), "{a:?} {b:?}");
                assert_eq!(dispatched.time_s().to_bits(), portable.time_s().to_bits());
                for (x, y) in dispatched.state().iter().zip(portable.state().iter()) {
                    assert_eq!(
                        x.to_bits(),
                        y.to_bits(),
                        "{:?} vs {:?}",
                        dispatched.state(),
                        portable.state()
                    );
                }
            }
        }
    }
}
