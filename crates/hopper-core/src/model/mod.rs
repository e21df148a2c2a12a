//! Equations of motion of the two-mass hopper: forces, right-hand side, Jacobian, energy, guards.

pub mod flow;

use nalgebra::{SMatrix, SVector};

use crate::params::{Params, PwmOffState};
use flow::Orifice;

pub use crate::error::STATE_LEN;

/// Continuous state: [foot height m, foot velocity m/s, body height m, body velocity m/s, pressure Pa].
pub type State = SVector<f64, STATE_LEN>;
/// Jacobian of the right-hand side.
pub type Jacobian = SMatrix<f64, STATE_LEN, STATE_LEN>;

/// Index of the foot height (m above ground) in [`State`].
pub const FOOT_Y: usize = 0;
/// Index of the foot (leg) velocity (m/s).
pub const FOOT_V: usize = 1;
/// Index of the body centre-of-mass height (m above ground).
pub const BODY_Y: usize = 2;
/// Index of the body velocity (m/s).
pub const BODY_V: usize = 3;
/// Index of the absolute chamber pressure (Pa).
pub const PRESSURE: usize = 4;

/// Relative leg-body motion mode of the dry friction.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Friction {
    /// No dry friction at all (both levels zero): no stick-slip events.
    Off,
    /// Leg and body locked together; friction balances the internal forces up to F_sf.
    Stick,
    /// Stroke increasing, sliding friction -F_df on the body.
    SlipExtending,
    /// Stroke decreasing, sliding friction +F_df on the body.
    SlipRetracting,
}

/// Physical state of the valve.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Valve {
    Closed,
    Supply,
    Exhaust,
}

impl Valve {
    /// Integer code used in recorded trajectories: 0 closed, 1 supply, 2 exhaust.
    pub fn code(self) -> u8 {
        match self {
            Valve::Closed => 0,
            Valve::Supply => 1,
            Valve::Exhaust => 2,
        }
    }
}

/// The discrete modes that select the smooth right-hand side.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Modes {
    pub ground: bool,
    pub bottom_stop: bool,
    pub top_stop: bool,
    pub friction: Friction,
    pub valve: Valve,
}

/// Number of physical guards returned by [`Model::guards`]: ground, bottom stop, top stop, friction.
pub const PHYSICAL_GUARDS: usize = 4;

/// Penetration (m) below which an open contact stays open; far below any modelled length, it keeps
/// rounding noise in a computed penetration from toggling the contact.
pub const CONTACT_SLACK_M: f64 = 1e-12;

/// A one-sided spring-damper contact: penetration d, force K d + C d', active while pushing.
#[derive(Debug, Clone, Copy)]
struct Contact {
    stiffness: f64,
    damping: f64,
}

impl Contact {
    fn force(&self, depth: f64, rate: f64) -> f64 {
        self.stiffness * depth + self.damping * rate
    }

    /// Event function: positive when the contact's mode is violated.
    fn guard(&self, active: bool, depth: f64, rate: f64) -> f64 {
        let force = self.force(depth, rate);
        if active {
            -force
        } else {
            // A contact touching to within rounding (e.g. a stroke set to exactly the full
            // stroke) stays open: it closes once the penetration exceeds CONTACT_SLACK_M.
            (depth - CONTACT_SLACK_M).min(force)
        }
    }
}

/// The model of one parameter set, with derived constants precomputed.
#[derive(Debug, Clone)]
pub struct Model {
    pub params: Params,
    orifice: Orifice,
    ground: Contact,
    stop: Contact,
    total_mass: f64,
    rt: f64,
    inv_leg_mass: f64,
    inv_body_mass: f64,
    inv_total_mass: f64,
}

/// Forces (N) acting in a state; positive values push as named.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Forces {
    /// Ground on foot, upward.
    pub ground: f64,
    /// Bottom end stop, pushing body up and leg down.
    pub bottom_stop: f64,
    /// Top end stop, pulling body down and leg up.
    pub top_stop: f64,
    /// Gas, A (P - P_a), pushing body up and leg down.
    pub pressure: f64,
    /// Friction on the body (the leg gets the opposite).
    pub friction_on_body: f64,
}

