//! Experiments logged as a device logs them: a control loop at the sensor rate reads the
//! encoder, commands the valve on its ticks, and records the sensor readings and its command.

use crate::error::{HopperError, Result};
use crate::model::{Valve, BODY_Y};
use crate::params::Params;
use crate::sim::{Command, SensorModel, Sensors, Simulation};

use super::replay::{advance_through, manual_options};

/// What the logged run does.
#[derive(Debug, Clone, PartialEq)]
pub enum Experiment {
    /// The paper's drop test: valve closed, released at rest from `height_m` (foot height)
    /// with the leg hanging at full stroke.
    Drop { height_m: f64 },
    /// Open-loop hops from standing under stroke timing: in each stance the supply is commanded
    /// when the encoder stroke falls to the hop's control (m) or the compression ends above it,
    /// the exhaust at lift-off. One control per hop, the last repeating.
    Hops { controls: Vec<f64> },
}

/// One hop of an open-loop experiment as the loop saw it (times of its ticks).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LoggedHop {
    pub index: usize,
    pub control: f64,
    pub touchdown_time_s: f64,
    pub liftoff_time_s: f64,
}

/// The telemetry of an experiment: one row per tick (log format v1 columns), and its hops.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct ExperimentLog {
    pub t_s: Vec<f64>,
    /// Encoder reading (quantised).
    pub stroke_m: Vec<f64>,
    /// IR reading of the body height (noisy, low-passed).
    pub body_height_m: Vec<f64>,
    /// Commanded valve: 0 closed, 1 supply, 2 exhaust.
    pub valve: Vec<u8>,
    /// Index of the hop in progress at each tick.
    pub hop: Vec<u32>,
    pub hops: Vec<LoggedHop>,
}

/// The open-loop stroke-timing law on the loop's ticks.
struct OpenLoop {
    controls: Vec<f64>,
    hop: usize,
    in_stance: bool,
    supplied: bool,
    min_stroke_m: f64,
    resolution_m: f64,
}

impl OpenLoop {
    fn control(&self) -> f64 {
        self.controls[self.hop.min(self.controls.len() - 1)]
    }

    /// The command for this tick, if it changes, and whether a hop ended.
    fn tick(&mut self, t_s: f64, ground: bool, encoder_m: f64, log: &mut ExperimentLog) -> Option<Valve> {
        if ground && !self.in_stance {
            self.in_stance = true;
            self.supplied = false;
            self.min_stroke_m = f64::INFINITY;
            log.hops.push(LoggedHop {
                index: self.hop,
                control: self.control(),
                touchdown_time_s: t_s,
                liftoff_time_s: f64::NAN,
            });
        }
        if self.in_stance && !self.supplied {
            self.min_stroke_m = self.min_stroke_m.min(encoder_m);
            let bottomed = encoder_m > self.min_stroke_m + 1.5 * self.resolution_m.max(1e-5);
            if encoder_m <= self.control() || bottomed {
                self.supplied = true;
                return Some(Valve::Supply);
            }
        }
        if self.in_stance && self.supplied && !ground {
            self.in_stance = false;
            if let Some(last) = log.hops.last_mut() {
                last.liftoff_time_s = t_s;
            }
            self.hop += 1;
            return Some(Valve::Exhaust);
        }
        None
    }
}

/// The most rows a recorded log may hold (about 300 MB): an hour at 2.7 kHz.
pub const MAX_LOG_ROWS: usize = 10_000_000;

