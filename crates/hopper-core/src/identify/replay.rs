//! Replay: the model driven by a logged valve-command schedule, restarted from measured states,
//! its state returned at the log's sample times.

use rayon::prelude::*;

use crate::error::{HopperError, Result};
use crate::model::{Valve, STATE_LEN};
use crate::params::Params;
use crate::sim::{Command, RunOptions, Simulation, Stop, Timing, MAX_IR_RATE_HZ};

/// A valve command in force from `t_s` on (it acts `valve_delay_s` later).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ValveStep {
    pub t_s: f64,
    pub valve: Valve,
}

/// At `t_s` the positions and velocities are reset to `motion` (foot height, foot velocity,
/// body height, body velocity); the pressure and the valve carry on.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Restart {
    pub t_s: f64,
    pub motion: [f64; 4],
}

/// What to replay: the initial state (the robot at rest at t = 0), the logged valve, the
/// restarts (multiple shooting) and the sample times.
#[derive(Debug, Clone, PartialEq)]
pub struct ReplaySpec {
    /// Foot height (m) at rest at t = 0; zero with no `initial_stroke_m`: standing.
    pub initial_foot_height_m: f64,
    /// Stroke (m) at t = 0; `None`: full stroke in the air, the bottom stop standing.
    pub initial_stroke_m: Option<f64>,
    /// Physical valve state at t = 0.
    pub initial_valve: Valve,
    /// Valve commands, sorted by time.
    pub valve_steps: Vec<ValveStep>,
    /// Restarts, sorted by time.
    pub restarts: Vec<Restart>,
    /// Output times (s), sorted, none negative.
    pub sample_times_s: Vec<f64>,
    /// Relative tolerance of the integration.
    pub rtol: f64,
}

/// The longest replay (s): a day of logged running. A replay takes no cancel flag, so its
/// length is bounded instead (a sample at 1e9 s would have run for months).
pub const MAX_REPLAY_S: f64 = 86_400.0;

impl ReplaySpec {
    /// Checks the schedule's times (finite, sorted, within [0, MAX_REPLAY_S]); the error
    /// names the field.
    pub fn validate(&self) -> Result<()> {
        let sorted = |name: &str, times: &mut dyn Iterator<Item = f64>| -> Result<()> {
            let mut last = 0.0;
            for t in times {
                if !t.is_finite() || t < last {
                    return Err(HopperError::invalid(
                        name,
                        format!("times must be finite, >= 0 and sorted; got {t} after {last}"),
                    ));
                }
                if t > MAX_REPLAY_S {
                    return Err(HopperError::invalid(
                        name,
                        format!("times must be at most {MAX_REPLAY_S} s (a day), got {t}"),
                    ));
                }
                last = t;
            }
            Ok(())
        };
        sorted("valve_steps", &mut self.valve_steps.iter().map(|s| s.t_s))?;
        sorted("restarts", &mut self.restarts.iter().map(|r| r.t_s))?;
        sorted("sample_times_s", &mut self.sample_times_s.iter().copied())?;
        Ok(())
    }
}

fn command_for(valve: Valve) -> Command {
    match valve {
        Valve::Closed => Command::Close,
        Valve::Supply => Command::Supply { duty: 1.0 },
        Valve::Exhaust => Command::Exhaust,
    }
}

/// Integrates to `t_s`, starting a new hop (the hop cycle commands nothing with the valve in
/// the caller's hands) whenever one ends.
pub(crate) fn advance_through(sim: &mut Simulation, t_s: f64) -> Result<()> {
    loop {
        match sim.advance(t_s, None)? {
            Stop::Time | Stop::Interrupted => return Ok(()),
            // Never raised here: the hop cycle commands nothing with the valve in the caller's
            // hands, and a replay does not ask for command stops.
            Stop::Command => {}
            Stop::Hop(_) | Stop::Stalled => {
                sim.begin_hop(f64::NAN)?;
            }
        }
    }
}

/// Steps a manual run may take per second it simulates: ten times the densest sampling (a
/// step cut at every sample), so that a run whose steps collapse ends with `TooManySteps` in
/// seconds instead of running for hours.
pub(crate) const MANUAL_STEPS_PER_S: f64 = 10.0 * MAX_IR_RATE_HZ;

