//! The valve driver: commands take effect after the actuation delay; PWM edges while supplying.

use crate::model::Valve;

/// What the controller asks the valve to do.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Command {
    /// Pressurise with PWM at the given duty cycle (1 = continuously open).
    Supply { duty: f64 },
    /// Connect the chamber to the atmosphere.
    Exhaust,
    /// Seal the chamber.
    Close,
}

#[derive(Debug, Clone, Copy)]
struct Pwm {
    start_s: f64,
    duty: f64,
    cycle: u64,
    on: bool,
}

const MAX_PENDING: usize = 8;

/// Delayed commands and PWM timing; the physical valve state is [`ValveDriver::state`].
#[derive(Debug, Clone)]
pub struct ValveDriver {
    delay_s: f64,
    period_s: f64,
    off_state: Valve,
    pending: [(f64, Command); MAX_PENDING],
    pending_len: usize,
    pwm: Option<Pwm>,
    state: Valve,
    /// The last command and when it was issued (the output pin of a controller's valve driver).
    last_command: Option<(f64, Command)>,
}

impl ValveDriver {
    pub fn new(initial: Valve, delay_s: f64, pwm_frequency_hz: f64, off_state: Valve) -> Self {
        ValveDriver {
            delay_s,
            period_s: 1.0 / pwm_frequency_hz,
            off_state,
            pending: [(f64::INFINITY, Command::Close); MAX_PENDING],
            pending_len: 0,
            pwm: None,
            state: initial,
            last_command: None,
        }
    }

    /// The state the controller commands at `t_s` (PWM included): what its output pin says,
    /// which the valve follows a delay later. Before any command, the physical state.
    pub fn commanded_at(&self, t_s: f64) -> Valve {
        match self.last_command {
            None => self.state,
            Some((_, Command::Exhaust)) => Valve::Exhaust,
            Some((_, Command::Close)) => Valve::Closed,
            Some((_, Command::Supply { duty })) if duty >= 1.0 => Valve::Supply,
            Some((_, Command::Supply { duty })) if duty <= 0.0 => self.off_state,
            Some((at, Command::Supply { duty })) => {
                // The same arithmetic as `next_pin_edge_s`: at an edge it names, the pin has
                // changed.
                let n = self.pin_cycle(at, t_s);
                if t_s < at + (n + duty) * self.period_s {
                    Valve::Supply
                } else {
                    self.off_state
                }
            }
        }
    }

    /// The PWM period of the pin that `t_s` lies in, counted from the command at `at_s`: the
    /// `n` with `at + n T <= t_s < at + (n + 1) T`, as those sums round.
    fn pin_cycle(&self, at_s: f64, t_s: f64) -> f64 {
        let period = self.period_s;
        let mut n = ((t_s - at_s) / period).floor().max(0.0);
        if at_s + n * period > t_s && n > 0.0 {
            n -= 1.0;
        }
        if at_s + (n + 1.0) * period <= t_s {
            n += 1.0;
        }
        n
    }

    /// The first change of the commanded state after `t_s` (the PWM edges of the controller's
    /// output pin; infinite when it does not toggle): where a device's log samples the pin.
    pub fn next_pin_edge_s(&self, t_s: f64) -> f64 {
        match self.last_command {
            Some((at, Command::Supply { duty })) if duty > 0.0 && duty < 1.0 => {
                let n = self.pin_cycle(at, t_s);
                let off = at + (n + duty) * self.period_s;
                if off > t_s {
                    off
                } else {
                    at + (n + 1.0) * self.period_s
                }
            }
            _ => f64::INFINITY,
        }
    }

    /// The physical valve state now.
    pub fn state(&self) -> Valve {
        self.state
    }

    /// Sets the physical state at once, dropping pending commands and PWM.
    pub fn set_now(&mut self, state: Valve) {
        self.last_command = None;
        self.pending_len = 0;
        self.pwm = None;
        self.state = state;
    }

    /// Issues a command at time `t_s`; it acts at `t_s + delay`. Returns whether the valve
    /// state changed immediately (zero delay).
    pub fn command(&mut self, t_s: f64, command: Command) -> bool {
        self.last_command = Some((t_s, command));
        if self.delay_s == 0.0 {
            let before = self.state;
            self.apply(t_s, command);
            return before != self.state;
        }
        if self.pending_len == MAX_PENDING {
            // Older commands are superseded by the newest ones: drop the oldest.
            self.pending.copy_within(1.., 0);
            self.pending_len -= 1;
        }
        self.pending[self.pending_len] = (t_s + self.delay_s, command);
        self.pending_len += 1;
        false
    }

    fn next_pwm_edge(&self) -> f64 {
        match self.pwm {
            None => f64::INFINITY,
            Some(p) if p.on => p.start_s + (p.cycle as f64 + p.duty) * self.period_s,
            Some(p) => p.start_s + (p.cycle as f64 + 1.0) * self.period_s,
        }
    }

    /// Time of the next change of the physical state (infinite if none is scheduled).
    pub fn next_event_s(&self) -> f64 {
        let pending = if self.pending_len > 0 {
            self.pending[0].0
        } else {
            f64::INFINITY
        };
        pending.min(self.next_pwm_edge())
    }

