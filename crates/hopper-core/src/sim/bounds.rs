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

/// Relative margin a bound must clear, far above the rounding of a guard's evaluation.
const MARGIN: f64 = 1e-12;

/// A linear function of the state over a step: its values at the two ends and a radius that
/// bounds its departure from the straight line between them. The dense output is
/// (1 - s) y0 + s y1 + s (1 - s) (d0 + s d1 + s^2 d2) in the step fraction s, and
/// s (1 - s) <= 1/4 on [0, 1], so component i departs by at most (|d0| + |d1| + |d2|)_i / 4.
#[derive(Clone, Copy)]
struct Span {
    start: f64,
    end: f64,
    radius: f64,
}

impl Span {
    fn new(start: f64, end: f64, radius: f64) -> Self {
        Span { start, end, radius }
    }

    /// `k self + c other` (a linear function again).
    fn combine(self, k: f64, c: f64, other: Span) -> Self {
        Span {
            start: k * self.start + c * other.start,
            end: k * self.end + c * other.end,
            radius: k.abs() * self.radius + c.abs() * other.radius,
        }
    }

    fn margin(&self) -> f64 {
        MARGIN * (self.start.abs() + self.end.abs() + self.radius)
    }

    /// True if the function stays at or below `limit` over the whole step.
    fn below(&self, limit: f64) -> bool {
        self.start.max(self.end) + self.radius + self.margin() <= limit
    }

    /// True if the function stays at or above `limit` over the whole step.
    fn above(&self, limit: f64) -> bool {
        self.start.min(self.end) - self.radius - self.margin() >= limit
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
    let radius = (dense.d[0].abs() + dense.d[1].abs() + dense.d[2].abs()) * 0.25;
    let (y0, y1) = (&dense.y0, &dense.y1);
    let component = |i: usize| Span::new(y0[i], y1[i], radius[i]);
    let foot_y = component(FOOT_Y);
    let foot_v = component(FOOT_V);
    let stroke = Span::new(
        model.stroke(y0),
        model.stroke(y1),
        radius[FOOT_Y] + radius[BODY_Y],
    );
    let stroke_rate = Span::new(
        model.stroke_rate(y0),
        model.stroke_rate(y1),
        radius[FOOT_V] + radius[BODY_V],
    );
    let (kg, bg) = (p.ground_stiffness_n_m, p.ground_damping_n_s_m);
    let (kx, bx) = (p.stop_stiffness_n_m, p.stop_damping_n_s_m);
    // Depth (positive when penetrating), rate and force of each contact.
    let contact = |depth: Span, rate: Span, k: f64, b: f64| (depth, depth.combine(k, b, rate));
    let ground = contact(
        foot_y.combine(-1.0, 0.0, foot_y),
        foot_v.combine(-1.0, 0.0, foot_v),
        kg,
        bg,
    );
    let bottom = contact(
        stroke.combine(-1.0, 0.0, stroke),
        stroke_rate.combine(-1.0, 0.0, stroke_rate),
        kx,
        bx,
    );
    let top_depth = Span::new(stroke.start - p.stroke_m, stroke.end - p.stroke_m, stroke.radius);
    let top = contact(top_depth, stroke_rate, kx, bx);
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
            let gas = |y: &State| p.piston_area_m2 * (y[PRESSURE] - p.atmospheric_pressure_pa);
            let mut needed = Span::new(-gas(y0), -gas(y1), p.piston_area_m2 * radius[PRESSURE]);
            if modes.ground {
                needed = needed.combine(1.0, p.body_mass_kg / (p.leg_mass_kg + p.body_mass_kg), ground.1);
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
        let com = Span::new(
            model.com_velocity(y0),
            model.com_velocity(y1),
            (p.leg_mass_kg * radius[FOOT_V] + p.body_mass_kg * radius[BODY_V])
                / (p.leg_mass_kg + p.body_mass_kg),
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
            let a = Span::new(d.y0[0], d.y1[0], radius[0]);
            let b = Span::new(d.y0[3], d.y1[3], radius[3]);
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
