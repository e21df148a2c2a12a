//! The P, PD (eq 20) and PID (eq 17, corrected) laws on the per-hop control, with clamping and anti-windup.

use super::schedule::Schedule;
use crate::error::{HopperError, Result, Shown};
use crate::params::Params;
use crate::sim::{Controller, HopRecord, RunOptions};

/// How the PID's integral is kept from winding up while the control saturates.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Windup {
    /// Integrate always (for comparison: overshoots after saturation).
    None,
    /// Conditional integration: the error is not integrated on a hop whose unclamped control
    /// lies beyond a limit in the direction the error pushes.
    Clamp,
}

/// A control law. `e_i = H_d - H_i` is the error of the hop that just ended and `s` the sign
/// of the plant gain (+1 when a larger control raises the apex, as for the duty cycle; -1 when
/// it lowers it, as for the pressurisation stroke on its operating branch). Derivative terms
/// act on the measurement, `d_i = -(H_i - H_{i-1})`, which equals `e_i - e_{i-1}` while the
/// set-point is constant and does not kick at a set-point step.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Law {
    /// The paper's stroke law (eq 20), incremental: `u_{i+1} = u_i + s (K_P e_i + K_D d_i)`.
    /// The printed `x_{i+1} = x_i - K_P (H_d - H_i) + K_D (H_i - H_{i-1})` is this law with
    /// `s = -1`. With `K_D = 0` it is the paper's "P" controller; in incremental form it acts
    /// as an integrator, so it has no steady-state error.
    Incremental { kp: f64, kd: f64 },
    /// Positional PID (eq 17 corrected): `u_{i+1} = u_0 + s (K_P e_i + K_I sum_j e_j + K_D d_i)`.
    /// The printed law adds an integral sum to an incremental form, which integrates twice and
    /// winds up; the positional form with anti-windup is the standard reading.
    Pid {
        kp: f64,
        ki: f64,
        kd: f64,
        windup: Windup,
    },
}

impl Law {
    fn validate(&self) -> Result<()> {
        let gains: &[(&str, f64)] = match self {
            Law::Incremental { kp, kd } => &[("kp", *kp), ("kd", *kd)],
            Law::Pid { kp, ki, kd, .. } => &[("kp", *kp), ("ki", *ki), ("kd", *kd)],
        };
        check_gains(gains)
    }
}

/// Every gain finite and >= 0 (the sign convention is separate).
pub(super) fn check_gains(gains: &[(&str, f64)]) -> Result<()> {
    for &(name, gain) in gains {
        if !(gain.is_finite() && gain >= 0.0) {
            return Err(HopperError::invalid(
                name,
                format!(
                    "a gain must be finite and >= 0 (the sign convention is separate), got {}",
                    Shown(gain)
                ),
            ));
        }
    }
    Ok(())
}

/// Checks a controller's plant sign (+1 or -1) and actuator limits; returns its first control
/// clamped to them.
pub(super) fn check_actuator(sign: f64, initial_control: f64, limits: (f64, f64)) -> Result<f64> {
    if sign != 1.0 && sign != -1.0 {
        return Err(HopperError::invalid(
            "sign",
            format!("must be +1 or -1, got {}", Shown(sign)),
        ));
    }
    let (lo, hi) = limits;
    if !(lo.is_finite() && hi.is_finite() && lo <= hi) {
        return Err(HopperError::invalid(
            "limits",
            format!("need finite lo <= hi, got ({}, {})", Shown(lo), Shown(hi)),
        ));
    }
    if !initial_control.is_finite() {
        return Err(HopperError::invalid(
            "initial_control",
            format!("must be finite, got {}", Shown(initial_control)),
        ));
    }
    Ok(initial_control.clamp(lo, hi))
}

/// A built-in hop-to-hop controller: a law, a set-point schedule and the actuator limits.
/// It runs inside the core, so closed-loop sweeps keep the simulator's speed.
#[derive(Debug, Clone, PartialEq)]
pub struct HopController {
    law: Law,
    schedule: Schedule,
    sign: f64,
    initial_control: f64,
    limits: (f64, f64),
    control: f64,
    last_height: Option<f64>,
    integral: f64,
}

impl HopController {
    /// A controller starting from `initial_control` (the first hop's control), clamped to
    /// `limits`; `sign` is +1 or -1 (see [`Law`]).
    /// The controller a run of `options` on `params` takes, as Python builds it: the sign and
    /// the limits of the run's control variable (stroke or duty cycle), starting from
    /// `initial_control` or, if `None`, the middle of the limits.
    pub fn for_run(
        law: Law,
        schedule: Schedule,
        params: &Params,
        options: &RunOptions,
        initial_control: Option<f64>,
    ) -> Result<Self> {
        let variable = options.variable();
        let limits = variable.limits(params);
        let initial = initial_control.unwrap_or(0.5 * (limits.0 + limits.1));
        HopController::new(law, schedule, variable.plant_sign(), initial, limits)
    }