/// Runs `experiment` for `duration_s` with a loop at the sensor model's rate and returns its
/// log (at most [`MAX_LOG_ROWS`] rows).
pub fn record_experiment(
    params: &Params,
    experiment: &Experiment,
    sensors: SensorModel,
    duration_s: f64,
) -> Result<ExperimentLog> {
    sensors.validate()?;
    if !(duration_s.is_finite() && duration_s > 0.0 && duration_s <= 3600.0) {
        return Err(HopperError::invalid(
            "duration_s",
            format!("must lie in (0, 3600] s, got {duration_s}"),
        ));
    }
    let (options, valve, mut law) = match experiment {
        Experiment::Drop { height_m } => {
            if !(height_m.is_finite() && *height_m > 0.0) {
                return Err(HopperError::invalid(
                    "height_m",
                    format!("the drop height must be positive, got {height_m}"),
                ));
            }
            (
                manual_options(1e-8, *height_m, None, duration_s),
                Valve::Closed,
                None,
            )
        }
        Experiment::Hops { controls } => {
            if controls.is_empty() || controls.iter().any(|c| !c.is_finite()) {
                return Err(HopperError::invalid(
                    "controls",
                    "needs at least one control, all finite",
                ));
            }
            let law = OpenLoop {
                controls: controls.clone(),
                hop: 0,
                in_stance: false,
                supplied: false,
                min_stroke_m: f64::INFINITY,
                resolution_m: sensors.encoder_resolution_m,
            };
            (
                manual_options(1e-8, 0.0, None, duration_s),
                Valve::Exhaust,
                Some(law),
            )
        }
    };
    let mut sim = Simulation::new(params, options)?;
    sim.set_valve_now(valve)?;
    sim.begin_hop(f64::NAN)?;
    let mut meter = Sensors::new(sensors, sim.state()[BODY_Y]);
    let period_s = 1.0 / sensors.ir_rate_hz;
    let ticks = (duration_s * sensors.ir_rate_hz).floor() as usize + 1;
    if ticks > MAX_LOG_ROWS {
        // 3600 s at 1e5 Hz would be 3.6e8 rows, about 10 GB.
        return Err(HopperError::invalid(
            "duration_s",
            format!(
                "{duration_s} s at the sensors' {} Hz is {ticks} log rows, more than the \
                 {MAX_LOG_ROWS} a log may hold: record for less time or sample slower",
                sensors.ir_rate_hz
            ),
        ));
    }
    let mut log = ExperimentLog::default();
    let mut commanded = valve;
    for k in 0..ticks {
        let t = k as f64 * period_s;
        advance_through(&mut sim, t)?;
        let stroke = sim.model().stroke(&sim.state());
        if k > 0 {
            meter.sample(sim.state()[BODY_Y], stroke, false);
        }
        let encoder = meter.encoder_m(stroke);
        // The first row is the state the robot was left in (the physical valve has been in
        // the logged state for longer than its delay); the loop acts from the second tick on.
        if let Some(law) = law.as_mut().filter(|_| k > 0) {
            if let Some(next) = law.tick(t, sim.modes().ground, encoder, &mut log) {
                commanded = next;
                sim.command_valve(match next {
                    Valve::Supply => Command::Supply { duty: 1.0 },
                    Valve::Exhaust => Command::Exhaust,
                    Valve::Closed => Command::Close,
                })?;
            }
        }
        log.t_s.push(t);
        log.stroke_m.push(encoder);
        log.body_height_m.push(meter.reading_m());
        log.valve.push(commanded.code());
        log.hop.push(law.as_ref().map_or(0, |l| l.hop as u32));
    }
    Ok(log)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_log_too_long_to_hold_is_refused_before_any_step() {
        let fast = SensorModel {
            ir_rate_hz: 1e5,
            ..SensorModel::default()
        };
        let drop = Experiment::Drop { height_m: 0.3 };
        match record_experiment(&Params::default(), &drop, fast, 3600.0) {
            Err(HopperError::InvalidParameter { name, reason }) => {
                assert_eq!(name, "duration_s");
                assert!(reason.contains("360000001 log rows"), "{reason}");
            }
            other => panic!("expected a parameter error, got {other:?}"),
        }
    }

    #[test]
    fn open_loop_hops_alternate_supply_and_exhaust() {
        let p = Params::default();
        let log = record_experiment(
            &p,
            &Experiment::Hops { controls: vec![0.13] },
            SensorModel::default(),
            3.0,
        )
        .unwrap();
        assert_eq!(log.t_s.len(), 1501);
        assert!(log.hops.len() >= 3, "{:?}", log.hops);
        // The loop starts exhausted, then commands supply in each stance and exhaust at each
        // lift-off: the changes are exactly supply, exhaust, supply, exhaust, ...
        assert_eq!(log.valve[0], Valve::Exhaust.code());
        let changes: Vec<(f64, u8)> = log
            .valve
            .windows(2)
            .zip(&log.t_s[1..])
            .filter(|(w, _)| w[0] != w[1])
            .map(|(w, &t)| (t, w[1]))
            .collect();
        let codes: Vec<u8> = changes.iter().map(|&(_, c)| c).collect();
        let expected: Vec<u8> = (0..codes.len())
            .map(|i| if i % 2 == 0 { Valve::Supply } else { Valve::Exhaust }.code())
            .collect();
        assert_eq!(codes, expected);
        // One supply per hop and one exhaust per completed hop, the exhaust on its lift-off tick.
        let liftoffs: Vec<f64> = log
            .hops
            .iter()
            .map(|h| h.liftoff_time_s)
            .filter(|t| t.is_finite())
            .collect();
        assert!(liftoffs.len() >= 3, "{:?}", log.hops);
        let exhausts: Vec<f64> = changes
            .iter()
            .filter(|&&(_, c)| c == Valve::Exhaust.code())
            .map(|&(t, _)| t)
            .collect();
        assert_eq!(exhausts, liftoffs);
        for (hop, &(t, _)) in log.hops.iter().zip(changes.iter().step_by(2)) {
            assert!(
                t >= hop.touchdown_time_s && (hop.liftoff_time_s.is_nan() || t < hop.liftoff_time_s),
                "{hop:?} supply at {t}"
            );
        }
        let apex = log
            .body_height_m
            .iter()
            .cloned()
            .fold(f64::NEG_INFINITY, f64::max);
        assert!(
            apex > p.body_cog_offset_m + p.stroke_m + 0.05,
            "no hop: apex body {apex}"
        );
    }
}