/// Options of a simulation whose valve the caller drives for `duration_s`: no hop-cycle
/// commands, no timeout, a step budget in proportion to the duration (a hop of a manual run
/// may last the whole run: a robot at rest never reaches an apex).
pub(crate) fn manual_options(
    rtol: f64,
    initial_foot_height_m: f64,
    initial_stroke_m: Option<f64>,
    duration_s: f64,
) -> RunOptions {
    RunOptions {
        timing: Timing::Closed,
        rtol,
        initial_foot_height_m,
        initial_stroke_m,
        hop_timeout_s: 1e9,
        max_steps_per_hop: (MANUAL_STEPS_PER_S * (duration_s.max(0.0) + 1.0)) as u64,
        ..RunOptions::default()
    }
}

/// The model's state at every sample time of `spec`, driven by its valve schedule.
pub fn replay(params: &Params, spec: &ReplaySpec) -> Result<Vec<[f64; STATE_LEN]>> {
    spec.validate()?;
    // The schedules are sorted (validated): each ends with its last time.
    let duration_s = [
        spec.valve_steps.last().map(|s| s.t_s),
        spec.restarts.last().map(|r| r.t_s),
        spec.sample_times_s.last().copied(),
    ]
    .into_iter()
    .flatten()
    .fold(0.0, f64::max);
    let options = manual_options(
        spec.rtol,
        spec.initial_foot_height_m,
        spec.initial_stroke_m,
        duration_s,
    );
    let mut sim = Simulation::new(params, options)?;
    sim.set_valve_now(spec.initial_valve)?;
    sim.set_probe_times(spec.sample_times_s.clone())?;
    sim.begin_hop(f64::NAN)?;
    let (mut v, mut r) = (0, 0);
    loop {
        let next_valve = spec.valve_steps.get(v).map_or(f64::INFINITY, |s| s.t_s);
        let next_restart = spec.restarts.get(r).map_or(f64::INFINITY, |s| s.t_s);
        let t = next_valve.min(next_restart);
        if !t.is_finite() {
            break;
        }
        advance_through(&mut sim, t)?;
        if next_restart <= next_valve {
            sim.reset_motion(spec.restarts[r].motion)?;
            r += 1;
        } else {
            sim.command_valve(command_for(spec.valve_steps[v].valve))?;
            v += 1;
        }
    }
    if let Some(&end) = spec.sample_times_s.last() {
        advance_through(&mut sim, end)?;
    }
    let probe = sim.take_probe().unwrap_or_default();
    if probe.states.len() != spec.sample_times_s.len() {
        return Err(HopperError::invalid(
            "sample_times_s",
            format!(
                "{} of {} samples were reached",
                probe.states.len(),
                spec.sample_times_s.len()
            ),
        ));
    }
    Ok(probe.states)
}

/// [`replay`] for every parameter set, in parallel on `threads` threads (0: one per core);
/// results in order, each independent of the thread count.
pub fn replay_many(
    params: &[Params],
    spec: &ReplaySpec,
    threads: usize,
) -> Result<Vec<Result<Vec<[f64; STATE_LEN]>>>> {
    spec.validate()?;
    let pool = crate::sweep::pool(threads)?;
    Ok(pool.install(|| params.par_iter().map(|p| replay(p, spec)).collect()))
}