impl Model {
    /// Builds the model; the parameter set must be valid ([`Params::validate`]).
    pub fn new(params: &Params) -> Self {
        Model {
            orifice: Orifice::new(params),
            ground: Contact {
                stiffness: params.ground_stiffness_n_m,
                damping: params.ground_damping_n_s_m,
            },
            stop: Contact {
                stiffness: params.stop_stiffness_n_m,
                damping: params.stop_damping_n_s_m,
            },
            total_mass: params.leg_mass_kg + params.body_mass_kg,
            rt: params.gas_constant_j_kg_k * params.air_temperature_k,
            inv_leg_mass: 1.0 / params.leg_mass_kg,
            inv_body_mass: 1.0 / params.body_mass_kg,
            inv_total_mass: 1.0 / (params.leg_mass_kg + params.body_mass_kg),
            params: params.clone(),
        }
    }

    /// The orifice flow model.
    pub fn orifice(&self) -> &Orifice {
        &self.orifice
    }

    /// Stroke x (m) between leg and body, zero at the bottom stop.
    pub fn stroke(&self, y: &State) -> f64 {
        y[BODY_Y] - y[FOOT_Y] - self.params.body_cog_offset_m
    }

    /// Stroke rate (m/s).
    pub fn stroke_rate(&self, y: &State) -> f64 {
        y[BODY_V] - y[FOOT_V]
    }

    /// Chamber volume (m^3).
    pub fn volume(&self, y: &State) -> f64 {
        self.params.dead_volume_m3 + self.params.piston_area_m2 * self.stroke(y)
    }

    /// Velocity (m/s) of the robot's centre of mass.
    pub fn com_velocity(&self, y: &State) -> f64 {
        (self.params.leg_mass_kg * y[FOOT_V] + self.params.body_mass_kg * y[BODY_V]) / self.total_mass
    }

    /// The initial state of a robot at rest in the air: foot at `foot_height_m`, given stroke,
    /// atmospheric pressure.
    pub fn state_at_rest(&self, foot_height_m: f64, stroke_m: f64) -> State {
        State::from([
            foot_height_m,
            0.0,
            foot_height_m + self.params.body_cog_offset_m + stroke_m,
            0.0,
            self.params.atmospheric_pressure_pa,
        ])
    }

    /// The robot standing at rest on the ground, exhausted: the body sits on the bottom stop and
    /// the foot in the ground, each spring carrying the weight above it (static equilibrium).
    pub fn state_standing(&self) -> State {
        let p = &self.params;
        let foot = -self.total_mass * p.gravity_m_s2 / p.ground_stiffness_n_m;
        let stroke = -p.body_mass_kg * p.gravity_m_s2 / p.stop_stiffness_n_m;
        self.state_at_rest(foot, stroke)
    }

    fn ground_depth(y: &State) -> (f64, f64) {
        (-y[FOOT_Y], -y[FOOT_V])
    }

    fn bottom_depth(&self, y: &State) -> (f64, f64) {
        (-self.stroke(y), -self.stroke_rate(y))
    }

    fn top_depth(&self, y: &State) -> (f64, f64) {
        (self.stroke(y) - self.params.stroke_m, self.stroke_rate(y))
    }

    fn forces_without_friction(&self, modes: &Modes, y: &State) -> Forces {
        let on = |active: bool, c: &Contact, (d, r): (f64, f64)| {
            if active {
                c.force(d, r)
            } else {
                0.0
            }
        };
        Forces {
            ground: on(modes.ground, &self.ground, Self::ground_depth(y)),
            bottom_stop: on(modes.bottom_stop, &self.stop, self.bottom_depth(y)),
            top_stop: on(modes.top_stop, &self.stop, self.top_depth(y)),
            pressure: self.params.piston_area_m2 * (y[PRESSURE] - self.params.atmospheric_pressure_pa),
            friction_on_body: 0.0,
        }
    }

    /// Friction on the body that keeps leg and body locked (only meaningful in stick).
    pub fn friction_to_stick(&self, modes: &Modes, y: &State) -> f64 {
        let p = &self.params;
        let f = self.forces_without_friction(modes, y);
        let common_accel = f.ground / self.total_mass - p.gravity_m_s2;
        p.body_mass_kg * (common_accel + p.gravity_m_s2) - (f.pressure + f.bottom_stop - f.top_stop)
    }

