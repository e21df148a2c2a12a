//! How a run is set up: timing strategy, tolerances, initial state, limits; and the controller interface.

use crate::error::{HopperError, Result, Shown};
use crate::model::STATE_LEN;
use crate::params::Params;
use crate::solver::MethodChoice;

use super::record::HopRecord;

/// When the valve is opened and what the per-hop control value means.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Timing {
    /// Section 6: supply opens when the stroke falls to the commanded value (m) during the
    /// compression after touchdown; the duty cycle is `Params::duty_cycle`. Exhaust at lift-off.
    Stroke,
    /// Section 4.2: supply opens at touchdown with the commanded PWM duty cycle; exhaust at
    /// lift-off.
    Touchdown,
    /// The valve stays closed (the open-loop drop test); the control is ignored.
    Closed,
}

impl Timing {
    pub fn parse(name: &str) -> Result<Self> {
        match name {
            "stroke" => Ok(Timing::Stroke),
            "touchdown" => Ok(Timing::Touchdown),
            "closed" => Ok(Timing::Closed),
            other => Err(HopperError::invalid(
                "timing",
                format!("{other:?} is not one of [\"stroke\", \"touchdown\", \"closed\"]"),
            )),
        }
    }
}

/// What the per-hop control value sets.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ControlVariable {
    /// The stroke (m) at which pressurisation starts (stroke timing only).
    Stroke,
    /// The PWM duty cycle while pressurising.
    Duty,
}

impl ControlVariable {
    pub fn parse(name: &str) -> Result<Self> {
        match name {
            "stroke" => Ok(ControlVariable::Stroke),
            "duty" => Ok(ControlVariable::Duty),
            other => Err(HopperError::invalid(
                "control_variable",
                format!("{other:?} is not one of [\"stroke\", \"duty\"]"),
            )),
        }
    }

    /// The actuator limits of this variable (eqs 16 and 19).
    pub fn limits(self, params: &Params) -> (f64, f64) {
        match self {
            ControlVariable::Stroke => (params.control_stroke_min_m, params.control_stroke_max_m),
            ControlVariable::Duty => (params.duty_cycle_min, params.duty_cycle_max),
        }
    }

    /// Sign of the plant gain on the default operating range: a larger stroke pressurises
    /// earlier in the compression and lowers the apex (-1); a larger duty cycle raises it (+1).
    pub fn plant_sign(self) -> f64 {
        match self {
            ControlVariable::Stroke => -1.0,
            ControlVariable::Duty => 1.0,
        }
    }
}

/// Reference magnitudes of the state components for the absolute tolerance:
/// atol_i = rtol * scale_i (m, m/s, m, m/s, Pa).
///
/// The velocities use 10 m/s (it was 0.1 m/s): with 0.1 the foot velocity set the step size
/// in ~70% of the steps, yet velocity errors matter only through the positions they
/// integrate into, which keep their own 1 cm scale (plus rtol |y|). Measured on the default
/// preset (stroke timing, control 0.14 m, 20 hops, Rodas5P, rtol 1e-6): 132 -> 104 accepted
/// steps per hop, while the largest apex foot-height difference from an rtol = 1e-10 run
/// stayed below 1e-6 m (8.3e-7 -> 7.0e-7 m). Scales of 100 m/s and more gained little more;
/// a larger pressure scale (1e5 Pa and up) did cost accuracy (3e-6 m and worse).
pub const ATOL_SCALE: [f64; STATE_LEN] = [1e-2, 10.0, 1e-2, 10.0, 1e4];

/// Settings of one run.
#[derive(Debug, Clone, PartialEq)]
pub struct RunOptions {
    pub timing: Timing,
    /// What the control sets; `None` for the timing's own (stroke timing: the stroke,
    /// touchdown timing: the duty cycle).
    pub control_variable: Option<ControlVariable>,
    /// Relative tolerance of the local error.
    pub rtol: f64,
    /// The integration method (`Auto`: explicit while not stiff, Rodas5P when stiff).
    pub method: MethodChoice,
    /// Absolute tolerances per state component; `None` gives rtol * [`ATOL_SCALE`].
    pub atol: Option<[f64; STATE_LEN]>,
    /// Foot height (m) of the initial state, at rest. Zero (with no `initial_stroke_m`) is the
    /// robot standing on the ground in static equilibrium, body on the bottom stop; above zero
    /// the robot is released in the air.
    pub initial_foot_height_m: f64,
    /// Stroke (m) of the initial state; `None` gives the full stroke in the air (the leg hanging
    /// from the top stop) and the bottom stop when standing.
    pub initial_stroke_m: Option<f64>,
    /// Exhaust is commanded this long (s) after lift-off.
    pub exhaust_delay_after_liftoff_s: f64,
    /// A hop that does not reach its apex within this time ends the run as stalled.
    pub hop_timeout_s: f64,
    /// End of the run (s); infinite for none.
    pub max_time_s: f64,
    /// Largest step (s); further bounded by the contact periods.
    pub max_step_s: f64,
    /// Accepted steps allowed in one hop.
    pub max_steps_per_hop: u64,
    /// Events allowed at one instant before the run fails as chattering.
    pub max_events_per_instant: u32,
    /// Record the trajectory at every step and event.
    pub record: bool,
    /// The measurement path the controllers see; `None`: the true apex height.
    pub sensors: Option<super::SensorModel>,
}

