//! The integrator: a Rosenbrock method (Rodas5P) with error control, its dense output and event location.

pub mod events;
pub mod rosenbrock;

pub use events::{locate_first, refine_root};
pub use rosenbrock::{Dense, Method, Rosenbrock, StepOutcome, Tableau, Tolerance, RODAS5P, ROS34PW2};

use crate::model::{Jacobian, State};

/// An autonomous smooth system dy/dt = f(y) with its Jacobian, as seen by the integrator
/// between two events.
pub trait System {
    fn rhs(&self, y: &State) -> State;
    fn jacobian(&self, y: &State) -> Jacobian;
}