    /// All forces in a state, including friction.
    pub fn forces(&self, modes: &Modes, y: &State) -> Forces {
        let mut f = self.forces_without_friction(modes, y);
        let p = &self.params;
        let viscous = -p.viscous_friction_n_s_m * self.stroke_rate(y);
        f.friction_on_body = match modes.friction {
            Friction::Off => viscous,
            Friction::Stick => self.friction_to_stick(modes, y),
            Friction::SlipExtending => viscous - p.dynamic_friction_n,
            Friction::SlipRetracting => viscous + p.dynamic_friction_n,
        };
        f
    }

    /// Net mass flow term sum(alpha_i mdot_i) into the chamber (kg/s) and its derivative in P.
    fn flow_term(&self, valve: Valve, pressure: f64) -> (f64, f64) {
        let p = &self.params;
        let (source, inflow_factor) = match valve {
            Valve::Closed => return (0.0, 0.0),
            Valve::Supply => (p.supply_pressure_pa, p.polytropic_inflow),
            Valve::Exhaust => (p.atmospheric_pressure_pa, p.polytropic_inflow),
        };
        if source >= pressure {
            let (m, _, d_down) = self.orifice.mass_flow(source, pressure);
            (inflow_factor * m, inflow_factor * d_down)
        } else {
            let (m, d_up, _) = self.orifice.mass_flow(pressure, source);
            (-p.polytropic_exhaust * m, -p.polytropic_exhaust * d_up)
        }
    }

    /// Net mass flow term sum(alpha_i mdot_i) into the chamber (kg/s), without its derivative.
    #[inline(always)]
    fn flow_value(&self, valve: Valve, pressure: f64) -> f64 {
        let p = &self.params;
        let source = match valve {
            Valve::Closed => return 0.0,
            Valve::Supply => p.supply_pressure_pa,
            Valve::Exhaust => p.atmospheric_pressure_pa,
        };
        if source >= pressure {
            p.polytropic_inflow * self.orifice.mass_flow_value(source, pressure)
        } else {
            -p.polytropic_exhaust * self.orifice.mass_flow_value(pressure, source)
        }
    }

    /// Right-hand side dy/dt in the given modes (the forces of [`Model::forces`], written out
    /// so that the integrator's hot path skips what the accelerations do not need).
    #[inline(always)]
    pub fn rhs(&self, modes: &Modes, y: &State) -> State {
        let p = &self.params;
        let g = p.gravity_m_s2;
        let ground = if modes.ground {
            self.ground.force(-y[FOOT_Y], -y[FOOT_V])
        } else {
            0.0
        };
        let stroke = self.stroke(y);
        let rate = self.stroke_rate(y);
        let (leg_accel, body_accel) = if modes.friction == Friction::Stick {
            let a = ground * self.inv_total_mass - g;
            (a, a)
        } else {
            let mut internal = p.piston_area_m2 * (y[PRESSURE] - p.atmospheric_pressure_pa);
            if modes.bottom_stop {
                internal += self.stop.force(-stroke, -rate);
            }
            if modes.top_stop {
                internal -= self.stop.force(stroke - p.stroke_m, rate);
            }
            internal += -p.viscous_friction_n_s_m * rate
                + match modes.friction {
                    Friction::SlipExtending => -p.dynamic_friction_n,
                    Friction::SlipRetracting => p.dynamic_friction_n,
                    _ => 0.0,
                };
            (
                (ground - internal) * self.inv_leg_mass - g,
                internal * self.inv_body_mass - g,
            )
        };
        // The reciprocal starts while the flow is still being computed (a division at the end
        // of the chain would add its full latency to every stage).
        let inv_volume = 1.0 / (p.dead_volume_m3 + p.piston_area_m2 * stroke);
        let flow = self.flow_value(modes.valve, y[PRESSURE]);
        let dp = (self.rt * flow - p.polytropic_chamber * y[PRESSURE] * p.piston_area_m2 * rate) * inv_volume;
        State::from([y[FOOT_V], leg_accel, y[BODY_V], body_accel, dp])
    }