impl Default for RunOptions {
    fn default() -> Self {
        RunOptions {
            timing: Timing::Stroke,
            control_variable: None,
            rtol: 1e-6,
            method: MethodChoice::Auto,
            atol: None,
            initial_foot_height_m: 0.0,
            initial_stroke_m: None,
            exhaust_delay_after_liftoff_s: 0.0,
            hop_timeout_s: 5.0,
            max_time_s: f64::INFINITY,
            max_step_s: 0.05,
            max_steps_per_hop: 200_000,
            max_events_per_instant: 64,
            record: false,
            sensors: None,
        }
    }
}

impl RunOptions {
    /// Checks every option; the error names the option.
    pub fn validate(&self, params: &Params) -> Result<()> {
        let positive = |name: &str, v: f64| {
            if v.is_finite() && v > 0.0 {
                Ok(())
            } else {
                Err(HopperError::invalid(
                    name,
                    format!("must be positive and finite, got {}", Shown(v)),
                ))
            }
        };
        if !(self.rtol.is_finite() && self.rtol >= 1e-14 && self.rtol <= 0.1) {
            return Err(HopperError::invalid(
                "rtol",
                format!("must lie in [1e-14, 0.1], got {}", Shown(self.rtol)),
            ));
        }
        if let Some(atol) = self.atol {
            for v in atol {
                positive("atol", v)?;
            }
        }
        if !(self.initial_foot_height_m.is_finite() && (0.0..=100.0).contains(&self.initial_foot_height_m)) {
            return Err(HopperError::invalid(
                "initial_foot_height_m",
                format!(
                    "must lie in [0, 100] m, got {}",
                    Shown(self.initial_foot_height_m)
                ),
            ));
        }
        if let Some(s) = self.initial_stroke_m {
            if !(s.is_finite() && s >= 0.0 && s <= params.stroke_m) {
                return Err(HopperError::invalid(
                    "initial_stroke_m",
                    format!(
                        "must lie in [0, stroke_m = {}] m, got {}",
                        params.stroke_m,
                        Shown(s)
                    ),
                ));
            }
        }
        if !(self.exhaust_delay_after_liftoff_s.is_finite() && self.exhaust_delay_after_liftoff_s >= 0.0) {
            return Err(HopperError::invalid(
                "exhaust_delay_after_liftoff_s",
                format!(
                    "must be >= 0 and finite, got {}",
                    Shown(self.exhaust_delay_after_liftoff_s)
                ),
            ));
        }
        if self.timing == Timing::Touchdown && self.control_variable == Some(ControlVariable::Stroke) {
            return Err(HopperError::invalid(
                "control_variable",
                "touchdown timing pressurises at touchdown: its control is the duty cycle",
            ));
        }
        positive("hop_timeout_s", self.hop_timeout_s)?;
        if self.max_time_s.is_nan() || self.max_time_s <= 0.0 {
            return Err(HopperError::invalid(
                "max_time_s",
                format!("must be positive, got {}", Shown(self.max_time_s)),
            ));
        }
        positive("max_step_s", self.max_step_s)?;
        if self.max_steps_per_hop == 0 {
            return Err(HopperError::invalid("max_steps_per_hop", "must be at least 1"));
        }
        if self.max_events_per_instant == 0 {
            return Err(HopperError::invalid(
                "max_events_per_instant",
                "must be at least 1",
            ));
        }
        Ok(())
    }

    /// The control variable in effect.
    pub fn variable(&self) -> ControlVariable {
        match (self.control_variable, self.timing) {
            (Some(v), _) => v,
            (None, Timing::Touchdown) => ControlVariable::Duty,
            (None, _) => ControlVariable::Stroke,
        }
    }

    /// Clamps a control to the actuator limits (eqs 16 and 19); NaN or infinite is an error
    /// (the control is ignored with the valve closed).
    pub fn clamp_control(&self, params: &Params, control: f64) -> Result<f64> {
        if self.timing == Timing::Closed {
            return Ok(if control.is_finite() { control } else { f64::NAN });
        }
        if !control.is_finite() {
            return Err(HopperError::invalid(
                "control",
                format!("must be finite, got {control}"),
            ));
        }
        let (lo, hi) = self.variable().limits(params);
        Ok(control.clamp(lo, hi))
    }

    pub(crate) fn atol(&self) -> [f64; STATE_LEN] {
        self.atol.unwrap_or_else(|| ATOL_SCALE.map(|s| s * self.rtol))
    }
}

/// Chooses each hop's control from the hops so far. Runs at every apex.
pub trait Controller {
    /// Control for hop `index`; `last` is the record of the hop that just ended (None for the
    /// first hop).
    fn control(&mut self, index: usize, last: Option<&HopRecord>) -> f64;

    /// The set-point (m) the controller aims at in hop `index` starting at `start_s`; NaN for
    /// open-loop controls. Recorded with each hop.
    fn setpoint(&self, _index: usize, _start_s: f64) -> f64 {
        f64::NAN
    }
}

/// A fixed control per hop (the last value repeats if the run is longer).
#[derive(Debug, Clone, PartialEq)]
pub struct FixedControls(pub Vec<f64>);

impl Controller for FixedControls {
    fn control(&mut self, index: usize, _last: Option<&HopRecord>) -> f64 {
        match self.0.len() {
            0 => f64::NAN,
            n => self.0[index.min(n - 1)],
        }
    }
}

impl<F: FnMut(usize, Option<&HopRecord>) -> f64> Controller for F {
    fn control(&mut self, index: usize, last: Option<&HopRecord>) -> f64 {
        self(index, last)
    }
}