    pub fn new(
        law: Law,
        schedule: Schedule,
        sign: f64,
        initial_control: f64,
        limits: (f64, f64),
    ) -> Result<Self> {
        law.validate()?;
        let initial_control = check_actuator(sign, initial_control, limits)?;
        Ok(HopController {
            law,
            schedule,
            sign,
            initial_control,
            limits,
            control: initial_control,
            last_height: None,
            integral: 0.0,
        })
    }

    /// The law's integral state (sum of errors), for inspection.
    pub fn integral(&self) -> f64 {
        self.integral
    }

    fn update(&mut self, setpoint: f64, height: f64) -> f64 {
        let (lo, hi) = self.limits;
        let error = setpoint - height;
        let derivative = self.last_height.map_or(0.0, |previous| -(height - previous));
        self.last_height = Some(height);
        let s = self.sign;
        let raw = match self.law {
            Law::Incremental { kp, kd } => self.control + s * (kp * error + kd * derivative),
            Law::Pid { kp, ki, kd, windup } => {
                let candidate = self.integral + error;
                let unclamped = self.initial_control + s * (kp * error + ki * candidate + kd * derivative);
                let pushes_beyond =
                    (unclamped > hi && s * error > 0.0) || (unclamped < lo && s * error < 0.0);
                if windup == Windup::None || !pushes_beyond {
                    self.integral = candidate;
                }
                self.initial_control + s * (kp * error + ki * self.integral + kd * derivative)
            }
        };
        // A NaN height (a sensor dropout) keeps the last control rather than poisoning the law.
        let next = clamped_or_last(raw, (lo, hi), self.control);
        self.control = next;
        next
    }
}

/// `raw` clamped to the actuator `limits`, or `last` when `raw` is not finite (a law fed a
/// sensor dropout keeps its last control).
pub(crate) fn clamped_or_last(raw: f64, (lo, hi): (f64, f64), last: f64) -> f64 {
    if raw.is_finite() {
        raw.clamp(lo, hi)
    } else {
        last
    }
}

impl Controller for HopController {
    fn control(&mut self, index: usize, last: Option<&HopRecord>) -> f64 {
        match last {
            None => self.control,
            Some(hop) => {
                let setpoint = self.schedule.at(index, hop.apex_time_s);
                self.update(setpoint, hop.measured_apex_m)
            }
        }
    }