/// [`replay`] of each parameter set with its own spec (e.g. restart states moved to propagate
/// their uncertainty), in parallel on `threads` threads (0: one per core); results in order.
pub fn replay_each(
    params: &[Params],
    specs: &[ReplaySpec],
    threads: usize,
) -> Result<Vec<Result<Vec<[f64; STATE_LEN]>>>> {
    if params.len() != specs.len() {
        return Err(HopperError::invalid(
            "specs",
            format!("{} specs for {} parameter sets", specs.len(), params.len()),
        ));
    }
    for spec in specs {
        spec.validate()?;
    }
    let pool = crate::sweep::pool(threads)?;
    Ok(pool.install(|| {
        params
            .par_iter()
            .zip(specs.par_iter())
            .map(|(p, spec)| replay(p, spec))
            .collect()
    }))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::BODY_Y;
    use crate::sim::{simulate, RunOptions, Timing};

    #[test]
    fn a_manual_run_has_a_step_budget_in_proportion_to_its_length() {
        // Finite, so that a run whose steps collapse fails instead of running for hours.
        let budget = |duration_s| manual_options(1e-8, 0.0, None, duration_s).max_steps_per_hop;
        assert_eq!(budget(0.0), 1_000_000);
        assert_eq!(budget(3.0), 4_000_000);
        assert_eq!(budget(MAX_REPLAY_S), 86_401_000_000);
        // The densest sampling cuts a step at every sample: a tenth of the budget.
        assert!(budget(10.0) as f64 >= 10.0 * 1e5 * 10.0);
    }

    /// A closed-valve replay with no restarts is the drop test of the hop cycle.
    #[test]
    fn closed_replay_matches_the_drop_test() {
        let p = Params::default();
        let times: Vec<f64> = (0..=500).map(|k| k as f64 * 0.002).collect();
        let spec = ReplaySpec {
            initial_foot_height_m: 0.2,
            initial_stroke_m: None,
            initial_valve: Valve::Closed,
            valve_steps: vec![],
            restarts: vec![],
            sample_times_s: times.clone(),
            rtol: 1e-8,
        };
        let states = replay(&p, &spec).unwrap();
        assert_eq!(states.len(), times.len());
        let options = RunOptions {
            timing: Timing::Closed,
            initial_foot_height_m: 0.2,
            rtol: 1e-8,
            ..RunOptions::default()
        };
        let run = simulate(&p, options, 1, &[]).unwrap();
        let apex = run.hops[0];
        let k = (apex.apex_time_s / 0.002).round() as usize;
        // The sampled body height near the first bounce apex is within the parabola's drop over
        // one sample interval of the located apex.
        assert!(
            (states[k][BODY_Y] - apex.apex_body_height_m).abs() < 2e-5,
            "{:?}",
            states[k]
        );
    }

    /// Replays of a logged hop experiment: the log's own plant reproduces the encoder, the
    /// results do not depend on the thread count, and a bad schedule names its field.
    #[test]
    fn replays_reproduce_the_log_on_any_thread_count() {
        use crate::identify::{record_experiment, Experiment};
        use crate::sim::SensorModel;
        let plant = Params {
            ground_damping_n_s_m: 90.0,
            ..Params::default()
        };
        let log = record_experiment(
            &plant,
            &Experiment::Hops { controls: vec![0.13] },
            SensorModel::default(),
            2.0,
        )
        .unwrap();
        let code = |c: u8| match c {
            0 => Valve::Closed,
            1 => Valve::Supply,
            _ => Valve::Exhaust,
        };
        let valve_steps = (1..log.t_s.len())
            .filter(|&k| log.valve[k] != log.valve[k - 1])
            .map(|k| ValveStep {
                t_s: log.t_s[k],
                valve: code(log.valve[k]),
            })
            .collect();
        let mut spec = ReplaySpec {
            initial_foot_height_m: 0.0,
            initial_stroke_m: None,
            initial_valve: code(log.valve[0]),
            valve_steps,
            restarts: vec![],
            sample_times_s: log.t_s.clone(),
            rtol: 1e-8,
        };
        let sets = [plant.clone(), Params::default(), plant.clone()];
        let one = replay_many(&sets, &spec, 1).unwrap();
        let two = replay_many(&sets, &spec, 2).unwrap();
        assert_eq!(one, two);
        let model = crate::model::Model::new(&plant);
        let states = one[0].as_ref().unwrap();
        for (k, y) in states.iter().enumerate() {
            let stroke = model.stroke(&crate::model::State::from(*y));
            assert!((stroke - log.stroke_m[k]).abs() <= 0.5e-4 + 1e-9, "sample {k}");
        }
        assert_ne!(one[0], one[1], "another plant gives another response");
        let mut too_long = spec.clone();
        too_long.sample_times_s.push(1e9);
        assert!(too_long
            .validate()
            .unwrap_err()
            .to_string()
            .contains("at most 86400"));
        spec.sample_times_s.swap(3, 4);
        let err = replay(&plant, &spec).unwrap_err();
        assert!(err.to_string().contains("sample_times_s"), "{err}");
    }
}
