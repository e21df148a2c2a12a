//! Hop-to-hop controllers: the laws of the paper with fixed sign conventions, set-point schedules, settling.

mod laws;
mod schedule;
mod settle;

pub use laws::{HopController, Law, Windup};
pub use schedule::{Schedule, ScheduleBasis};
pub use settle::{settling_hop, Band};
