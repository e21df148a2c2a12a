//! The integrator: Rodas5P and explicit 5(4) pairs with stiffness switching, dense output, event location.

pub mod events;
pub mod explicit;
pub mod integrator;
pub mod rosenbrock;

pub use events::{locate_first, refine_root};
pub use integrator::{Attempt, Integrator, MethodChoice};
pub use rosenbrock::{Dense, Method, Rosenbrock, StepOutcome, Tableau, Tolerance, RODAS5P, ROS34PW2};

use crate::model::{Jacobian, State};

/// An autonomous smooth system dy/dt = f(y) with its Jacobian, as seen by the integrator
/// between two events.
pub trait System {
    fn rhs(&self, y: &State) -> State;
    fn jacobian(&self, y: &State) -> Jacobian;
}
