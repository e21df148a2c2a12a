//! System identification support: replaying logged valve commands through the model (for
//! many parameter sets in parallel) and recording experiments the way a device logs them.

mod experiment;
mod replay;

pub use experiment::{record_experiment, Experiment, ExperimentLog, LoggedHop};
pub use replay::{replay, replay_each, replay_many, ReplaySpec, Restart, ValveStep};
