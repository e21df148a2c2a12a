//! Hybrid simulator of the pneumatically actuated one-legged hopping robot (pure Rust core).
//!
//! * [`params`]: the physical parameter set, its presets, validation and TOML form.
//! * [`model`]: the equations of motion of leg, body, contacts, friction and chamber.
//! * [`solver`]: the integrators (Tsitouras, Dormand-Prince, Rodas5P, automatic switching), dense output, events.
//! * [`sim`]: the hybrid hop cycle (valve logic, hop records) built on the two.
//! * [`identify`]: replay of logged valve commands (many parameter sets in parallel) and
//!   experiments logged as a device logs them, for system identification.
//! * [`control`]: hop-to-hop controllers (P, PD, PID), set-point schedules, settling.
//! * [`neural`]: the inverse-dynamics network (safetensors), evaluated per hop.
//! * [`protocol`]: the serial frame codec (COBS, CRC-16/CCITT-FALSE), allocation-free.
//! * [`sweep`]: many independent runs in parallel with rayon.
//! * [`testing`]: problems with known solutions, shared by tests and benchmarks.

pub mod control;
pub mod error;
pub mod identify;
pub mod model;
pub mod neural;
pub mod params;
pub mod protocol;
pub mod sim;
pub mod solver;
pub mod sweep;
pub mod testing;

pub use error::{HopperError, Result};
pub use params::Params;
pub use sim::{HopRecord, RunOptions, RunResult, Simulation, Timing, Trajectory};
