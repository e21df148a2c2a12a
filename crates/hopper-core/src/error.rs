//! Errors of the core, each carrying the numbers needed to understand it.

use thiserror::Error;

/// Number of continuous state variables (foot height, foot velocity, body height,
/// body velocity, chamber pressure).
pub const STATE_LEN: usize = 5;

/// Everything that can go wrong in the core.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum HopperError {
    /// A parameter is NaN, infinite, out of its physical range, or unknown.
    #[error("invalid parameter `{name}`: {reason}")]
    InvalidParameter { name: String, reason: String },

    /// The step size fell below the smallest step the solver accepts.
    #[error("step size too small at t = {t} s (h = {h:e} s), state = {state:?}")]
    StepSizeTooSmall { t: f64, h: f64, state: [f64; STATE_LEN] },

    /// The solver needed more steps than allowed for one run.
    #[error("too many steps ({steps}) at t = {t} s, state = {state:?}")]
    TooManySteps {
        t: f64,
        steps: u64,
        state: [f64; STATE_LEN],
    },

    /// Events kept firing at one instant (Zeno behaviour or inconsistent modes).
    #[error(
        "chattering: {events} events within {window:e} s at t = {t} s, more than the {limit} \
         allowed at one instant, state = {state:?}"
    )]
    Chattering {
        t: f64,
        events: u32,
        window: f64,
        /// The bound that was exceeded (`max_events_per_instant`, or the discrete update's own).
        limit: u32,
        state: [f64; STATE_LEN],
    },

    /// The state or its derivative became NaN or infinite.
    #[error("non-finite state at t = {t} s, state = {state:?}")]
    NonFiniteState { t: f64, state: [f64; STATE_LEN] },

    /// The chamber volume reached zero (the leg went through the dead volume).
    #[error("chamber volume collapsed at t = {t} s (volume = {volume_m3:e} m^3), state = {state:?}")]
    VolumeCollapsed {
        t: f64,
        volume_m3: f64,
        state: [f64; STATE_LEN],
    },

    /// A network weights file is corrupt, of another format, or does not fit its use.
    #[error("bad model file: {reason}")]
    BadModel { reason: String },

    /// The run was cancelled from outside (Ctrl-C); the hops finished so far are kept.
    #[error("interrupted at t = {t} s after {hops_done} hops")]
    Interrupted { t: f64, hops_done: usize },
}

impl HopperError {
    /// Time (s) at which a solver failure happened, if it is one.
    pub fn time_s(&self) -> Option<f64> {
        match self {
            HopperError::InvalidParameter { .. } | HopperError::BadModel { .. } => None,
            HopperError::StepSizeTooSmall { t, .. }
            | HopperError::TooManySteps { t, .. }
            | HopperError::Chattering { t, .. }
            | HopperError::NonFiniteState { t, .. }
            | HopperError::VolumeCollapsed { t, .. }
            | HopperError::Interrupted { t, .. } => Some(*t),
        }
    }

    /// State at which a solver failure happened, if it is one.
    pub fn state(&self) -> Option<[f64; STATE_LEN]> {
        match self {
            HopperError::StepSizeTooSmall { state, .. }
            | HopperError::TooManySteps { state, .. }
            | HopperError::Chattering { state, .. }
            | HopperError::NonFiniteState { state, .. }
            | HopperError::VolumeCollapsed { state, .. } => Some(*state),
            _ => None,
        }
    }

    pub(crate) fn bad_model(reason: impl Into<String>) -> Self {
        HopperError::BadModel {
            reason: reason.into(),
        }
    }

    pub(crate) fn invalid(name: &str, reason: impl Into<String>) -> Self {
        HopperError::InvalidParameter {
            name: name.to_string(),
            reason: reason.into(),
        }
    }
}

/// Result alias of the core.
pub type Result<T> = std::result::Result<T, HopperError>;

/// A number as error messages show it: plainly in the usual range, in exponent form when very
/// small or large (`1e-20`, not `0.00000000000000000001`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Shown(pub f64);

impl std::fmt::Display for Shown {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let v = self.0;
        if v == 0.0 || !v.is_finite() || (1e-4..1e16).contains(&v.abs()) {
            write!(f, "{v}")
        } else {
            write!(f, "{v:e}")
        }
    }
}

#[cfg(test)]
mod shown_tests {
    use super::Shown;

    #[test]
    fn tiny_and_huge_numbers_show_in_exponent_form() {
        assert_eq!(Shown(1e-20).to_string(), "1e-20");
        assert_eq!(Shown(1e-9).to_string(), "1e-9");
        assert_eq!(Shown(2.5e20).to_string(), "2.5e20");
        assert_eq!(Shown(0.125).to_string(), "0.125");
        assert_eq!(Shown(101325.0).to_string(), "101325");
        assert_eq!(Shown(-3.0).to_string(), "-3");
        assert_eq!(Shown(f64::NAN).to_string(), "NaN");
        assert_eq!(Shown(0.0).to_string(), "0");
    }
}
