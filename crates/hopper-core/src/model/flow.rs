//! Compressible flow through the valve orifice and hose (paper eqs 9-13, corrected).

use crate::params::{HoseRegime, Params};

/// Critical pressure ratio (P_down / P_up) below which the flow is choked:
/// (2 / (k + 1))^(k / (k - 1)), 0.528 for k = 1.4 (paper eq 13 prints a value above 1).
pub fn critical_ratio(k: f64) -> f64 {
    (2.0 / (k + 1.0)).powf(k / (k - 1.0))
}

/// Intervals of the subsonic flow table.
const TABLE_INTERVALS: usize = 256;

/// The subsonic flow function tabulated as Psi(r) = w g(w) with w = sqrt(1 - r): g is smooth
/// (analytic) up to r = 1, where Psi itself has a square-root singularity, so a cubic Hermite
/// table in w with exact knot derivatives reproduces Psi to ~1e-11 relative without the two
/// powers per evaluation (the flow is evaluated at every stage of every step).
#[derive(Debug, Clone, Copy)]
struct PsiTable {
    w0: f64,
    h: f64,
    inv_h: f64,
    /// g and dg/dw at each knot.
    knots: [[f64; 2]; TABLE_INTERVALS + 1],
}

impl PsiTable {
    fn new(orifice: &Orifice) -> Self {
        let w0 = (1.0 - orifice.ratio_linear).sqrt();
        let w1 = (1.0 - orifice.ratio_critical).sqrt();
        let h = (w1 - w0) / TABLE_INTERVALS as f64;
        let mut knots = [[0.0; 2]; TABLE_INTERVALS + 1];
        for (i, knot) in knots.iter_mut().enumerate() {
            let w = w0 + h * i as f64;
            let (psi, dpsi_dr) = orifice.psi_subsonic(1.0 - w * w);
            let dpsi_dw = -2.0 * w * dpsi_dr;
            *knot = [psi / w, (dpsi_dw * w - psi) / (w * w)];
        }
        PsiTable {
            w0,
            h,
            inv_h: 1.0 / h,
            knots,
        }
    }

    /// g(w).
    #[inline(always)]
    fn eval(&self, w: f64) -> f64 {
        let u = ((w - self.w0) * self.inv_h).max(0.0);
        let i = (u as usize).min(TABLE_INTERVALS - 1);
        let t = u - i as f64;
        let [g0, d0] = self.knots[i];
        let [g1, d1] = self.knots[i + 1];
        let (t2, t3) = (t * t, t * t * t);
        (2.0 * t3 - 3.0 * t2 + 1.0) * g0
            + (t3 - 2.0 * t2 + t) * self.h * d0
            + (3.0 * t2 - 2.0 * t3) * g1
            + (t3 - t2) * self.h * d1
    }
}

/// Mass flow through the valve and hose, `mdot(P_up, P_down)` in kg/s, with its derivatives.
#[derive(Debug, Clone, Copy)]
pub struct Orifice {
    /// C_f A_v / sqrt(T), m^2 / sqrt(K).
    gain: f64,
    /// Hose attenuation exponent constant c_h in phi(P_up) = exp(-c_h / P_up), Pa.
    hose_pa: f64,
    k: f64,
    c1: f64,
    c2: f64,
    ratio_critical: f64,
    ratio_linear: f64,
    /// Psi at the linearisation ratio, divided by (1 - ratio_linear).
    linear_slope: f64,
    /// The supply pressure and its attenuation phi, dphi/dP: the upstream pressure of every
    /// supply flow, so its exponential is computed once.
    supply_pa: f64,
    supply_attenuation: (f64, f64),
    table: Option<PsiTable>,
}

impl Orifice {
    /// Precomputes the flow constants of a (validated) parameter set.
    pub fn new(p: &Params) -> Self {
        let k = p.heat_capacity_ratio;
        let r = p.gas_constant_j_kg_k;
        let c1 = (k / r * (2.0 / (k + 1.0)).powf((k + 1.0) / (k - 1.0))).sqrt();
        let c2 = (2.0 * k / (r * (k - 1.0))).sqrt();
        let ratio_linear = p.flow_linearisation_ratio;
        let gain = p.discharge_coefficient * p.valve_port_area_m2 / p.air_temperature_k.sqrt();
        let mut orifice = Orifice {
            gain,
            hose_pa: 0.0,
            k,
            c1,
            c2,
            ratio_critical: critical_ratio(k),
            ratio_linear,
            linear_slope: 0.0,
            supply_pa: f64::NAN,
            supply_attenuation: (1.0, 0.0),
            table: None,
        };
        orifice.linear_slope = orifice.psi_subsonic(ratio_linear).0 / (1.0 - ratio_linear);
        orifice.hose_pa = hose_attenuation_pa(p, &orifice);
        orifice.supply_attenuation = orifice.attenuation_uncached(p.supply_pressure_pa);
        orifice.supply_pa = p.supply_pressure_pa;
        orifice.table = Some(PsiTable::new(&orifice));
        orifice
    }

