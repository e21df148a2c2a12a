//! ROS34PW2 (Rang & Angermann 2005): 4-stage, order 3 (embedded 2), L-stable, stiffly accurate W-method.

use super::System;
use crate::model::{Jacobian, State, STATE_LEN};

/// Coefficients of a 4-stage Rosenbrock-W method in the standard form
/// (I - h gamma J) k_i = h f(y0 + sum_j a_ij k_j) + h J sum_j g_ij k_j.
#[derive(Debug, Clone, Copy)]
pub struct Tableau {
    pub gamma: f64,
    pub a: [[f64; 4]; 4],
    pub g: [[f64; 4]; 4],
    pub b: [f64; 4],
    pub b_embedded: [f64; 4],
    /// Order of the embedded solution plus one: the error scales as h^error_order.
    pub error_order: f64,
}

/// The ROS34PW2 tableau.
pub const ROS34PW2: Tableau = Tableau {
    gamma: 4.358_665_215_084_590e-1,
    a: [
        [0.0, 0.0, 0.0, 0.0],
        [8.717_330_430_169_180e-1, 0.0, 0.0, 0.0],
        [8.445_706_001_536_942e-1, -1.129_906_423_648_418_5e-1, 0.0, 0.0],
        [0.0, 0.0, 1.0, 0.0],
    ],
    g: [
        [0.0, 0.0, 0.0, 0.0],
        [-8.717_330_430_169_180e-1, 0.0, 0.0, 0.0],
        [-9.033_805_701_304_408e-1, 5.418_067_238_809_533e-2, 0.0, 0.0],
        [2.421_238_070_609_535e-1, -1.223_250_583_904_514_7, 5.452_602_553_351_021e-1, 0.0],
    ],
    b: [
        2.421_238_070_609_535e-1,
        -1.223_250_583_904_514_7,
        1.545_260_255_335_102,
        4.358_665_215_084_590e-1,
    ],
    b_embedded: [
        3.781_090_314_581_937e-1,
        -9.604_229_221_242_318e-2,
        0.5,
        2.179_332_607_542_295e-1,
    ],
    error_order: 3.0,
};

/// Error tolerances: component i of the local error is measured against
/// `atol[i] + rtol * max(|y0_i|, |y1_i|)`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Tolerance {
    pub rtol: f64,
    pub atol: [f64; STATE_LEN],
}

/// Result of one attempted step.
#[derive(Debug, Clone, Copy)]
pub enum StepOutcome {
    /// The step met the tolerance: new state, its scaled error norm (<= 1).
    Accepted { y1: State, error: f64 },
    /// The step failed the tolerance (or produced a non-finite value): scaled error norm.
    Rejected { error: f64 },
}

/// A Rosenbrock-W stepper with its counters.
#[derive(Debug, Clone)]
pub struct Rosenbrock {
    pub tableau: Tableau,
    pub tolerance: Tolerance,
    pub rhs_evaluations: u64,
    pub jacobian_evaluations: u64,
}

impl Rosenbrock {
    pub fn new(tableau: Tableau, tolerance: Tolerance) -> Self {
        Rosenbrock { tableau, tolerance, rhs_evaluations: 0, jacobian_evaluations: 0 }
    }

    /// Attempts one step of size `h` from `y0`, with `f0 = f(y0)` already known.
    pub fn step<S: System>(&mut self, system: &S, y0: &State, f0: &State, h: f64) -> StepOutcome {
        let tab = &self.tableau;
        let jac = system.jacobian(y0);
        self.jacobian_evaluations += 1;
        let w = Jacobian::identity() - jac * (h * tab.gamma);
        let Some(lu) = w.try_inverse() else {
            return StepOutcome::Rejected { error: f64::INFINITY };
        };
        let mut k = [State::zeros(); 4];
        for i in 0..4 {
            let f = if i == 0 {
                *f0
            } else {
                let mut yi = *y0;
                for (j, kj) in k.iter().enumerate().take(i) {
                    if tab.a[i][j] != 0.0 {
                        yi += kj * tab.a[i][j];
                    }
                }
                self.rhs_evaluations += 1;
                system.rhs(&yi)
            };
            let mut rhs = f * h;
            if i > 0 {
                let mut coupling = State::zeros();
                for (j, kj) in k.iter().enumerate().take(i) {
                    coupling += kj * tab.g[i][j];
                }
                rhs += jac * coupling * h;
            }
            k[i] = lu * rhs;
        }
        let mut y1 = *y0;
        let mut err = State::zeros();
        for i in 0..4 {
            y1 += k[i] * tab.b[i];
            err += k[i] * (tab.b[i] - tab.b_embedded[i]);
        }
        let error = self.error_norm(y0, &y1, &err);
        if error.is_finite() && error <= 1.0 && y1.iter().all(|v| v.is_finite()) {
            StepOutcome::Accepted { y1, error }
        } else {
            StepOutcome::Rejected { error: if error.is_finite() { error } else { f64::INFINITY } }
        }
    }

