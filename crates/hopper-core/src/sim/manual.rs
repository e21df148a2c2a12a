//! Driving a simulation from outside: valve commands issued by the caller, the motion reset to
//! measured values, and the state taken at requested output times (replay of logged runs).

use crate::error::{HopperError, Result, Shown};
use crate::model::{State, Valve, PRESSURE, STATE_LEN};

use super::{Command, Simulation};

/// States taken at requested times from the dense output (see [`Simulation::set_probe_times`]).
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Probe {
    times_s: Vec<f64>,
    /// One state per output time taken so far, in time order.
    pub states: Vec<[f64; STATE_LEN]>,
}

impl Probe {
    /// The requested output times (s).
    pub fn times_s(&self) -> &[f64] {
        &self.times_s
    }

    fn next_time_s(&self) -> Option<f64> {
        self.times_s.get(self.states.len()).copied()
    }
}

impl Simulation {
    /// Issues a valve command now; it acts `valve_delay_s` later, as the hop cycle's own
    /// commands do. With [`super::Timing::Closed`] the hop cycle commands nothing, so the valve
    /// is entirely the caller's (replay of logged valve commands, a device's control loop).
    pub fn command_valve(&mut self, command: Command) -> Result<()> {
        if let Command::Supply { duty } = command {
            if !(0.0..=1.0).contains(&duty) {
                return Err(HopperError::invalid(
                    "duty",
                    format!("must lie in [0, 1], got {}", Shown(duty)),
                ));
            }
        }
        let changed = self.valve.command(self.t, command);
        if self.stop_on_command {
            self.next_pin_edge_s = self.valve.next_pin_edge_s(self.t);
        }
        if changed {
            self.modes.valve = self.valve.state();
            self.count_event()?;
            self.discrete_update()?;
            self.record_point();
        }
        Ok(())
    }

    /// Sets the physical valve state now, without delay, dropping pending commands and PWM
    /// (the valve's state at the start of a logged run).
    pub fn set_valve_now(&mut self, valve: Valve) -> Result<()> {
        self.valve.set_now(valve);
        self.next_pin_edge_s = f64::INFINITY;
        if self.modes.valve != valve {
            self.modes.valve = valve;
            self.discrete_update()?;
            self.record_point();
        }
        Ok(())
    }

    /// Makes [`Simulation::advance`] return [`super::Stop::Command`] right after each valve
    /// command of the hop cycle (the supply at its trigger, the exhaust after lift-off) and at
    /// each PWM edge of the commanded valve, at its time: a device's loop samples there, so its
    /// log shows each change of its output when it happened rather than at the next sample.
    /// The run's numbers are the same either way, bit for bit, at duty 1; with PWM below it the
    /// steps end on the output's edges, which moves them within the tolerance.
    pub fn set_stop_on_command(&mut self, on: bool) {
        self.stop_on_command = on;
        self.command_issued = false;
        self.next_pin_edge_s = if on {
            self.valve.next_pin_edge_s(self.t)
        } else {
            f64::INFINITY
        };
    }

    /// Replaces the control of the hop in progress, as a device applies a command that arrives
    /// during the descent: clamped to the actuator limits as in [`Simulation::begin_hop`], and
    /// returned. `None` once the hop has touched down (or began on the ground): the hop cycle may
    /// already use its control, so the caller keeps the command for the next hop.
    pub fn set_control(&mut self, control: f64) -> Result<Option<f64>> {
        let control = self.options.clamp_control(&self.model.params, control)?;
        if self.hop.touched_down || self.hop.supply_commanded {
            return Ok(None);
        }
        self.use_control(control);
        Ok(Some(control))
    }

    /// Replaces the positions and velocities (foot height, foot velocity, body height, body
    /// velocity) by `motion`, keeping the time, the chamber pressure and the valve; the modes
    /// are made consistent with the new state. Used to restart each hop of a replay from the
    /// measured state (multiple shooting).
    pub fn reset_motion(&mut self, motion: [f64; 4]) -> Result<()> {
        if let Some(v) = motion.iter().find(|v| !v.is_finite()) {
            return Err(HopperError::invalid("motion", format!("must be finite, got {v}")));
        }
        let mut y: [f64; STATE_LEN] = self.y.into();
        y[..4].copy_from_slice(&motion);
        let mut y = State::from(y);
        self.modes = self.model.consistent_modes(&mut y, self.modes.valve);
        self.y = y;
        self.check_state()?;
        self.solver.reset_history();
        self.hop.touched_down |= self.modes.ground;
        self.hop.apex_armed = !self.modes.ground && self.model.com_velocity(&self.y) > 0.0;
        self.discrete_update()?;
        self.record_point();
        Ok(())
    }

