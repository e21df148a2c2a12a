//! Proofs from the dense output's polynomial that no guard turns positive within a step.
//!
//! The guards are built from linear functions of the state (depths, rates, forces, the
//! centre-of-mass velocity) and the dense output is a polynomial in the step fraction, so each of
//! those functions is a polynomial whose range over the step is bounded from its coefficients.
//! When every guard of the current modes is bounded below zero the step's guard samples are
//! skipped: the bound only ever skips steps in which sampling would have found nothing.

use super::{HopState, Timing};
use crate::model::{
    Friction, Model, Modes, State, BODY_V, BODY_Y, CONTACT_SLACK_M, FOOT_V, FOOT_Y, PRESSURE,
};
use crate::solver::Dense;

/// Margin a bound must clear, relative to the size of the terms that make up the function (not
/// to its value, which may be a small difference of large terms, such as A (P - P_a)): far above
/// the rounding of a guard's evaluation.
const MARGIN: f64 = 1e-12;

/// A linear function of the state over a step: its values at the two ends, a radius that bounds
/// its departure from the straight line between them, and the size of the terms it sums (for the
/// rounding margin). The dense output is (1 - s) y0 + s y1 + s (1 - s) (d0 + s d1 + s^2 d2) in the
/// step fraction s, and s (1 - s) <= 1/4 on [0, 1], so component i departs by at most
/// (|d0| + |d1| + |d2|)_i / 4.
#[derive(Clone, Copy)]
struct Span {
    start: f64,
    end: f64,
    radius: f64,
    scale: f64,
}

impl Span {
    /// Component `i` of the state.
    fn component(dense: &Dense, radius: &State, i: usize) -> Self {
        let (start, end) = (dense.y0[i], dense.y1[i]);
        Span {
            start,
            end,
            radius: radius[i],
            scale: start.abs().max(end.abs()) + radius[i],
        }
    }

    /// `k self + c other` (a linear function again).
    fn combine(self, k: f64, c: f64, other: Span) -> Self {
        Span {
            start: k * self.start + c * other.start,
            end: k * self.end + c * other.end,
            radius: k.abs() * self.radius + c.abs() * other.radius,
            scale: k.abs() * self.scale + c.abs() * other.scale,
        }
    }

    /// `k self`.
    fn times(self, k: f64) -> Self {
        self.combine(k, 0.0, self)
    }

    /// `self + c`.
    fn plus(self, c: f64) -> Self {
        Span {
            start: self.start + c,
            end: self.end + c,
            radius: self.radius,
            scale: self.scale + c.abs(),
        }
    }

    /// True if the function stays at or below `limit` over the whole step.
    fn below(&self, limit: f64) -> bool {
        self.start.max(self.end) + self.radius + MARGIN * self.scale <= limit
    }

    /// True if the function stays at or above `limit` over the whole step.
    fn above(&self, limit: f64) -> bool {
        self.start.min(self.end) - self.radius - MARGIN * self.scale >= limit
    }
}