    fn error_norm(&self, y0: &State, y1: &State, err: &State) -> f64 {
        let tol = &self.tolerance;
        let mut sum = 0.0;
        for i in 0..STATE_LEN {
            let scale = tol.atol[i] + tol.rtol * y0[i].abs().max(y1[i].abs());
            let e = err[i] / scale;
            sum += e * e;
        }
        (sum / STATE_LEN as f64).sqrt()
    }

    /// Proposed next step size from the error of the step just taken.
    pub fn next_step_size(&self, h: f64, error: f64, accepted: bool) -> f64 {
        let exponent = 1.0 / self.tableau.error_order;
        let factor = if error == 0.0 { 5.0 } else { 0.9 * error.powf(-exponent) };
        let factor = if accepted { factor.clamp(0.2, 5.0) } else { factor.clamp(0.1, 0.9) };
        h * factor
    }
}

/// Cubic Hermite interpolant of one step, from the end values and derivatives (order 3,
/// matching the method). `f1` is the right-hand side at the step end, reused as the next
/// step's first stage.
#[derive(Debug, Clone, Copy)]
pub struct Dense {
    pub t0: f64,
    pub h: f64,
    pub y0: State,
    pub y1: State,
    pub f0: State,
    pub f1: State,
}

impl Dense {
    /// State at fraction `theta` in [0, 1] of the step.
    pub fn at_fraction(&self, theta: f64) -> State {
        if theta == 0.0 {
            return self.y0;
        }
        if theta == 1.0 {
            return self.y1;
        }
        let t2 = theta * theta;
        let t3 = t2 * theta;
        let h00 = 2.0 * t3 - 3.0 * t2 + 1.0;
        let h10 = t3 - 2.0 * t2 + theta;
        let h01 = -2.0 * t3 + 3.0 * t2;
        let h11 = t3 - t2;
        self.y0 * h00 + self.f0 * (h10 * self.h) + self.y1 * h01 + self.f1 * (h11 * self.h)
    }

    /// Time at fraction `theta`; exactly the step end for theta = 1.
    pub fn time_at(&self, theta: f64) -> f64 {
        if theta == 1.0 {
            self.t0 + self.h
        } else {
            self.t0 + theta * self.h
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Order conditions of a Rosenbrock method up to order 3 (Hairer & Wanner IV.7).
    #[test]
    fn ros34pw2_satisfies_the_order_conditions() {
        for (weights, order) in [(ROS34PW2.b, 3), (ROS34PW2.b_embedded, 2)] {
            let t = &ROS34PW2;
            let beta = |i: usize, j: usize| t.a[i][j] + t.g[i][j];
            let alpha_sum = |i: usize| (0..4).map(|j| t.a[i][j]).sum::<f64>();
            let beta_sum = |i: usize| (0..4).map(|j| beta(i, j)).sum::<f64>();
            let g = t.gamma;
            let c1: f64 = weights.iter().sum();
            assert!((c1 - 1.0).abs() < 1e-12);
            let c2: f64 = (0..4).map(|i| weights[i] * beta_sum(i)).sum();
            assert!((c2 - (0.5 - g)).abs() < 1e-12);
            if order >= 3 {
                let c3: f64 = (0..4).map(|i| weights[i] * alpha_sum(i).powi(2)).sum();
                assert!((c3 - 1.0 / 3.0).abs() < 1e-12);
                let c4: f64 = (0..4)
                    .map(|i| weights[i] * (0..4).map(|j| beta(i, j) * beta_sum(j)).sum::<f64>())
                    .sum();
                assert!((c4 - (1.0 / 6.0 - g + g * g)).abs() < 1e-12);
            }
        }
    }
}