    /// Normalised flow function Psi(r) (paper eqs 11-12) and dPsi/dr.
    pub fn psi(&self, ratio: f64) -> (f64, f64) {
        if ratio <= self.ratio_critical {
            (self.c1, 0.0)
        } else if ratio < self.ratio_linear {
            // Exact: this path serves the Jacobian, once per step; the table serves the values.
            self.psi_subsonic(ratio)
        } else if ratio < 1.0 {
            (self.linear_slope * (1.0 - ratio), -self.linear_slope)
        } else {
            (0.0, 0.0)
        }
    }

    fn psi_subsonic(&self, ratio: f64) -> (f64, f64) {
        let k = self.k;
        let a = ratio.powf(1.0 / k);
        // r^((k - 1) / k) = r / r^(1 / k): one power instead of two (the flow is evaluated at
        // every stage of every step while the valve is open).
        let b = ratio / a;
        let s = (1.0 - b).max(0.0).sqrt();
        let value = self.c2 * a * s;
        let da = a / (k * ratio);
        let db = b * (k - 1.0) / (k * ratio);
        let derivative = self.c2 * (da * s - a * db / (2.0 * s.max(1e-300)));
        (value, derivative)
    }

    /// Psi(r) alone, without its derivative (for the right-hand side).
    #[inline(always)]
    fn psi_value(&self, ratio: f64) -> f64 {
        if ratio <= self.ratio_critical {
            self.c1
        } else if ratio < self.ratio_linear {
            match &self.table {
                Some(table) => {
                    let w = (1.0 - ratio).sqrt();
                    w * table.eval(w)
                }
                None => self.psi_subsonic(ratio).0,
            }
        } else if ratio < 1.0 {
            self.linear_slope * (1.0 - ratio)
        } else {
            0.0
        }
    }

    /// Hose attenuation phi(P_up) = exp(-c_h / P_up) (paper eq 9) and its derivative.
    #[inline]
    pub fn attenuation(&self, p_up: f64) -> (f64, f64) {
        if p_up == self.supply_pa {
            self.supply_attenuation
        } else {
            self.attenuation_uncached(p_up)
        }
    }

    fn attenuation_uncached(&self, p_up: f64) -> (f64, f64) {
        let phi = (-self.hose_pa / p_up).exp();
        (phi, phi * self.hose_pa / (p_up * p_up))
    }

    /// Mass flow from `p_up` to `p_down` (kg/s, zero if p_down >= p_up), without derivatives.
    #[inline(always)]
    pub fn mass_flow_value(&self, p_up: f64, p_down: f64) -> f64 {
        if p_down >= p_up || self.gain == 0.0 {
            return 0.0;
        }
        let phi = if p_up == self.supply_pa {
            self.supply_attenuation.0
        } else {
            (-self.hose_pa / p_up).exp()
        };
        self.gain * phi * p_up * self.psi_value(p_down / p_up)
    }

    /// Mass flow from `p_up` to `p_down` (kg/s, zero if p_down >= p_up) and its partial
    /// derivatives with respect to p_up and p_down.
    pub fn mass_flow(&self, p_up: f64, p_down: f64) -> (f64, f64, f64) {
        if p_down >= p_up || self.gain == 0.0 {
            return (0.0, 0.0, 0.0);
        }
        let ratio = p_down / p_up;
        let (psi, dpsi) = self.psi(ratio);
        let (phi, dphi) = self.attenuation(p_up);
        let flow = self.gain * phi * p_up * psi;
        let d_up = self.gain * ((dphi * p_up + phi) * psi - phi * ratio * dpsi);
        let d_down = self.gain * phi * dpsi;
        (flow, d_up, d_down)
    }

    /// Attenuation constant c_h (Pa) of the hose.
    pub fn hose_constant_pa(&self) -> f64 {
        self.hose_pa
    }
}