    /// The right-hand side computed from [`Model::forces`] (the reference form of [`Model::rhs`]).
    #[cfg(test)]
    fn rhs_from_forces(&self, modes: &Modes, y: &State) -> State {
        let p = &self.params;
        let f = self.forces(modes, y);
        let g = p.gravity_m_s2;
        let (leg_accel, body_accel) = if modes.friction == Friction::Stick {
            let a = f.ground / self.total_mass - g;
            (a, a)
        } else {
            let internal = f.pressure + f.bottom_stop - f.top_stop + f.friction_on_body;
            (
                (f.ground - internal) / p.leg_mass_kg - g,
                internal / p.body_mass_kg - g,
            )
        };
        let volume = self.volume(y);
        let (flow, _) = self.flow_term(modes.valve, y[PRESSURE]);
        let dp = (self.rt * flow
            - p.polytropic_chamber * y[PRESSURE] * p.piston_area_m2 * self.stroke_rate(y))
            / volume;
        State::from([y[FOOT_V], leg_accel, y[BODY_V], body_accel, dp])
    }

    /// Analytic Jacobian of [`Model::rhs`] in the given modes.
    pub fn jacobian(&self, modes: &Modes, y: &State) -> Jacobian {
        let p = &self.params;
        let mut jac = Jacobian::zeros();
        jac[(FOOT_Y, FOOT_V)] = 1.0;
        jac[(BODY_Y, BODY_V)] = 1.0;
        // Gradients of forces with respect to [yf, vf, yb, vb, P].
        let mut ground = [0.0; STATE_LEN];
        if modes.ground {
            ground[FOOT_Y] = -self.ground.stiffness;
            ground[FOOT_V] = -self.ground.damping;
        }
        // Internal force on the body (gas + bottom stop - top stop), without friction.
        let mut internal = [0.0; STATE_LEN];
        internal[PRESSURE] = p.piston_area_m2;
        let (k, c) = (self.stop.stiffness, self.stop.damping);
        // d(stroke)/d(state) = [-1, 0, 1, 0, 0]; d(rate)/d(state) = [0, -1, 0, 1, 0].
        // Bottom: +(-k x - c x'); top: -(k x + c x'). Each active stop gives -k on x, -c on x'.
        let stops = f64::from(u8::from(modes.bottom_stop) + u8::from(modes.top_stop));
        internal[FOOT_Y] += stops * k;
        internal[BODY_Y] -= stops * k;
        internal[FOOT_V] += stops * c;
        internal[BODY_V] -= stops * c;
        if modes.friction == Friction::Stick {
            for (col, g) in ground.iter().enumerate() {
                jac[(FOOT_V, col)] = g / self.total_mass;
                jac[(BODY_V, col)] = g / self.total_mass;
            }
        } else {
            let beta = p.viscous_friction_n_s_m;
            internal[FOOT_V] += beta;
            internal[BODY_V] -= beta;
            for col in 0..STATE_LEN {
                jac[(FOOT_V, col)] = (ground[col] - internal[col]) / p.leg_mass_kg;
                jac[(BODY_V, col)] = internal[col] / p.body_mass_kg;
            }
        }
        let volume = self.volume(y);
        let area = p.piston_area_m2;
        let alpha = p.polytropic_chamber;
        let rate = self.stroke_rate(y);
        let (flow, d_flow) = self.flow_term(modes.valve, y[PRESSURE]);
        let dp = (self.rt * flow - alpha * y[PRESSURE] * area * rate) / volume;
        jac[(PRESSURE, PRESSURE)] = (self.rt * d_flow - alpha * area * rate) / volume;
        jac[(PRESSURE, BODY_Y)] = -dp * area / volume;
        jac[(PRESSURE, FOOT_Y)] = dp * area / volume;
        jac[(PRESSURE, BODY_V)] = -alpha * y[PRESSURE] * area / volume;
        jac[(PRESSURE, FOOT_V)] = alpha * y[PRESSURE] * area / volume;
        jac
    }