    /// Applies every scheduled change due at or before `t_s`; returns whether the state changed.
    pub fn advance(&mut self, t_s: f64) -> bool {
        let before = self.state;
        loop {
            let pending = if self.pending_len > 0 {
                self.pending[0].0
            } else {
                f64::INFINITY
            };
            let edge = self.next_pwm_edge();
            if pending <= t_s && pending <= edge {
                let (at, command) = self.pending[0];
                self.pending.copy_within(1..self.pending_len, 0);
                self.pending_len -= 1;
                self.apply(at, command);
            } else if edge <= t_s {
                if let Some(p) = self.pwm.as_mut() {
                    if p.on {
                        p.on = false;
                        self.state = self.off_state;
                    } else {
                        p.on = true;
                        p.cycle += 1;
                        self.state = Valve::Supply;
                    }
                }
            } else {
                break;
            }
        }
        before != self.state
    }

    fn apply(&mut self, at_s: f64, command: Command) {
        match command {
            Command::Supply { duty } if duty >= 1.0 => {
                self.pwm = None;
                self.state = Valve::Supply;
            }
            Command::Supply { duty } if duty <= 0.0 => {
                self.pwm = None;
                self.state = self.off_state;
            }
            Command::Supply { duty } => {
                self.pwm = Some(Pwm {
                    start_s: at_s,
                    duty,
                    cycle: 0,
                    on: true,
                });
                self.state = Valve::Supply;
            }
            Command::Exhaust => {
                self.pwm = None;
                self.state = Valve::Exhaust;
            }
            Command::Close => {
                self.pwm = None;
                self.state = Valve::Closed;
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_commanded_state_leads_the_valve_by_the_delay() {
        let mut v = ValveDriver::new(Valve::Exhaust, 0.01, 50.0, Valve::Exhaust);
        assert_eq!(v.commanded_at(0.5), Valve::Exhaust);
        v.command(1.0, Command::Supply { duty: 0.25 });
        for k in 0..200 {
            let t = 1.0 + k as f64 * 0.0003 + 1e-6;
            v.advance(t + 0.01);
            assert_eq!(v.commanded_at(t), v.state(), "at {t}");
        }
        v.command(1.1, Command::Exhaust);
        assert_eq!(v.commanded_at(1.1), Valve::Exhaust);
    }

    #[test]
    fn a_full_queue_of_delayed_commands_drops_the_oldest() {
        // Nine commands within the 1 s delay, eight slots: the first (Close at 0) is dropped.
        let mut v = ValveDriver::new(Valve::Supply, 1.0, 50.0, Valve::Exhaust);
        v.command(0.0, Command::Close);
        for k in 1..8 {
            v.command(k as f64 * 0.01, Command::Exhaust);
        }
        v.command(0.08, Command::Close);
        v.advance(1.0);
        assert_eq!(v.state(), Valve::Supply);
        v.advance(1.075);
        assert_eq!(v.state(), Valve::Exhaust);
        v.advance(1.2);
        assert_eq!(v.state(), Valve::Closed);
    }

    #[test]
    fn the_pin_changes_at_the_edges_it_names() {
        let mut v = ValveDriver::new(Valve::Exhaust, 0.01, 50.0, Valve::Exhaust);
        assert_eq!(v.next_pin_edge_s(0.0), f64::INFINITY);
        v.command(0.3, Command::Supply { duty: 0.3 });
        let mut t = 0.3;
        let mut expected = Valve::Supply;
        for k in 0..500 {
            let edge = v.next_pin_edge_s(t);
            assert!(edge > t, "edge {k} at {edge} after {t}");
            assert_eq!(v.commanded_at(t), expected, "before edge {k}");
            expected = if expected == Valve::Supply {
                Valve::Exhaust
            } else {
                Valve::Supply
            };
            assert_eq!(v.commanded_at(edge), expected, "at edge {k} ({edge})");
            let cycle = (k / 2) as f64;
            let want = 0.3 + (cycle + if k % 2 == 0 { 0.3 } else { 1.0 }) * 0.02;
            assert!((edge - want).abs() < 1e-12, "{edge} {want}");
            t = edge;
        }
        v.command(t, Command::Supply { duty: 1.0 });
        assert_eq!(v.next_pin_edge_s(t), f64::INFINITY);
    }

    #[test]
    fn delay_and_pwm_edges() {
        let mut v = ValveDriver::new(Valve::Exhaust, 0.01, 50.0, Valve::Exhaust);
        assert!(!v.command(1.0, Command::Supply { duty: 0.25 }));
        assert_eq!(v.next_event_s(), 1.01);
        assert!(v.advance(1.01));
        assert_eq!(v.state(), Valve::Supply);
        let off = v.next_event_s();
        assert!((off - (1.01 + 0.25 * 0.02)).abs() < 1e-15);
        v.advance(off);
        assert_eq!(v.state(), Valve::Exhaust);
        let on = v.next_event_s();
        assert!((on - 1.03).abs() < 1e-12);
        v.advance(on);
        assert_eq!(v.state(), Valve::Supply);
        v.command(1.035, Command::Exhaust);
        v.advance(1.045);
        assert_eq!(v.state(), Valve::Exhaust);
        assert_eq!(v.next_event_s(), f64::INFINITY);
    }
}