/// True if no guard of `modes` and of the hop's armed triggers can become positive within the
/// step of `dense` (then the step needs no guard samples); false if one might.
#[inline(always)]
pub(super) fn no_guard_fires(
    model: &Model,
    modes: &Modes,
    hop: &HopState,
    timing: Timing,
    dense: &Dense,
) -> bool {
    let p = &model.params;
    let total_mass = p.leg_mass_kg + p.body_mass_kg;
    let radius = (dense.d[0].abs() + dense.d[1].abs() + dense.d[2].abs()) * 0.25;
    let component = |i: usize| Span::component(dense, &radius, i);
    let foot_y = component(FOOT_Y);
    let foot_v = component(FOOT_V);
    let stroke = component(BODY_Y)
        .combine(1.0, -1.0, foot_y)
        .plus(-p.body_cog_offset_m);
    let stroke_rate = component(BODY_V).combine(1.0, -1.0, foot_v);
    let (kg, bg) = (p.ground_stiffness_n_m, p.ground_damping_n_s_m);
    let (kx, bx) = (p.stop_stiffness_n_m, p.stop_damping_n_s_m);
    // Depth (positive when penetrating), rate and force of each contact.
    let contact = |depth: Span, rate: Span, k: f64, b: f64| (depth, depth.combine(k, b, rate));
    let ground = contact(foot_y.times(-1.0), foot_v.times(-1.0), kg, bg);
    let bottom = contact(stroke.times(-1.0), stroke_rate.times(-1.0), kx, bx);
    let top = contact(stroke.plus(-p.stroke_m), stroke_rate, kx, bx);
    // An open contact closes only when it penetrates beyond the slack while pushing; a closed one
    // opens when its force would pull.
    let holds = |active: bool, (depth, force): (Span, Span)| {
        if active {
            force.above(0.0)
        } else {
            depth.below(CONTACT_SLACK_M) || force.below(0.0)
        }
    };
    if !holds(modes.ground, ground) || !holds(modes.bottom_stop, bottom) || !holds(modes.top_stop, top) {
        return false;
    }
    let friction_holds = match modes.friction {
        Friction::Off => true,
        Friction::SlipExtending => stroke_rate.above(0.0),
        Friction::SlipRetracting => stroke_rate.below(0.0),
        Friction::Stick => {
            // Model::friction_to_stick: M_2 F_ground / M - (gas + bottom stop - top stop).
            let gas = component(PRESSURE)
                .plus(-p.atmospheric_pressure_pa)
                .times(p.piston_area_m2);
            let mut needed = gas.times(-1.0);
            if modes.ground {
                needed = needed.combine(1.0, p.body_mass_kg / total_mass, ground.1);
            }
            if modes.bottom_stop {
                needed = needed.combine(1.0, -1.0, bottom.1);
            }
            if modes.top_stop {
                needed = needed.combine(1.0, 1.0, top.1);
            }
            needed.below(p.static_friction_n) && needed.above(-p.static_friction_n)
        }
    };
    if !friction_holds {
        return false;
    }
    if timing == Timing::Stroke && hop.touched_down && !hop.supply_commanded {
        let reached = !stroke.above(hop.trigger_stroke_m);
        if reached || (hop.compressing && !stroke_rate.below(0.0)) {
            return false;
        }
    }
    if hop.apex_armed {
        let com = foot_v.combine(
            p.leg_mass_kg / total_mass,
            p.body_mass_kg / total_mass,
            component(BODY_V),
        );
        if !com.above(0.0) {
            return false;
        }
    }
    true
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::Valve;
    use crate::params::Params;
    use crate::sim::{HopRecord, Simulation};

    /// Leg and body stuck in flight, valve closed, the gas force within a few ulp of a tiny
    /// static friction: the pressure is a large number whose small excess over P_a matters, and
    /// the interpolant of a constant pressure rounds by an ulp inside the step (times the area,
    /// 3e-14 N). A margin relative to the force's value (2e-16 N here) called such steps safe
    /// while a sample inside them was positive (found by a review); one relative to the terms'
    /// size does not.
    #[test]
    fn a_gas_force_at_a_tiny_static_friction_is_not_called_safe_by_rounding() {
        let modes = Modes {
            ground: false,
            bottom_stop: false,
            top_stop: false,
            friction: Friction::Stick,
            valve: Valve::Closed,
        };
        let hop = HopState::new(HopRecord::new(0, 0.0, 0.0), false);
        let (mut safe, mut missed) = (0, 0);
        for j in 0..3000 {
            let params = Params {
                static_friction_n: 1e-4 * (1.0 + f64::from(j) * 1e-3),
                dynamic_friction_n: 0.0,
                ..Params::default()
            };
            let model = Model::new(&params);
            let threshold = params.atmospheric_pressure_pa + params.static_friction_n / params.piston_area_m2;
            let near = threshold * (1.0 - 1e-15);
            // Twelve pressures an ulp apart at the limit, and the atmospheric one (safe).
            for step in 1..=13 {
                let pressure = if step == 13 {
                    params.atmospheric_pressure_pa
                } else {
                    f64::from_bits(near.to_bits() + step)
                };
                let y = State::from([0.1, 0.0, 0.1 + params.body_cog_offset_m + 0.05, 0.0, pressure]);
                let dense = Dense {
                    t0: 0.0,
                    h: 1e-3,
                    t1: 1e-3,
                    y0: y,
                    y1: y,
                    d: [State::zeros(); 3],
                };
                if !no_guard_fires(&model, &modes, &hop, Timing::Stroke, &dense) {
                    continue;
                }
                safe += 1;
                let positive = (1..64).any(|k| {
                    let g = Simulation::all_guards(
                        &model,
                        &modes,
                        &hop,
                        Timing::Stroke,
                        &dense.at_fraction(f64::from(k) / 64.0),
                    );
                    g.iter().any(|v| *v > 0.0)
                });
                missed += usize::from(positive);
            }
        }
        assert!(safe > 0, "some states are safe");
        assert_eq!(
            missed, 0,
            "the bound called {missed} of {safe} steps safe with a positive guard inside"
        );
    }

    /// The bound holds on random dense outputs: no sample of a linear function leaves it.
    #[test]
    fn the_span_contains_every_sample() {
        let mut seed = 12345u64;
        let mut next = || {
            seed = seed
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            ((seed >> 11) as f64 / (1u64 << 53) as f64) * 2.0 - 1.0
        };
        for _ in 0..20_000 {
            let mut random = || State::from_fn(|_, _| next());
            let d = Dense {
                t0: 0.0,
                h: 1.0,
                t1: 1.0,
                y0: random(),
                y1: random(),
                d: [random() * 3.0, random() * 3.0, random() * 3.0],
            };
            let radius = (d.d[0].abs() + d.d[1].abs() + d.d[2].abs()) * 0.25;
            let a = Span::component(&d, &radius, 0);
            let b = Span::component(&d, &radius, 3);
            let span = a.combine(1.0, -0.7, b);
            let (lo, hi) = (
                span.start.min(span.end) - span.radius,
                span.start.max(span.end) + span.radius,
            );
            for k in 0..=200 {
                let y = d.at_fraction(k as f64 / 200.0);
                let value = y[0] - 0.7 * y[3];
                assert!(
                    lo - 1e-12 <= value && value <= hi + 1e-12,
                    "{value} outside [{lo}, {hi}]"
                );
            }
        }
    }
}