    /// Event functions of the physical modes; a positive value means that mode no longer holds.
    /// Order: ground, bottom stop, top stop, friction.
    #[inline(always)]
    pub fn guards(&self, modes: &Modes, y: &State) -> [f64; PHYSICAL_GUARDS] {
        let (gd, gr) = Self::ground_depth(y);
        let (bd, br) = self.bottom_depth(y);
        let (td, tr) = self.top_depth(y);
        let rate = self.stroke_rate(y);
        let friction = match modes.friction {
            Friction::Off => -1.0,
            Friction::SlipExtending => -rate,
            Friction::SlipRetracting => rate,
            Friction::Stick => self.friction_to_stick(modes, y).abs() - self.params.static_friction_n,
        };
        [
            self.ground.guard(modes.ground, gd, gr),
            self.stop.guard(modes.bottom_stop, bd, br),
            self.stop.guard(modes.top_stop, td, tr),
            friction,
        ]
    }

    /// Flips the contact mode of guard `index` (0 ground, 1 bottom stop, 2 top stop).
    pub fn toggle_contact(modes: &mut Modes, index: usize) {
        match index {
            0 => modes.ground = !modes.ground,
            1 => modes.bottom_stop = !modes.bottom_stop,
            _ => modes.top_stop = !modes.top_stop,
        }
    }

    /// Resolves the friction mode after the friction guard fired or another mode changed:
    /// enters stick (equalising the velocities, momentum conserved) when the static level can
    /// hold, and otherwise slips in the direction the relative acceleration points.
    pub fn resolve_friction(&self, modes: &mut Modes, y: &mut State) {
        if modes.friction == Friction::Off {
            return;
        }
        let rate = self.stroke_rate(y);
        let moving = match modes.friction {
            Friction::SlipExtending => rate > 0.0,
            Friction::SlipRetracting => rate < 0.0,
            _ => false,
        };
        if moving {
            return;
        }
        // The relative velocity is zero up to the root tolerance: make it exactly zero.
        let v = self.com_velocity(y);
        y[FOOT_V] = v;
        y[BODY_V] = v;
        let mut locked = *modes;
        locked.friction = Friction::Stick;
        let needed = self.friction_to_stick(&locked, y);
        modes.friction = if needed.abs() <= self.params.static_friction_n {
            Friction::Stick
        } else if needed < 0.0 {
            // Holding would take friction pulling the body down: it slides upward.
            Friction::SlipExtending
        } else {
            Friction::SlipRetracting
        };
    }

    /// The valve state during the off part of a PWM period.
    pub fn pwm_off_valve(&self) -> Valve {
        match self.params.pwm_off_state {
            PwmOffState::Exhaust => Valve::Exhaust,
            PwmOffState::Closed => Valve::Closed,
        }
    }

    /// Modes consistent with a state: contacts from their force, friction resolved, given valve.
    pub fn consistent_modes(&self, y: &mut State, valve: Valve) -> Modes {
        let p = &self.params;
        let (gd, gr) = Self::ground_depth(y);
        let (bd, br) = self.bottom_depth(y);
        let (td, tr) = self.top_depth(y);
        let dry = p.static_friction_n > 0.0 || p.dynamic_friction_n > 0.0;
        let mut modes = Modes {
            ground: self.ground.guard(false, gd, gr) > 0.0,
            bottom_stop: self.stop.guard(false, bd, br) > 0.0,
            top_stop: self.stop.guard(false, td, tr) > 0.0,
            friction: if dry { Friction::Stick } else { Friction::Off },
            valve,
        };
        if dry {
            let rate = self.stroke_rate(y);
            modes.friction = if rate > 0.0 {
                Friction::SlipExtending
            } else if rate < 0.0 {
                Friction::SlipRetracting
            } else {
                Friction::SlipExtending
            };
            self.resolve_friction(&mut modes, y);
        }
        modes
    }

