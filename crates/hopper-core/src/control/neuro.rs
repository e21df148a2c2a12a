//! Neuro-PD: the inverse-dynamics net on set-point changes (or as a feed-forward), PD feedback, optional RLS adaptation.

use std::sync::Arc;

use super::laws::{check_actuator, check_gains, clamped_or_last};
use super::schedule::Schedule;
use crate::error::{HopperError, Result, Shown};
use crate::neural::{output_from, HopHistory, Layer, Mlp};
use crate::sim::{Controller, HopRecord};

/// Most hops in a row the net sets after a set-point change with a control inside the limits (the
/// jump, a correction, the hold). Hops whose control is at the limit toward the set-point (a jump
/// beyond one hop's reach) do not count: any law would apply that limit, and a weak robot needs
/// as many of them as it needs.
pub const NET_HOPS_PER_CHANGE: usize = 3;

/// How the net and the PD share the work.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum NeuroMode {
    /// The paper's Neuro-PD (section 7): on a set-point change the net sets the controls until
    /// the apex is within the settling band (one hop when the jump is within the actuator's
    /// reach), including that hop's control, which holds the new height, and for at most
    /// [`NET_HOPS_PER_CHANGE`] hops inside the limits; then the incremental PD (eq 20) takes over
    /// from it, its first derivative term the apex change over that holding hop (the jump's change
    /// is never one). (Taking over from the jump's control, the literal reading, overshoots: a
    /// jump needs more or less energy than holding the height.)
    OnSetpointChange,
    /// The net every hop as a feed-forward, plus a correction that integrates (gain `kp`) the
    /// model's error, the apex each unclamped hop was meant to reach minus the one it reached,
    /// so a plant unlike the training one still settles without offset (`kd` is unused).
    FeedForward,
}

/// Recursive least squares on the net's output layer, from each observed hop relabelled in
/// hindsight: the hop that applied `u` from apex `h_k` and reached `h_{k+1}` is a sample
/// `(h_k, ..., target = h_{k+1}) -> u` of the true inverse dynamics.
#[derive(Debug, Clone, PartialEq)]
pub struct Rls {
    /// Forgetting factor in (0, 1]: the weight of a sample `n` hops old is `forgetting^n`.
    pub forgetting: f64,
    /// Initial covariance (times the identity), in normalised output units.
    pub initial_covariance: f64,
    covariance: Vec<f64>,
}

impl Rls {
    pub fn new(forgetting: f64, initial_covariance: f64) -> Result<Self> {
        if !(forgetting > 0.0 && forgetting <= 1.0) {
            return Err(HopperError::invalid(
                "forgetting",
                format!("must lie in (0, 1], got {}", Shown(forgetting)),
            ));
        }
        if !(initial_covariance.is_finite() && initial_covariance > 0.0) {
            return Err(HopperError::invalid(
                "initial_covariance",
                format!("must be finite and > 0, got {}", Shown(initial_covariance)),
            ));
        }
        Ok(Rls {
            forgetting,
            initial_covariance,
            covariance: Vec::new(),
        })
    }

    /// One update of the output layer `layer` toward `y = layer(phi)`. The covariance trace is
    /// capped at its initial value, so that forgetting without excitation cannot wind it up.
    fn update(&mut self, layer: &mut Layer, phi: &[f64], y: f64) {
        let n = phi.len() + 1;
        if self.covariance.len() != n * n {
            self.covariance = vec![0.0; n * n];
            (0..n).for_each(|i| self.covariance[i * n + i] = self.initial_covariance);
        }
        let regressor: Vec<f64> = phi.iter().copied().chain([1.0]).collect();
        let p = &mut self.covariance;
        let p_phi: Vec<f64> = (0..n)
            .map(|i| (0..n).map(|j| p[i * n + j] * regressor[j]).sum())
            .collect();
        let denominator = self.forgetting + regressor.iter().zip(&p_phi).map(|(a, b)| a * b).sum::<f64>();
        let error = y - output_from(layer, phi);
        if !(denominator.is_finite() && denominator > 0.0 && error.is_finite()) {
            return;
        }
        for (i, gain) in p_phi.iter().map(|v| v / denominator).enumerate() {
            if i < phi.len() {
                layer.weight[i] += gain * error;
            } else {
                layer.bias[0] += gain * error;
            }
        }
        for i in 0..n {
            for j in 0..n {
                p[i * n + j] = (p[i * n + j] - p_phi[i] * p_phi[j] / denominator) / self.forgetting;
            }
        }
        let trace: f64 = (0..n).map(|i| p[i * n + i]).sum();
        let cap = self.initial_covariance * n as f64;
        if trace > cap {
            p.iter_mut().for_each(|v| *v *= cap / trace);
        }
    }
}

