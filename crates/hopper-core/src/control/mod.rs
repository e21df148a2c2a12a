//! Hop-to-hop controllers: the laws of the paper with fixed sign conventions, Neuro-PD, set-point schedules, settling.

mod laws;
mod neuro;
mod schedule;
mod settle;

pub use laws::{HopController, Law, Windup};
pub use neuro::{NeuroController, NeuroMode, NeuroSettings, Rls, NET_HOPS_PER_CHANGE};
pub use schedule::{Schedule, ScheduleBasis};
pub use settle::{settling_hop, Band};

use crate::sim::{Controller, FixedControls, HopRecord};

/// Any built-in controller (fixed controls too), so a batch can mix them and keep the
/// simulator's speed.
#[derive(Debug, Clone, PartialEq)]
pub enum BuiltIn {
    Fixed(FixedControls),
    Law(HopController),
    Neuro(Box<NeuroController>),
}

impl From<HopController> for BuiltIn {
    fn from(c: HopController) -> Self {
        BuiltIn::Law(c)
    }
}

impl From<NeuroController> for BuiltIn {
    fn from(c: NeuroController) -> Self {
        BuiltIn::Neuro(Box::new(c))
    }
}

impl Controller for BuiltIn {
    fn control(&mut self, index: usize, last: Option<&HopRecord>) -> f64 {
        match self {
            BuiltIn::Fixed(c) => c.control(index, last),
            BuiltIn::Law(c) => c.control(index, last),
            BuiltIn::Neuro(c) => c.control(index, last),
        }
    }

    fn setpoint(&self, index: usize, start_s: f64) -> f64 {
        match self {
            BuiltIn::Fixed(c) => c.setpoint(index, start_s),
            BuiltIn::Law(c) => c.setpoint(index, start_s),
            BuiltIn::Neuro(c) => c.setpoint(index, start_s),
        }
    }
}