    /// Total energy (J): kinetic, gravitational (foot and body centre of mass), contact springs,
    /// and the gas's available work P V / (alpha - 1) + P_a V (isothermal form for alpha = 1).
    /// Conserved by the model when the valve is closed and nothing dissipates.
    pub fn energy(&self, modes: &Modes, y: &State) -> f64 {
        let p = &self.params;
        let kinetic = 0.5 * p.leg_mass_kg * y[FOOT_V].powi(2) + 0.5 * p.body_mass_kg * y[BODY_V].powi(2);
        let gravity = p.gravity_m_s2 * (p.leg_mass_kg * y[FOOT_Y] + p.body_mass_kg * y[BODY_Y]);
        let spring = |active: bool, k: f64, depth: f64| if active { 0.5 * k * depth * depth } else { 0.0 };
        let springs = spring(modes.ground, self.ground.stiffness, -y[FOOT_Y])
            + spring(modes.bottom_stop, self.stop.stiffness, self.bottom_depth(y).0)
            + spring(modes.top_stop, self.stop.stiffness, self.top_depth(y).0);
        let volume = self.volume(y);
        let pressure = y[PRESSURE];
        let alpha = p.polytropic_chamber;
        let gas = if (alpha - 1.0).abs() < 1e-12 {
            pressure * volume * (pressure / p.atmospheric_pressure_pa).ln()
        } else {
            pressure * volume / (alpha - 1.0)
        } + p.atmospheric_pressure_pa * volume;
        kinetic + gravity + springs + gas
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sample_states(model: &Model) -> Vec<State> {
        let off = model.params.body_cog_offset_m;
        vec![
            State::from([-0.002, -0.3, -0.002 + off + 0.07, -1.1, 1.7e5]),
            State::from([0.1, 0.4, 0.1 + off - 0.001, 0.2, 2.2e5]),
            State::from([0.0, 1.0, off + 0.151, 1.5, 1.05e5]),
        ]
    }

    /// Every combination of valve, friction and contact modes (including both stops at once).
    fn all_modes() -> Vec<Modes> {
        let mut all = Vec::new();
        for valve in [Valve::Closed, Valve::Supply, Valve::Exhaust] {
            for friction in [
                Friction::Stick,
                Friction::SlipExtending,
                Friction::SlipRetracting,
                Friction::Off,
            ] {
                for (ground, bottom_stop, top_stop) in [
                    (true, false, false),
                    (false, true, false),
                    (true, false, true),
                    (false, true, true),
                ] {
                    all.push(Modes {
                        ground,
                        bottom_stop,
                        top_stop,
                        friction,
                        valve,
                    });
                }
            }
        }
        all
    }

    #[test]
    fn jacobian_matches_finite_differences() {
        let model = Model::new(&Params::default());
        for y in sample_states(&model) {
            for modes in all_modes() {
                let jac = model.jacobian(&modes, &y);
                for col in 0..STATE_LEN {
                    let h = 1e-7 * y[col].abs().max(1e-3);
                    let mut plus = y;
                    let mut minus = y;
                    plus[col] += h;
                    minus[col] -= h;
                    let fd = (model.rhs(&modes, &plus) - model.rhs(&modes, &minus)) / (2.0 * h);
                    for row in 0..STATE_LEN {
                        let scale = fd[row].abs().max(jac[(row, col)].abs()).max(1e-6);
                        assert!(
                            (fd[row] - jac[(row, col)]).abs() < 1e-4 * scale,
                            "J[{row},{col}] = {} vs {} in {modes:?}",
                            jac[(row, col)],
                            fd[row]
                        );
                    }
                }
            }
        }
    }

    #[test]
    fn rhs_matches_the_forces() {
        let model = Model::new(&Params::default());
        for y in sample_states(&model) {
            for modes in all_modes() {
                let (fast, reference) = (model.rhs(&modes, &y), model.rhs_from_forces(&modes, &y));
                for i in 0..STATE_LEN {
                    assert!(
                        (fast[i] - reference[i]).abs() <= 1e-12 * reference[i].abs().max(1e-3),
                        "component {i} in {modes:?}: {} vs {}",
                        fast[i],
                        reference[i]
                    );
                }
            }
        }
    }

    #[test]
    fn friction_is_an_internal_pair() {
        let model = Model::new(&Params::default());
        for y in sample_states(&model) {
            let modes = Modes {
                ground: false,
                bottom_stop: false,
                top_stop: false,
                friction: Friction::SlipExtending,
                valve: Valve::Closed,
            };
            let d = model.rhs(&modes, &y);
            let p = &model.params;
            let momentum_rate = p.leg_mass_kg * d[FOOT_V] + p.body_mass_kg * d[BODY_V];
            assert!((momentum_rate + (p.leg_mass_kg + p.body_mass_kg) * p.gravity_m_s2).abs() < 1e-9);
        }
    }
}