    fn setpoint(&self, index: usize, start_s: f64) -> f64 {
        self.schedule.at(index, start_s)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn controller(law: Law, sign: f64) -> HopController {
        HopController::new(law, Schedule::constant(0.2).unwrap(), sign, 0.5, (0.0, 1.0)).unwrap()
    }

    #[test]
    fn a_controller_for_a_run_takes_its_control_variable_s_sign_and_limits() {
        use crate::sim::Timing;
        let p = Params::default();
        let law = Law::Incremental { kp: 0.3, kd: 0.1 };
        let stroke = HopController::for_run(
            law,
            Schedule::constant(0.2).unwrap(),
            &p,
            &RunOptions::default(),
            None,
        )
        .unwrap();
        let middle = 0.5 * (p.control_stroke_min_m + p.control_stroke_max_m);
        let by_hand = HopController::new(
            law,
            Schedule::constant(0.2).unwrap(),
            -1.0,
            middle,
            (p.control_stroke_min_m, p.control_stroke_max_m),
        )
        .unwrap();
        assert_eq!(stroke, by_hand);
        let touchdown = RunOptions {
            timing: Timing::Touchdown,
            ..RunOptions::default()
        };
        let duty =
            HopController::for_run(law, Schedule::constant(0.2).unwrap(), &p, &touchdown, Some(0.8)).unwrap();
        let by_hand = HopController::new(
            law,
            Schedule::constant(0.2).unwrap(),
            1.0,
            0.8,
            (p.duty_cycle_min, p.duty_cycle_max),
        )
        .unwrap();
        assert_eq!(duty, by_hand);
    }

    #[test]
    fn incremental_law_follows_eq_20() {
        let mut c = controller(Law::Incremental { kp: 0.5, kd: 0.2 }, -1.0);
        // x1 = x0 - Kp (Hd - H0) with no derivative yet.
        assert!((c.update(0.2, 0.1) - (0.5 - 0.5 * 0.1)).abs() < 1e-15);
        // x2 = x1 - Kp (Hd - H1) + Kd (H1 - H0).
        let expected = 0.45 - 0.5 * (0.2 - 0.15) + 0.2 * (0.15 - 0.1);
        assert!((c.update(0.2, 0.15) - expected).abs() < 1e-15);
    }

    #[test]
    fn pid_is_positional_and_clamped() {
        let mut c = controller(
            Law::Pid {
                kp: 1.0,
                ki: 0.5,
                kd: 0.0,
                windup: Windup::Clamp,
            },
            1.0,
        );
        let u1 = c.update(0.2, 0.1);
        assert!((u1 - (0.5 + 1.0 * 0.1 + 0.5 * 0.1)).abs() < 1e-15);
        // A huge error saturates at the upper limit.
        assert_eq!(c.update(0.2, -10.0), 1.0);
    }

    /// A PI law with the clamp anti-windup and the same law without it.
    fn clamped_and_wound() -> (HopController, HopController) {
        let law = |windup| Law::Pid {
            kp: 0.1,
            ki: 1.0,
            kd: 0.0,
            windup,
        };
        (
            controller(law(Windup::Clamp), 1.0),
            controller(law(Windup::None), 1.0),
        )
    }

    #[test]
    fn anti_windup_stops_the_integral_while_saturated() {
        let (mut clamped, mut wound) = clamped_and_wound();
        for _ in 0..20 {
            clamped.update(0.2, 0.0);
            wound.update(0.2, 0.0);
        }
        assert!(clamped.integral() < 1.0, "{}", clamped.integral());
        assert!(wound.integral() > 3.9);
        // Once the target is exceeded, the clamped controller leaves saturation at once.
        assert!(clamped.update(0.2, 0.3) < 1.0);
        assert_eq!(wound.update(0.2, 0.3), 1.0);
    }

    #[test]
    fn pid_derivative_damps_a_rise_on_either_sign() {
        // u = u0 + s (Kp e + Ki sum e - Kd (H_i - H_{i-1})): the second hop rose 5 cm.
        for sign in [1.0, -1.0] {
            let mut c = controller(
                Law::Pid {
                    kp: 1.0,
                    ki: 0.5,
                    kd: 2.0,
                    windup: Windup::Clamp,
                },
                sign,
            );
            c.update(0.2, 0.1);
            let expected = 0.5 + sign * (1.0 * 0.05 + 0.5 * (0.1 + 0.05) - 2.0 * 0.05);
            let u = c.update(0.2, 0.15);
            assert!((u - expected).abs() < 1e-15, "sign {sign}: {u} vs {expected}");
        }
    }

    #[test]
    fn anti_windup_holds_the_integral_at_the_lower_limit_too() {
        // Far above the set-point the law heads below its lower limit: the clamped integral stops
        // at the last sum that kept it inside (-0.4: u = 0.5 - 0.02 - 0.4), the other winds on.
        let (mut clamped, mut wound) = clamped_and_wound();
        let mut low = f64::NAN;
        for _ in 0..20 {
            low = clamped.update(0.2, 0.4);
            wound.update(0.2, 0.4);
        }
        assert!((low - 0.08).abs() < 1e-12, "{low}");
        assert!((clamped.integral() + 0.4).abs() < 1e-12, "{}", clamped.integral());
        assert!(wound.integral() < -3.9);
        // Back below the target, the clamped law rises at once (0.5 + 0.01 - 0.3); the wound one
        // stays at 0.
        assert!((clamped.update(0.2, 0.1) - 0.21).abs() < 1e-12);
        assert_eq!(wound.update(0.2, 0.1), 0.0);
    }

    #[test]
    fn bad_gains_are_rejected() {
        let pid = |kp: f64, ki: f64, kd: f64| Law::Pid {
            kp,
            ki,
            kd,
            windup: Windup::Clamp,
        };
        for (law, bad) in [
            (
                Law::Incremental {
                    kp: f64::NAN,
                    kd: 0.0,
                },
                "kp",
            ),
            (Law::Incremental { kp: -1.0, kd: 0.0 }, "kp"),
            (Law::Incremental { kp: 1.0, kd: -0.5 }, "kd"),
            (
                Law::Incremental {
                    kp: 1.0,
                    kd: f64::INFINITY,
                },
                "kd",
            ),
            (pid(f64::NEG_INFINITY, 0.1, 0.0), "kp"),
            (pid(1.0, f64::INFINITY, 0.0), "ki"),
            (pid(1.0, -0.1, 0.0), "ki"),
            (pid(1.0, 0.1, f64::NAN), "kd"),
            (pid(1.0, 0.1, -1.0), "kd"),
        ] {
            match HopController::new(law, Schedule::constant(0.2).unwrap(), 1.0, 0.5, (0.0, 1.0)) {
                Err(HopperError::InvalidParameter { name, .. }) => assert_eq!(name, bad, "{law:?}"),
                other => panic!("{law:?}: expected InvalidParameter {{ name: {bad:?} }}, got {other:?}"),
            }
        }
        // The same gains, all valid, are accepted.
        assert!(HopController::new(
            pid(1.0, 0.1, 0.0),
            Schedule::constant(0.2).unwrap(),
            1.0,
            0.5,
            (0.0, 1.0)
        )
        .is_ok());
    }

    #[test]
    fn a_nan_measurement_keeps_the_last_control() {
        let mut c = controller(Law::Incremental { kp: 0.5, kd: 0.0 }, -1.0);
        let u = c.update(0.2, 0.1);
        assert_eq!(c.update(0.2, f64::NAN), u);
    }
}