/// Gains and options of a [`NeuroController`].
#[derive(Debug, Clone, PartialEq)]
pub struct NeuroSettings {
    pub mode: NeuroMode,
    pub kp: f64,
    pub kd: f64,
    /// +1 when a larger control raises the apex (duty cycle), -1 when it lowers it (stroke).
    pub sign: f64,
    pub initial_control: f64,
    pub limits: (f64, f64),
    /// The apex at which the run starts, when known (a robot released from a height).
    pub initial_apex_m: Option<f64>,
    /// The settling band `(relative, absolute_m)` that ends the net's hops after a change.
    pub band: (f64, f64),
    pub adaptation: Option<Rls>,
}

/// The inverse-dynamics net with PD feedback; built in, so closed-loop sweeps keep the
/// simulator's speed. The net is shared (cheap to copy per run); its output layer is the
/// controller's own when it adapts.
#[derive(Debug, Clone, PartialEq)]
pub struct NeuroController {
    net: Arc<Mlp>,
    output: Layer,
    settings: NeuroSettings,
    schedule: Schedule,
    history: HopHistory,
    control: f64,
    correction: f64,
    last_setpoint: Option<f64>,
    net_active: bool,
    net_streak: usize,
    /// Whether an apex has reached the band once: until then the robot is climbing from rest.
    started: bool,
    derivative_height: Option<f64>,
    /// The apex the last hop aimed at, and +1 / -1 if its control was clamped high / low.
    intended: Option<(f64, f64)>,
    net_hops: usize,
    inputs: Vec<f64>,
}

impl NeuroController {
    pub fn new(net: Arc<Mlp>, schedule: Schedule, settings: NeuroSettings) -> Result<Self> {
        check_gains(&[("kp", settings.kp), ("kd", settings.kd)])?;
        let control = check_actuator(settings.sign, settings.initial_control, settings.limits)?;
        net.validate()?;
        if let Some(apex) = settings.initial_apex_m {
            if !(0.0..=10.0).contains(&apex) {
                return Err(HopperError::invalid(
                    "initial_apex_m",
                    format!("must lie in [0, 10] m, got {}", Shown(apex)),
                ));
            }
        }
        let (relative, absolute_m) = settings.band;
        for (name, width) in [("band_relative", relative), ("band_absolute_m", absolute_m)] {
            if !(width.is_finite() && width >= 0.0) {
                return Err(HopperError::invalid(
                    name,
                    format!("must be finite and >= 0, got {}", Shown(width)),
                ));
            }
        }
        if relative == 0.0 && absolute_m == 0.0 {
            return Err(HopperError::invalid(
                "band_absolute_m",
                "the band has zero width (both widths 0): no height settles",
            ));
        }
        let output = net
            .layers
            .last()
            .cloned()
            .ok_or_else(|| HopperError::bad_model("the net has no layers"))?;
        Ok(NeuroController {
            output,
            history: HopHistory::starting_at(settings.initial_apex_m),
            control,
            correction: 0.0,
            last_setpoint: None,
            net_active: true,
            net_streak: 0,
            started: false,
            derivative_height: None,
            intended: None,
            net_hops: 0,
            inputs: Vec::with_capacity(net.n_inputs()),
            net,
            settings,
            schedule,
        })
    }

    /// How many hops took their control from the net so far.
    pub fn net_hops(&self) -> usize {
        self.net_hops
    }

    /// The output layer in use (the trained one, or its adapted copy).
    pub fn output_layer(&self) -> &Layer {
        &self.output
    }

    /// The net's control for the current history aiming at `target_m`, if its inputs are known.
    fn net_control(&mut self, target_m: f64) -> Option<f64> {
        if !self.history.inputs(&self.net.inputs, target_m, &mut self.inputs) {
            return None;
        }
        let phi = self.net.features(&self.inputs);
        let u = self.net.output_mean + self.net.output_std * output_from(&self.output, &phi);
        u.is_finite().then_some(u)
    }

    fn adapt(&mut self, applied: f64, reached_m: f64) {
        let Some(rls) = self.settings.adaptation.as_mut() else {
            return;
        };
        if !self.history.inputs(&self.net.inputs, reached_m, &mut self.inputs) {
            return;
        }
        let phi = self.net.features(&self.inputs);
        let y = (applied - self.net.output_mean) / self.net.output_std;
        rls.update(&mut self.output, &phi, y);
    }