    /// Requests the state at `times_s` (sorted, none before the current time); the states are
    /// taken from the dense output as the integration passes them ([`Simulation::take_probe`]).
    pub fn set_probe_times(&mut self, times_s: Vec<f64>) -> Result<()> {
        if times_s.iter().any(|t| !t.is_finite()) || times_s.windows(2).any(|w| w[1] < w[0]) {
            return Err(HopperError::invalid("times_s", "must be finite and sorted"));
        }
        if times_s.first().is_some_and(|&t0| t0 < self.t) {
            return Err(HopperError::invalid(
                "times_s",
                format!("{} s lies before the current time {} s", times_s[0], self.t),
            ));
        }
        let mut probe = Probe {
            times_s,
            states: Vec::new(),
        };
        while probe.next_time_s() == Some(self.t) {
            probe.states.push(self.y.into());
        }
        self.probe = Some(probe);
        Ok(())
    }

    /// The probe with the states taken so far (None if no times were requested); stops probing.
    pub fn take_probe(&mut self) -> Option<Probe> {
        self.probe.take()
    }

    /// The filtered IR reading of the body height (m) of the last sensor sample, if the run has
    /// a sensor model.
    pub fn ir_reading_m(&self) -> Option<f64> {
        self.sensors.as_ref().map(|s| s.reading_m())
    }

    /// Chamber pressure now (Pa).
    pub fn pressure_pa(&self) -> f64 {
        self.y[PRESSURE]
    }

    /// Takes the probe's outputs due at or before the current time from the current state.
    pub(super) fn probe_now(&mut self) {
        let Some(probe) = self.probe.as_mut() else {
            return;
        };
        while probe.next_time_s().is_some_and(|t| t <= self.t) {
            probe.states.push(self.y.into());
        }
    }

