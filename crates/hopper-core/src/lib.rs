//! Hybrid simulator of the pneumatically actuated one-legged hopping robot (pure Rust core).
//!
//! * [`params`]: the physical parameter set, its presets, validation and TOML form.
//! * [`model`]: the equations of motion of leg, body, contacts, friction and chamber.
//! * [`solver`]: the integrators (Tsitouras, Dormand-Prince, Rodas5P, automatic switching), dense output, events.
//! * [`sim`]: the hybrid hop cycle (valve logic, hop records) built on the two.
//! * [`identify`]: replay of logged valve commands (many parameter sets in parallel) and
//!   experiments logged as a device logs them, for system identification.
//! * [`control`]: hop-to-hop controllers (P, PD, PID), set-point schedules, settling.
//! * [`neural`]: the inverse-dynamics network (safetensors; the shipped nets by name), evaluated per hop.
//! * [`protocol`]: the serial frame codec (COBS, CRC-16/CCITT-FALSE), allocation-free.
//! * [`sweep`]: many independent runs in parallel with rayon.
//! * [`testing`]: problems with known solutions, shared by tests and benchmarks.
//!
//! A run of the default robot with a fixed control, a closed-loop run with a controller of
//! your own (any `FnMut(hop index, last hop) -> control`) and with a built-in law, and a
//! parallel batch:
//!
//! ```
//! use hopper_core::params::ParamValue;
//! use hopper_core::sim::{simulate, HopRecord, RunStatus};
//! use hopper_core::sweep::{run_batch, ControlSpec, Job};
//! use hopper_core::{Params, RunOptions, Simulation};
//!
//! let mut params = Params::preset("default")?;
//! params.set("body_mass_kg", ParamValue::Float(1.4))?; // checked: a bad value names the field
//!
//! // Pressurise at a stroke of 0.14 m in every hop (stroke timing, the default).
//! let run = simulate(&params, RunOptions::default(), 5, &[0.14])?;
//! assert_eq!(run.status, RunStatus::Completed);
//! for hop in &run.hops {
//!     println!("hop {}: apex {:.3} m", hop.index, hop.apex_foot_height_m);
//! }
//!
//! // A hop-to-hop law of your own: lower the stroke (more thrust) while below 0.2 m.
//! let mut law = |_index: usize, last: Option<&HopRecord>| match last {
//!     Some(hop) if hop.apex_foot_height_m < 0.2 => 0.125,
//!     _ => 0.14,
//! };
//! let mut sim = Simulation::new(&params, RunOptions::default())?;
//! let closed = sim.run(8, &mut law, None)?;
//! assert_eq!(closed.hops.len(), 8);
//!
//! // A built-in PD law on the pressurisation stroke (eq 20), its sign and limits from the run.
//! use hopper_core::control::{HopController, Law, Schedule};
//! let law = Law::Incremental { kp: 0.3, kd: 0.1 };
//! let options = RunOptions::default();
//! let robot = Params::default();
//! let mut pd = HopController::for_run(law, Schedule::constant(0.2)?, &robot, &options, None)?;
//! let settled = Simulation::new(&robot, options)?.run(12, &mut pd, None)?;
//! assert!((settled.hops[11].apex_foot_height_m - 0.2).abs() < 0.01);
//!
//! // Many runs in parallel (rayon): the same numbers for any thread count.
//! let jobs: Vec<Job> = [1.2, 1.3, 1.4]
//!     .iter()
//!     .map(|&mass| {
//!         let mut p = params.clone();
//!         p.set("body_mass_kg", ParamValue::Float(mass)).unwrap();
//!         Job { params: p, options: RunOptions::default(), hops: 4, control: ControlSpec::Fixed(vec![0.14]) }
//!     })
//!     .collect();
//! for result in run_batch(&jobs, None) {
//!     assert_eq!(result?.hops.len(), 4);
//! }
//! # Ok::<(), hopper_core::HopperError>(())
//! ```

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