    fn update(&mut self, setpoint: f64, hop: &HopRecord) -> f64 {
        let (lo, hi) = self.settings.limits;
        let height = hop.measured_apex_m;
        if height.is_finite() {
            self.adapt(hop.control, height);
        }
        self.history.record(hop.control, height);
        if self.last_setpoint != Some(setpoint) {
            self.net_active = true;
            self.net_streak = 0;
            self.last_setpoint = Some(setpoint);
        }
        let error = setpoint - height;
        let derivative = self
            .derivative_height
            .map_or(0.0, |previous| -(height - previous));
        let step = self.settings.sign * (self.settings.kp * error + self.settings.kd * derivative);
        // A net control beyond the limit on the far side from the set-point (less than the
        // least control when the apex must rise) is the net outside what it was trained on
        // (from rest, the first apexes are far below any training hop): the direction is
        // certain, the size is not, so the limit toward the set-point is applied instead.
        // While the robot climbs from rest to its first set-point, below every hop the net
        // was trained on, a net control that moves from the last control away from the
        // set-point (less push after a hop that fell short, which can stop the robot) is not
        // applied either: the PD step from the last control is. Later set-point steps trust
        // the net's direction (after a big push it may rightly ask for less).
        let sign = self.settings.sign;
        let (raise, lower) = if sign > 0.0 { (hi, lo) } else { (lo, hi) };
        let (relative, absolute) = self.settings.band;
        self.started |= error.abs() <= (relative * setpoint.abs()).max(absolute);
        let outside = !self.started;
        let last = self.control;
        let trusted = |u: f64| {
            if error > 0.0 && sign * (u - lower) < 0.0 {
                raise
            } else if error < 0.0 && sign * (u - raise) > 0.0 {
                lower
            } else if outside && error * sign * (u - last) < 0.0 {
                last + step
            } else {
                u
            }
        };
        let next = match self.settings.mode {
            NeuroMode::OnSetpointChange => {
                match self
                    .net_active
                    .then(|| self.net_control(setpoint).map(trusted))
                    .flatten()
                {
                    Some(u) => {
                        // The net until the apex is in the band (the last of its controls is the
                        // one that holds the set-point from there), then the PD from that control.
                        let (relative, absolute) = self.settings.band;
                        let inside = error.abs() <= (relative * setpoint.abs()).max(absolute);
                        // At most NET_HOPS_PER_CHANGE inside the limits: a net that is wrong about
                        // this robot must not keep it from the PD's correction. A control at the
                        // limit toward the set-point is what the PD would apply too (a jump out of
                        // one hop's reach takes a weak robot several such hops): it does not count.
                        let at_limit = (error > 0.0 && sign * (u - raise) >= 0.0)
                            || (error < 0.0 && sign * (u - lower) <= 0.0);
                        if !at_limit {
                            self.net_streak += 1;
                        }
                        self.net_active = !inside && self.net_streak < NET_HOPS_PER_CHANGE;
                        self.net_hops += 1;
                        // A hop from inside the band holds the set-point: the apex change over it
                        // is the PD's first derivative term. The change over a jump is not.
                        self.derivative_height = inside.then_some(height);
                        u
                    }
                    None => {
                        self.derivative_height = Some(height);
                        self.control + step
                    }
                }
            }
            NeuroMode::FeedForward => {
                self.derivative_height = Some(height);
                // The correction integrates the model's error: the apex the last hop was meant
                // to reach against the apex it reached, except in the direction of a limit the
                // last control was clamped at (anti-windup).
                if let Some((intended, clamped)) = self.intended.take() {
                    let increment = self.settings.sign * self.settings.kp * (intended - height);
                    let into_limit = clamped * increment > 0.0;
                    if increment.is_finite() && !into_limit {
                        let span = hi - lo;
                        self.correction = (self.correction + increment).clamp(-span, span);
                    }
                }
                match self.net_control(setpoint).map(trusted) {
                    Some(ff) => {
                        self.net_hops += 1;
                        let u = ff + self.correction;
                        let clamped = if u >= hi {
                            1.0
                        } else if u <= lo {
                            -1.0
                        } else {
                            0.0
                        };
                        self.intended = Some((setpoint, clamped));
                        u
                    }
                    None => self.control + step,
                }
            }
        };
        let next = clamped_or_last(next, (lo, hi), self.control);
        self.control = next;
        next
    }
}

impl Controller for NeuroController {
    fn control(&mut self, index: usize, last: Option<&HopRecord>) -> f64 {
        match last {
            None => self.control,
            Some(hop) => {
                let setpoint = self.schedule.at(index, hop.apex_time_s);
                self.update(setpoint, hop)
            }
        }
    }

    fn setpoint(&self, index: usize, start_s: f64) -> f64 {
        self.schedule.at(index, start_s)
    }
}

#[cfg(test)]
#[path = "neuro_tests.rs"]
mod tests;