    /// Takes the probe's outputs due in `(t0, t_end]` of a step from the dense output.
    pub(super) fn sample_probe(&mut self, dense: &crate::solver::Dense, t_end: f64) {
        let Some(probe) = self.probe.as_mut() else {
            return;
        };
        while let Some(t) = probe.next_time_s().filter(|t| *t <= t_end) {
            let theta = ((t - dense.t0) / dense.h).clamp(0.0, 1.0);
            probe.states.push(dense.at_fraction(theta).into());
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::{BODY_Y, FOOT_Y};
    use crate::params::Params;
    use crate::sim::{RunOptions, Stop, Timing};

    fn manual(height_m: f64) -> Simulation {
        let options = RunOptions {
            timing: Timing::Closed,
            initial_foot_height_m: height_m,
            hop_timeout_s: 1e9,
            ..RunOptions::default()
        };
        let mut sim = Simulation::new(&Params::default(), options).unwrap();
        sim.begin_hop(f64::NAN).unwrap();
        sim
    }

    fn advance(sim: &mut Simulation, t_s: f64) {
        while !matches!(sim.advance(t_s, None).unwrap(), Stop::Time) {
            sim.begin_hop(f64::NAN).unwrap();
        }
    }

    #[test]
    fn a_supply_duty_outside_zero_to_one_is_refused_and_changes_nothing() {
        let mut sim = manual(0.0);
        let before = (sim.modes().valve, sim.commanded_valve());
        for duty in [f64::NAN, -0.1, 1.5, f64::INFINITY] {
            match sim.command_valve(Command::Supply { duty }) {
                Err(HopperError::InvalidParameter { name, .. }) => assert_eq!(name, "duty"),
                other => panic!("duty {duty}: expected a parameter error, got {other:?}"),
            }
        }
        advance(&mut sim, 0.1);
        assert_eq!((sim.modes().valve, sim.commanded_valve()), before);
    }

    #[test]
    fn a_second_run_records_its_own_trajectory() {
        use crate::sim::FixedControls;
        let options = RunOptions {
            record: true,
            ..RunOptions::default()
        };
        let mut sim = Simulation::new(&Params::default(), options).unwrap();
        let first = sim.run(2, &mut FixedControls(vec![0.13]), None).unwrap();
        let second = sim.run(2, &mut FixedControls(vec![0.13]), None).unwrap();
        let (a, b) = (first.trajectory.unwrap(), second.trajectory.unwrap());
        // It starts at the apex where the first ended, and the first ends there.
        assert_eq!(b.time_s[0], *a.time_s.last().unwrap());
        assert_eq!(b.time_s[0], first.final_time_s);
        assert_eq!(second.hops[0].index, 2);
    }

    /// Integrates to the apex of the hop in progress.
    fn to_apex(sim: &mut Simulation) -> crate::sim::HopRecord {
        match sim.advance(f64::INFINITY, None).unwrap() {
            Stop::Hop(record) => record,
            other => panic!("no apex: {other:?}"),
        }
    }

    #[test]
    fn a_control_set_during_the_descent_is_the_hops_and_one_after_the_touchdown_waits() {
        use crate::sim::ControlVariable;
        for variable in [ControlVariable::Stroke, ControlVariable::Duty] {
            let (first, second) = match variable {
                ControlVariable::Stroke => (0.145, 0.125),
                ControlVariable::Duty => (0.6, 1.0),
            };
            let options = RunOptions {
                timing: Timing::Stroke,
                control_variable: Some(variable),
                ..RunOptions::default()
            };
            let run = |late_control: Option<f64>| {
                let mut sim = Simulation::new(&Params::default(), options.clone()).unwrap();
                assert_eq!(sim.begin_hop(first).unwrap(), first);
                assert_eq!(
                    sim.set_control(second).unwrap(),
                    None,
                    "the hop from rest began on the ground"
                );
                let hop0 = to_apex(&mut sim);
                sim.begin_hop(first).unwrap();
                // 50 ms into the descent: the new control replaces the first one.
                assert!(matches!(
                    sim.advance(hop0.apex_time_s + 0.05, None).unwrap(),
                    Stop::Time
                ));
                assert!(
                    matches!(sim.set_control(f64::NAN), Err(HopperError::InvalidParameter { ref name, .. }) if name == "control")
                );
                if let Some(control) = late_control {
                    assert_eq!(sim.set_control(control).unwrap(), Some(control));
                }
                let hop1 = to_apex(&mut sim);
                // After the touchdown the control may be in use: it is kept for the next hop.
                sim.begin_hop(first).unwrap();
                assert!(matches!(
                    sim.advance(hop1.apex_time_s + 0.3, None).unwrap(),
                    Stop::Time
                ));
                assert!(sim.modes().ground || sim.hop.touched_down);
                assert_eq!(sim.set_control(second).unwrap(), None);
                hop1
            };
            let set_late = run(Some(second));
            let fixed = run(None);
            assert_eq!(set_late.control, second);
            assert_eq!(fixed.control, first);
            assert!(
                (set_late.apex_foot_height_m - fixed.apex_foot_height_m).abs() > 1e-3,
                "{variable:?}: the control set in the descent changed nothing"
            );
            // The same as a hop begun with it at the apex.
            let mut direct = Simulation::new(&Params::default(), options.clone()).unwrap();
            direct.begin_hop(first).unwrap();
            to_apex(&mut direct);
            direct.begin_hop(second).unwrap();
            let reference = to_apex(&mut direct);
            assert!(
                (set_late.apex_foot_height_m - reference.apex_foot_height_m).abs() < 1e-6,
                "{variable:?}: {} against {}",
                set_late.apex_foot_height_m,
                reference.apex_foot_height_m
            );
        }
    }

    #[test]
    fn commands_act_after_the_valve_delay() {
        let mut sim = manual(0.0);
        let delay = sim.model().params.valve_delay_s;
        sim.set_valve_now(Valve::Exhaust).unwrap();
        advance(&mut sim, 0.1);
        sim.command_valve(Command::Supply { duty: 1.0 }).unwrap();
        advance(&mut sim, 0.1 + 0.5 * delay);
        assert_eq!(sim.modes().valve, Valve::Exhaust);
        advance(&mut sim, 0.1 + 1.5 * delay);
        assert_eq!(sim.modes().valve, Valve::Supply);
        assert!(sim.pressure_pa() > sim.model().params.atmospheric_pressure_pa);
    }

    #[test]
    fn a_motion_reset_keeps_time_and_pressure_and_makes_the_modes_consistent() {
        let mut sim = manual(0.0);
        advance(&mut sim, 0.05);
        assert!(sim.modes().ground);
        let (t, p) = (sim.time_s(), sim.pressure_pa());
        let offset = sim.model().params.body_cog_offset_m;
        sim.reset_motion([0.2, 0.0, 0.2 + offset + 0.1, 0.0]).unwrap();
        assert_eq!((sim.time_s(), sim.pressure_pa()), (t, p));
        assert!(!sim.modes().ground, "the foot is 0.2 m up");
        advance(&mut sim, 0.1);
        let fall = 0.5 * sim.model().params.gravity_m_s2 * 0.05f64.powi(2);
        assert!(
            (sim.state()[FOOT_Y] - (0.2 - fall)).abs() < 1e-6,
            "{:?}",
            sim.state()
        );
        assert!(sim.reset_motion([f64::NAN, 0.0, 0.0, 0.0]).is_err());
    }

    #[test]
    fn the_probe_takes_the_state_at_each_requested_time() {
        let mut sim = manual(0.3);
        let times: Vec<f64> = (0..=50).map(|k| k as f64 * 0.004).collect();
        sim.set_probe_times(times.clone()).unwrap();
        advance(&mut sim, 0.2);
        let probe = sim.take_probe().unwrap();
        assert_eq!(probe.states.len(), times.len());
        let body0 = probe.states[0][BODY_Y];
        let g = sim.model().params.gravity_m_s2;
        for (t, y) in times.iter().zip(&probe.states) {
            // Free fall until the foot lands (about 0.247 s from 0.3 m).
            assert!(
                (y[BODY_Y] - (body0 - 0.5 * g * t * t)).abs() < 1e-7,
                "t = {t}: {y:?}"
            );
        }
        assert!(
            sim.set_probe_times(vec![0.1]).is_err(),
            "a time before now is refused"
        );
        assert!(
            sim.set_probe_times(vec![0.3, 0.25]).is_err(),
            "unsorted times are refused"
        );
    }

    #[test]
    fn command_stops_fall_on_the_hop_cycle_commands_and_change_no_number() {
        for timing in [Timing::Stroke, Timing::Touchdown] {
            let options = RunOptions {
                timing,
                ..RunOptions::default()
            };
            let control = if timing == Timing::Stroke { 0.14 } else { 1.0 };
            let mut plain = Simulation::new(&Params::default(), options.clone()).unwrap();
            let mut stopping = Simulation::new(&Params::default(), options).unwrap();
            stopping.set_stop_on_command(true);
            for _ in 0..4 {
                plain.begin_hop(control).unwrap();
                stopping.begin_hop(control).unwrap();
                let expected = to_apex(&mut plain);
                let mut stops = Vec::new();
                let record = loop {
                    match stopping.advance(f64::INFINITY, None).unwrap() {
                        Stop::Command => stops.push((stopping.time_s(), stopping.commanded_valve())),
                        Stop::Hop(record) => break record,
                        other => panic!("{other:?}"),
                    }
                };
                // Bit for bit: a stop leaves the state and the step size as they were (compared
                // as text: the open-loop set-point is NaN).
                assert_eq!(format!("{record:?}"), format!("{expected:?}"), "{timing:?}");
                let mut wanted = vec![(record.exhaust_time_s, Valve::Exhaust)];
                if record.index > 0 {
                    // Standing, the first supply is begin_hop's own (the caller's).
                    wanted.insert(0, (record.pressurise_time_s, Valve::Supply));
                }
                assert_eq!(stops, wanted, "{timing:?} hop {}", record.index);
            }
        }
        // Without the option no stop is made, and a command issued by begin_hop is never one.
        let mut sim = Simulation::new(&Params::default(), RunOptions::default()).unwrap();
        sim.begin_hop(0.14).unwrap();
        assert!(matches!(sim.advance(f64::INFINITY, None).unwrap(), Stop::Hop(_)));
    }

    #[test]
    fn command_stops_fall_on_each_pwm_edge_of_the_commanded_valve() {
        use crate::sim::ControlVariable;
        let options = RunOptions {
            timing: Timing::Stroke,
            control_variable: Some(ControlVariable::Duty),
            ..RunOptions::default()
        };
        let mut plain = Simulation::new(&Params::default(), options.clone()).unwrap();
        let mut stopping = Simulation::new(&Params::default(), options).unwrap();
        stopping.set_stop_on_command(true);
        for _ in 0..3 {
            plain.begin_hop(0.55).unwrap();
            stopping.begin_hop(0.55).unwrap();
            let expected = to_apex(&mut plain);
            let mut pin = stopping.commanded_valve();
            let mut stops = 0;
            let mut unchanged = Vec::new();
            let record = loop {
                match stopping.advance(f64::INFINITY, None).unwrap() {
                    Stop::Command => {
                        if stopping.commanded_valve() == pin {
                            unchanged.push(stopping.time_s());
                        }
                        pin = stopping.commanded_valve();
                        stops += 1;
                    }
                    Stop::Hop(record) => break record,
                    other => panic!("{other:?}"),
                }
            };
            // Each stop is a change of the output, but the exhaust command in an off phase.
            assert!(
                unchanged.iter().all(|&t| t == record.exhaust_time_s),
                "{unchanged:?}"
            );
            // 20 ms periods at duty 0.55 from the supply to the exhaust command, then the exhaust.
            let pressurised = record.exhaust_time_s - record.pressurise_time_s;
            let edges = (pressurised / 0.02 * 2.0).floor();
            assert!(
                (stops as f64 - edges).abs() <= 2.0,
                "{stops} stops, {edges} edges"
            );
            assert!((record.apex_foot_height_m - expected.apex_foot_height_m).abs() < 1e-5);
            // Within the tolerance (the apex time is a zero of the velocity, whose error scale
            // is loose: 10 m/s times rtol): 8e-6 to 1e-5 s measured.
            let dt = (record.apex_time_s - expected.apex_time_s).abs();
            assert!(dt < 3e-5, "apex {dt}");
        }
    }
}
