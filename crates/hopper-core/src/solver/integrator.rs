//! The stepper a run uses: Rodas5P, an explicit 5(4) pair, or both with automatic stiffness switching.

use super::explicit::{self, ExplicitMethod, DOPRI5, STIFFNESS_LIMIT, TSIT5};
use super::{Rosenbrock, StepOutcome, System, Tolerance};
use crate::model::State;

/// Which method integrates the smooth stretches between events.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum MethodChoice {
    /// Tsitouras 5(4) while the stretch is not stiff, Rodas5P once it is, at
    /// `1e-6 <= rtol <= 1e-5`; Rodas5P throughout at tighter tolerances, where the explicit
    /// method's order-4 interpolant, from which the integration restarts at every event, limits
    /// the accuracy, and at looser ones, where the explicit pairs' apex errors grow to 4 times
    /// Rodas5P's at 1e-4 and 40 to 140 times at 2e-4. The default method.
    #[default]
    Auto,
    /// Rodas5P throughout: stiff-safe at every step, about twice the cost of an explicit step.
    Rodas5P,
    /// Dormand–Prince 5(4) throughout: for checks; stiff stretches take tiny steps, and on a
    /// ground stiffer than about 1e8 N/m the apexes go wrong at rtol 1e-6 (docs/solver.md).
    Dopri5,
    /// Tsitouras 5(4) throughout: for checks; stiff stretches take tiny steps, and on a ground
    /// stiffer than about 1e7 N/m the apexes go wrong at rtol 1e-6 (docs/solver.md).
    Tsit5,
}

impl MethodChoice {
    /// Every method, in the order error messages list them.
    pub const ALL: [MethodChoice; 4] = [
        MethodChoice::Auto,
        MethodChoice::Rodas5P,
        MethodChoice::Tsit5,
        MethodChoice::Dopri5,
    ];

    /// The name used in options and files: `auto`, `rodas5p`, `dopri5` or `tsit5`.
    pub fn name(self) -> &'static str {
        match self {
            MethodChoice::Auto => "auto",
            MethodChoice::Rodas5P => "rodas5p",
            MethodChoice::Dopri5 => "dopri5",
            MethodChoice::Tsit5 => "tsit5",
        }
    }

    /// Parses [`MethodChoice::name`].
    pub fn from_name(name: &str) -> Option<Self> {
        Self::ALL.into_iter().find(|m| m.name() == name)
    }
}

/// The explicit method `Auto` runs on non-stiff stretches.
pub const AUTO_EXPLICIT: ExplicitMethod = TSIT5;

/// Tightest `rtol` at which `Auto` uses the explicit method.
pub const AUTO_EXPLICIT_MIN_RTOL: f64 = 1e-6;

/// Loosest `rtol` at which `Auto` uses the explicit method.
pub const AUTO_EXPLICIT_MAX_RTOL: f64 = 1e-5;

/// Steps of the explicit method in a row whose stiffness estimate `h |lambda|` exceeds
/// [`STIFFNESS_LIMIT`] before `Auto` hands the stretch to Rodas5P.
const STIFF_STEPS_TO_SWITCH: u32 = 2;

/// One attempted step with the method that took it.
#[derive(Debug, Clone, Copy)]
pub struct Attempt {
    pub outcome: StepOutcome,
    /// f(y1) when the method computed it (the explicit method's last stage).
    pub f1: Option<State>,
}

/// The stepper of a run: the chosen method(s), one step-size controller, counters.
#[derive(Debug, Clone)]
pub struct Integrator {
    /// The method in use (`Auto` at a tolerance tighter than [`AUTO_EXPLICIT_MIN_RTOL`] or
    /// looser than [`AUTO_EXPLICIT_MAX_RTOL`] runs as `Rodas5P`).
    pub choice: MethodChoice,
    /// Rodas5P, which also holds the PI step-size controller: both methods' error estimates are
    /// of order 5 in h, so one controller serves both.
    pub rosenbrock: Rosenbrock,
    explicit_rhs: u64,
    /// Whether `Auto` runs the current stretch (since the last event) with Rodas5P.
    stiff: bool,
    stiff_in_a_row: u32,
}

impl Integrator {
    pub fn new(tolerance: Tolerance, choice: MethodChoice) -> Self {
        // Rounding in the option (1e-6 written as 0.000001) must not change the method.
        let explicit_range = AUTO_EXPLICIT_MIN_RTOL * (1.0 - 1e-9)..=AUTO_EXPLICIT_MAX_RTOL * (1.0 + 1e-9);
        let choice = if choice == MethodChoice::Auto && !explicit_range.contains(&tolerance.rtol) {
            MethodChoice::Rodas5P
        } else {
            choice
        };
        Integrator {
            choice,
            rosenbrock: Rosenbrock::new(tolerance),
            explicit_rhs: 0,
            stiff: false,
            stiff_in_a_row: 0,
        }
    }

    /// Right-hand sides evaluated by both methods.
    pub fn rhs_evaluations(&self) -> u64 {
        self.rosenbrock.rhs_evaluations + self.explicit_rhs
    }

    /// Jacobians evaluated (one per Rodas5P step).
    pub fn jacobian_evaluations(&self) -> u64 {
        self.rosenbrock.jacobian_evaluations
    }

    /// After an event: forget the step history and, with `Auto`, try the explicit method again
    /// (the new mode may not be stiff).
    pub fn reset_history(&mut self) {
        self.rosenbrock.reset_history();
        self.stiff = false;
        self.stiff_in_a_row = 0;
    }

    /// Whether the next step will be explicit.
    pub fn explicit_next(&self) -> bool {
        match self.choice {
            MethodChoice::Auto => !self.stiff,
            MethodChoice::Rodas5P => false,
            MethodChoice::Dopri5 | MethodChoice::Tsit5 => true,
        }
    }

    /// Attempts one step of size `h` from `y0` at `t0`, `f0 = f(y0)` known.
    #[inline(always)]
    pub fn step<S: System>(&mut self, system: &S, t0: f64, y0: &State, f0: &State, h: f64) -> Attempt {
        if !self.explicit_next() {
            return Attempt {
                outcome: self.rosenbrock.step(system, t0, y0, f0, h),
                f1: None,
            };
        }
        let method = match self.choice {
            MethodChoice::Dopri5 => &DOPRI5,
            MethodChoice::Tsit5 => &TSIT5,
            _ => &AUTO_EXPLICIT,
        };
        let taken = explicit::step(method, system, &self.rosenbrock.tolerance, t0, y0, f0, h);
        self.explicit_rhs += explicit::RHS_PER_STEP;
        if self.choice == MethodChoice::Auto {
            if taken.h_lambda > STIFFNESS_LIMIT || !taken.h_lambda.is_finite() {
                self.stiff_in_a_row += 1;
                if self.stiff_in_a_row >= STIFF_STEPS_TO_SWITCH {
                    self.stiff = true;
                }
            } else {
                self.stiff_in_a_row = 0;
            }
        }
        let f1 = matches!(taken.outcome, StepOutcome::Accepted { .. }).then_some(taken.f1);
        Attempt {
            outcome: taken.outcome,
            f1,
        }
    }

    /// Proposed next step size after a step of size `h` with scaled error `error`.
    pub fn next_step_size(&mut self, h: f64, error: f64, accepted: bool) -> f64 {
        self.rosenbrock.next_step_size(h, error, accepted)
    }
}