/// c_h = R_t R T L_t / (2 C) for the parameter set's hose regime.
fn hose_attenuation_pa(p: &Params, orifice: &Orifice) -> f64 {
    let mu = p.air_viscosity_pa_s;
    let d = p.hose_diameter_m;
    let per_resistance =
        p.gas_constant_j_kg_k * p.air_temperature_k * p.hose_length_m / (2.0 * p.speed_of_sound_m_s);
    let laminar = 32.0 * mu / (d * d);
    match p.hose_flow_regime {
        HoseRegime::Laminar => laminar * per_resistance,
        HoseRegime::Turbulent => {
            // Reynolds number of the nominal choked supply flow, which itself depends on the
            // attenuation: solve phi = exp(-c(Re(phi)) / P_s) by bisection (monotone in phi).
            let ps = p.supply_pressure_pa;
            let unattenuated = orifice.gain * ps * orifice.c1;
            let resistance = |phi: f64| {
                let reynolds = 4.0 * unattenuated * phi / (std::f64::consts::PI * d * mu);
                0.158 * mu * reynolds.powf(0.75) / (d * d)
            };
            let residual = |phi: f64| phi - (-resistance(phi) * per_resistance / ps).exp();
            let (mut lo, mut hi) = (0.0_f64, 1.0_f64);
            if residual(hi) <= 0.0 {
                return resistance(hi) * per_resistance;
            }
            for _ in 0..80 {
                let mid = 0.5 * (lo + hi);
                if residual(mid) > 0.0 {
                    hi = mid;
                } else {
                    lo = mid;
                }
            }
            resistance(hi) * per_resistance
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn table_matches_the_exact_flow_function() {
        let o = Orifice::new(&Params::default());
        let n = 20_000;
        let mut worst = 0.0_f64;
        for i in 1..n {
            let r = o.ratio_critical + (o.ratio_linear - o.ratio_critical) * i as f64 / n as f64;
            let exact = o.psi_subsonic(r).0;
            worst = worst.max(((o.psi_value(r) - exact) / exact).abs());
        }
        assert!(worst < 5e-11, "value {worst:e}");
    }

    #[test]
    fn critical_ratio_of_air() {
        assert!((critical_ratio(1.4) - 0.528282).abs() < 1e-6);
    }

    #[test]
    fn psi_is_continuous_at_the_critical_ratio() {
        let o = Orifice::new(&Params::default());
        let rc = o.ratio_critical;
        let below = o.psi(rc).0;
        let above = o.psi_subsonic(rc * (1.0 + 1e-12)).0;
        assert!((below - above).abs() < 1e-9 * below, "{below} vs {above}");
        let rl = o.ratio_linear;
        assert!((o.psi_subsonic(rl).0 - o.psi(rl).0).abs() < 1e-12);
    }

    #[test]
    fn value_path_matches_the_full_flow() {
        let o = Orifice::new(&Params::default());
        for (up, down) in [
            (2.3922e5, 1.0e5),
            (2.3922e5, 2.0e5),
            (2.4e5, 2.3995e5),
            (1.5e5, 1.013e5),
            (1.0e5, 1.1e5),
        ] {
            let full = o.mass_flow(up, down).0;
            let value = o.mass_flow_value(up, down);
            assert!(
                (full - value).abs() <= 5e-11 * full.abs().max(1e-300),
                "{full} vs {value}"
            );
        }
    }

    #[test]
    fn derivatives_match_finite_differences() {
        let o = Orifice::new(&Params::default());
        for (up, down) in [
            (2.4e5, 1.0e5),
            (2.4e5, 2.0e5),
            (2.4e5, 2.3995e5),
            (1.5e5, 1.013e5),
        ] {
            let (_, d_up, d_down) = o.mass_flow(up, down);
            let h = 1e-3;
            let fd_up = (o.mass_flow(up + h, down).0 - o.mass_flow(up - h, down).0) / (2.0 * h);
            let fd_down = (o.mass_flow(up, down + h).0 - o.mass_flow(up, down - h).0) / (2.0 * h);
            assert!(
                (d_up - fd_up).abs() <= 1e-5 * fd_up.abs().max(1e-12),
                "{d_up} {fd_up}"
            );
            assert!(
                (d_down - fd_down).abs() <= 1e-5 * fd_down.abs().max(1e-12),
                "{d_down} {fd_down}"
            );
        }
    }
}
