//! What a run produces: one record per hop, an optional trajectory, and the run's statistics.

use serde::Serialize;

use crate::model::{State, STATE_LEN};

/// One hop, from the apex before it to the apex that ends it. Times in s, heights in m above
/// the ground, NaN where the event did not happen in this hop. Serializes (serde) with these
/// field names, the Python hop columns'.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct HopRecord {
    pub index: usize,
    /// Control applied during this hop (after clamping to the actuator limits).
    pub control: f64,
    /// Set-point of the controller for this hop (NaN for open-loop controls).
    pub setpoint_m: f64,
    /// Apex foot height as the controller sees it (the true one without a sensor model).
    pub measured_apex_m: f64,
    pub start_time_s: f64,
    pub touchdown_time_s: f64,
    /// When the supply was commanded (the valve opens a delay later).
    pub pressurise_time_s: f64,
    pub liftoff_time_s: f64,
    /// When the exhaust was commanded.
    pub exhaust_time_s: f64,
    pub apex_time_s: f64,
    pub apex_foot_height_m: f64,
    pub apex_body_height_m: f64,
    pub apex_stroke_m: f64,
    pub min_stroke_m: f64,
    pub max_stroke_m: f64,
    pub peak_pressure_pa: f64,
    /// Total energy at the apex ([`crate::model::Model::energy`]).
    pub apex_energy_j: f64,
    /// Accepted integration steps in this hop.
    pub steps: u64,
    /// Discrete events (mode changes, triggers) in this hop.
    pub events: u64,
}

impl HopRecord {
    /// A record of hop `index` before anything happened in it (NaN events, empty extremes).
    pub fn new(index: usize, start_time_s: f64, control: f64) -> Self {
        HopRecord {
            index,
            control,
            setpoint_m: f64::NAN,
            measured_apex_m: f64::NAN,
            start_time_s,
            touchdown_time_s: f64::NAN,
            pressurise_time_s: f64::NAN,
            liftoff_time_s: f64::NAN,
            exhaust_time_s: f64::NAN,
            apex_time_s: f64::NAN,
            apex_foot_height_m: f64::NAN,
            apex_body_height_m: f64::NAN,
            apex_stroke_m: f64::NAN,
            min_stroke_m: f64::INFINITY,
            max_stroke_m: f64::NEG_INFINITY,
            peak_pressure_pa: f64::NEG_INFINITY,
            apex_energy_j: f64::NAN,
            steps: 0,
            events: 0,
        }
    }
}

/// Samples at every accepted step and every event, in time order (events appear with the
/// state after their discrete update).
#[derive(Debug, Clone, Default, PartialEq, Serialize)]
pub struct Trajectory {
    pub time_s: Vec<f64>,
    pub state: Vec<[f64; STATE_LEN]>,
    pub stroke_m: Vec<f64>,
    /// 0 closed, 1 supply, 2 exhaust.
    pub valve: Vec<u8>,
    /// Whether the foot touches the ground.
    pub ground_contact: Vec<bool>,
    pub energy_j: Vec<f64>,
}

impl Trajectory {
    pub(crate) fn push(&mut self, t: f64, y: &State, stroke: f64, valve: u8, contact: bool, energy: f64) {
        self.time_s.push(t);
        self.state.push((*y).into());
        self.stroke_m.push(stroke);
        self.valve.push(valve);
        self.ground_contact.push(contact);
        self.energy_j.push(energy);
    }

    pub fn len(&self) -> usize {
        self.time_s.len()
    }

    pub fn is_empty(&self) -> bool {
        self.time_s.is_empty()
    }
}

/// Why a run ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum RunStatus {
    /// All requested hops were completed.
    Completed,
    /// A hop did not reach its apex within the hop timeout (the robot stopped hopping).
    Stalled,
    /// The time limit of the run was reached.
    TimeLimit,
    /// The run was cancelled from outside (the cancel flag of [`super::Simulation::run`]);
    /// the hops finished so far are kept.
    Interrupted,
}

impl RunStatus {
    /// The status's name, as Python and the sweep files write it (and serde).
    pub fn as_str(self) -> &'static str {
        match self {
            RunStatus::Completed => "completed",
            RunStatus::Stalled => "stalled",
            RunStatus::TimeLimit => "time_limit",
            RunStatus::Interrupted => "interrupted",
        }
    }
}

/// Work done by the integrator.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize)]
pub struct Stats {
    pub steps: u64,
    pub rejected_steps: u64,
    pub rhs_evaluations: u64,
    pub jacobian_evaluations: u64,
    pub events: u64,
}

/// Everything a run returns (serializable with serde: JSON, TOML, ...).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct RunResult {
    pub hops: Vec<HopRecord>,
    pub trajectory: Option<Trajectory>,
    pub status: RunStatus,
    pub final_time_s: f64,
    pub final_state: [f64; STATE_LEN],
    pub stats: Stats,
}
