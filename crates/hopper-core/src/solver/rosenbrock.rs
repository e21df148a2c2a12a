//! Rosenbrock methods for the smooth phases between events.
//!
//! The stepper runs Rodas5P (Steinebach 2023, "Construction of Rosenbrock-Wanner method
//! Rodas5P and numerical benchmarks within the Julia Differential Equations package", BIT
//! Numer. Math. 63:27; coefficients as published with OrdinaryDiffEq.jl): 8 stages, order 5
//! with an embedded order-4 solution, L-stable, stiffly accurate, with its own order-4 dense
//! output. It is written in the transformed form of Hairer & Wanner (IV.7.25), in which every
//! stage costs one right-hand side and one solve with the LU factors of
//! W = I / (h gamma) - J; no products with J are needed.
//!
//! ROS34PW2 (Rang & Angermann 2005), the method used before, is kept in the standard form as
//! a reference tableau for the order-condition tests.

// Index loops over stages and matrix entries read as the tableau and the algorithm.
#![allow(clippy::needless_range_loop)]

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

#[allow(clippy::excessive_precision)] // the published digits
/// The ROS34PW2 tableau (order 3, embedded 2, 4 stages, L-stable, stiffly accurate).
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
        [
            2.421_238_070_609_535e-1,
            -1.223_250_583_904_514_7,
            5.452_602_553_351_021e-1,
            0.0,
        ],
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

/// Stages of [`RODAS5P`].
pub const STAGES: usize = 8;
/// Vectors of the dense output beyond the step ends.
pub const DENSE_VECTORS: usize = 3;

/// A Rosenbrock method in the transformed form (Hairer & Wanner IV.7.25), autonomous case:
/// (I / (h gamma) - J) u_i = f(y0 + sum_{j<i} a_ij u_j) + sum_{j<i} (c_ij / h) u_j,
/// y1 = y0 + sum_j m_j u_j, error estimate sum_j e_j u_j, and dense output
/// y(theta) = (1 - theta) y0 + theta (y1 + (1 - theta) (d_0 + theta (d_1 + theta d_2))),
/// d_r = sum_j dense_r,j u_j.
#[derive(Debug, Clone, Copy)]
pub struct Method {
    pub gamma: f64,
    pub a: [[f64; STAGES]; STAGES],
    pub c: [[f64; STAGES]; STAGES],
    pub m: [f64; STAGES],
    /// Weights of the error estimate: m minus the embedded solution's weights.
    pub e: [f64; STAGES],
    pub dense: [[f64; STAGES]; DENSE_VECTORS],
    /// Order of the embedded solution plus one: the error scales as h^error_order.
    pub error_order: f64,
}

const A61: f64 = -7.502_846_399_306_121;
const A62: f64 = 2.561_846_144_803_919;
const A63: f64 = -11.627_539_656_261_098;
const A64: f64 = -0.182_687_676_599_422_56;
const A65: f64 = 0.030_198_172_008_377_946;

#[allow(clippy::excessive_precision)] // the published digits
/// Rodas5P. Stages 7 and 8 evaluate at the stage-6 and stage-7 solutions (stiffly
/// accurate), the solution is the stage-8 argument plus u_8 and the error estimate is u_8.
pub const RODAS5P: Method = Method {
    gamma: 0.211_937_563_194_290_14,
    a: [
        [0.0; STAGES],
        [3.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0],
        [
            2.849_394_379_747_939,
            0.458_422_422_044_639_23,
            0.0,
            0.0,
            0.0,
            0.0,
            0.0,
            0.0,
        ],
        [
            -6.954_028_509_809_101,
            2.489_845_061_869_568,
            -10.358_996_098_473_584,
            0.0,
            0.0,
            0.0,
            0.0,
            0.0,
        ],
        [
            2.802_998_627_562_896_4,
            0.507_246_473_622_820_6,
            -0.398_831_254_177_052_4,
            -0.047_211_872_304_046_41,
            0.0,
            0.0,
            0.0,
            0.0,
        ],
        [A61, A62, A63, A64, A65, 0.0, 0.0, 0.0],
        [A61, A62, A63, A64, A65, 1.0, 0.0, 0.0],
        [A61, A62, A63, A64, A65, 1.0, 1.0, 0.0],
    ],
    c: [
        [0.0; STAGES],
        [-14.155_112_264_123_755, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0],
        [
            -17.972_960_358_859_52,
            -2.859_693_295_451_294,
            0.0,
            0.0,
            0.0,
            0.0,
            0.0,
            0.0,
        ],
        [
            147.121_502_757_117_16,
            -1.412_214_027_182_13,
            71.689_402_513_023_58,
            0.0,
            0.0,
            0.0,
            0.0,
            0.0,
        ],
        [
            165.435_170_248_716_76,
            -0.459_282_345_649_112_6,
            42.909_383_369_586_03,
            -5.961_986_721_573_306,
            0.0,
            0.0,
            0.0,
            0.0,
        ],
        [
            24.854_864_614_690_072,
            -3.000_922_700_283_218_6,
            47.493_111_002_076_8,
            5.581_419_782_155_812_5,
            -0.661_069_182_524_947_1,
            0.0,
            0.0,
            0.0,
        ],
        [
            30.912_732_140_285_99,
            -3.120_824_334_993_797_4,
            77.799_546_460_708_92,
            34.286_460_282_947_83,
            -19.097_331_116_725_623,
            -28.087_943_162_872_662,
            0.0,
            0.0,
        ],
        [
            37.802_771_233_905_63,
            -3.257_196_902_907_227_6,
            112.269_188_494_963_27,
            66.934_723_124_404_7,
            -40.066_189_370_910_02,
            -54.667_802_628_779_68,
            -9.488_616_523_096_27,
            0.0,
        ],
    ],
    m: [A61, A62, A63, A64, A65, 1.0, 1.0, 1.0],
    e: [0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0],
    dense: [
        [
            25.948_786_856_663_858,
            -2.557_972_484_584_623_5,
            10.433_815_404_888_879,
            -2.367_925_102_268_520_4,
            0.524_948_541_321_073,
            1.124_108_831_045_040_4,
            0.427_287_619_443_187_4,
            -0.172_022_210_701_554_93,
        ],
        [
            -9.915_688_506_951_71,
            -0.968_994_459_411_515_4,
            3.043_803_724_297_845_3,
            -24.495_224_566_215_796,
            20.176_138_334_709_044,
            15.980_663_614_246_51,
            -6.789_040_303_419_874,
            -6.710_236_069_923_372,
        ],
        [
            11.419_903_575_922_262,
            2.887_964_514_613_699_4,
            72.921_379_959_960_29,
            80.125_118_346_226_43,
            -52.072_871_366_152_654,
            -59.789_936_252_667_29,
            -0.155_826_842_827_519_13,
            4.883_087_185_713_722,
        ],
    ],
    error_order: 5.0,
};

/// Error tolerances: component i of the local error is measured against
/// `atol[i] + rtol * max(|y0_i|, |y1_i|)`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Tolerance {
    pub rtol: f64,
    pub atol: [f64; STATE_LEN],
}

impl Tolerance {
    /// The scale of component `i` of a step's local error from `y0` to `y1`.
    #[inline(always)]
    pub fn scale(&self, i: usize, y0: &State, y1: &State) -> f64 {
        self.atol[i] + self.rtol * y0[i].abs().max(y1[i].abs())
    }
}

/// Result of one attempted step.
#[allow(clippy::large_enum_variant)] // returned by value on the hot path; boxing would allocate
#[derive(Debug, Clone, Copy)]
pub enum StepOutcome {
    /// The step met the tolerance: its dense output (y1 at its end) and scaled error norm (<= 1).
    Accepted { dense: Dense, error: f64 },
    /// The step failed the tolerance (or produced a non-finite value): scaled error norm.
    Rejected { error: f64 },
}

/// LU factors (partial pivoting) of an n x n matrix, rows stored as arrays.
#[derive(Debug, Clone, Copy)]
struct Lu<const N: usize> {
    /// Unit-lower factor below the diagonal, upper factor on and above it.
    m: [[f64; N]; N],
    /// Reciprocals of the pivots.
    inv_diag: [f64; N],
    perm: [usize; N],
}

impl<const N: usize> Lu<N> {
    #[inline(always)]
    fn factor(mut m: [[f64; N]; N]) -> Option<Self> {
        let mut perm: [usize; N] = std::array::from_fn(|i| i);
        let mut inv_diag = [0.0; N];
        for k in 0..N {
            let mut p = k;
            let mut best = m[k][k].abs();
            for (i, row) in m.iter().enumerate().skip(k + 1) {
                if row[k].abs() > best {
                    best = row[k].abs();
                    p = i;
                }
            }
            if !(best > 0.0 && best.is_finite()) {
                return None;
            }
            if p != k {
                m.swap(p, k);
                perm.swap(p, k);
            }
            let inv = 1.0 / m[k][k];
            inv_diag[k] = inv;
            let pivot_row = m[k];
            for row in m.iter_mut().skip(k + 1) {
                let l = row[k] * inv;
                row[k] = l;
                for j in k + 1..N {
                    row[j] -= l * pivot_row[j];
                }
            }
        }
        Some(Lu { m, inv_diag, perm })
    }

    #[inline(always)]
    fn solve(&self, b: &[f64; N]) -> [f64; N] {
        let mut x = [0.0; N];
        for i in 0..N {
            let mut s = b[self.perm[i]];
            for j in 0..i {
                s -= self.m[i][j] * x[j];
            }
            x[i] = s;
        }
        for i in (0..N).rev() {
            let mut s = x[i];
            for j in i + 1..N {
                s -= self.m[i][j] * x[j];
            }
            x[i] = s * self.inv_diag[i];
        }
        x
    }
}

/// The factors of W = d I - J, d = 1 / (h gamma).
///
/// When rows 0 and 2 of J are the unit rows of dy/dt = v (the hopper's positions), the two
/// position unknowns are eliminated exactly (x0 = (b0 + x1) / d, x2 = (b2 + x3) / d) and only
/// the 3 x 3 Schur complement in (x1, x3, x4) is factored; otherwise the full 5 x 5 matrix is.
#[derive(Debug, Clone, Copy)]
enum Factors {
    Kinematic {
        inv_d: f64,
        col0: [f64; 3],
        col2: [f64; 3],
        lu: Lu<3>,
    },
    Full(Lu<STATE_LEN>),
}

const REDUCED: [usize; 3] = [1, 3, 4];

impl Factors {
    #[inline(always)]
    fn new(jac: &Jacobian, d: f64) -> Option<Self> {
        let unit_row =
            |r: usize, one: usize| (0..STATE_LEN).all(|c| jac[(r, c)] == if c == one { 1.0 } else { 0.0 });
        if unit_row(0, 1) && unit_row(2, 3) {
            let inv_d = 1.0 / d;
            // W[r][c] = d delta_rc - J[r][c]; columns 0 and 2 fold into columns 1 and 3.
            let w = |r: usize, c: usize| {
                if r == c {
                    d - jac[(r, c)]
                } else {
                    -jac[(r, c)]
                }
            };
            let col0 = REDUCED.map(|r| w(r, 0));
            let col2 = REDUCED.map(|r| w(r, 2));
            let reduced = [0, 1, 2].map(|i| {
                let r = REDUCED[i];
                [w(r, 1) + col0[i] * inv_d, w(r, 3) + col2[i] * inv_d, w(r, 4)]
            });
            Some(Factors::Kinematic {
                inv_d,
                col0,
                col2,
                lu: Lu::factor(reduced)?,
            })
        } else {
            let mut w = [[0.0; STATE_LEN]; STATE_LEN];
            for (i, row) in w.iter_mut().enumerate() {
                for (j, v) in row.iter_mut().enumerate() {
                    *v = -jac[(i, j)];
                }
                row[i] += d;
            }
            Some(Factors::Full(Lu::factor(w)?))
        }
    }

    /// W^-1, column by column from the factors.
    fn inverse(&self) -> [[f64; STATE_LEN]; STATE_LEN] {
        let mut inverse = [[0.0; STATE_LEN]; STATE_LEN];
        for col in 0..STATE_LEN {
            let mut e = State::zeros();
            e[col] = 1.0;
            let x = self.solve(&e);
            for (row, v) in inverse.iter_mut().zip(x.iter()) {
                row[col] = *v;
            }
        }
        inverse
    }

    #[inline(always)]
    fn solve(&self, b: &State) -> State {
        match self {
            Factors::Kinematic {
                inv_d,
                col0,
                col2,
                lu,
            } => {
                let (b0, b2) = (b[0] * inv_d, b[2] * inv_d);
                let rhs = [0, 1, 2].map(|i| b[REDUCED[i]] - col0[i] * b0 - col2[i] * b2);
                let [x1, x3, x4] = lu.solve(&rhs);
                State::from([b0 + x1 * inv_d, x1, b2 + x3 * inv_d, x3, x4])
            }
            Factors::Full(lu) => State::from(lu.solve(&(*b).into())),
        }
    }
}

/// A Rosenbrock stepper (Rodas5P) with its counters.
#[derive(Debug, Clone)]
pub struct Rosenbrock {
    pub tolerance: Tolerance,
    pub rhs_evaluations: u64,
    pub jacobian_evaluations: u64,
    /// ln of the error norm of the previous accepted step (for the PI step-size controller).
    previous_log_error: Option<f64>,
}

impl Rosenbrock {
    /// The method every step uses.
    pub const METHOD: Method = RODAS5P;

    pub fn new(tolerance: Tolerance) -> Self {
        Rosenbrock {
            tolerance,
            rhs_evaluations: 0,
            jacobian_evaluations: 0,
            previous_log_error: None,
        }
    }

    /// Forgets the step history (after a discontinuity the previous error says nothing).
    pub fn reset_history(&mut self) {
        self.previous_log_error = None;
    }

    /// Attempts one step of size `h` from `y0` at time `t0`, with `f0 = f(y0)` already known.
    #[inline(always)]
    pub fn step<S: System>(&mut self, system: &S, t0: f64, y0: &State, f0: &State, h: f64) -> StepOutcome {
        let jac = system.jacobian(y0);
        self.jacobian_evaluations += 1;
        self.rhs_evaluations += STAGES as u64 - 1;
        // The solve is chosen once per step, so the stage loop is compiled for each kind.
        match Factors::new(&jac, 1.0 / (h * Self::METHOD.gamma)) {
            Some(w @ Factors::Kinematic { .. }) => {
                // Eight solves per step are on the stages' critical path: form W^-1 once
                // (through the pivoted 3 x 3 factors) so that each is one matrix-vector product.
                let inverse = w.inverse();
                self.stages(system, t0, y0, f0, h, |b| {
                    std::array::from_fn(|i| (0..STATE_LEN).map(|j| inverse[i][j] * b[j]).sum())
                })
            }
            Some(Factors::Full(lu)) => self.stages(system, t0, y0, f0, h, |b| lu.solve(b)),
            None => StepOutcome::Rejected { error: f64::INFINITY },
        }
    }

    /// The stages, solution, error estimate and dense output of one step; `solve` applies
    /// W^-1. Plain arrays and the constant coefficients let the loops unroll completely.
    #[inline(always)]
    fn stages<S: System, F: Fn(&[f64; STATE_LEN]) -> [f64; STATE_LEN]>(
        &self,
        system: &S,
        t0: f64,
        y0: &State,
        f0: &State,
        h: f64,
        solve: F,
    ) -> StepOutcome {
        const M: Method = Rosenbrock::METHOD;
        type V = [f64; STATE_LEN];
        let y0a: V = (*y0).into();
        let inv_h = 1.0 / h;
        let mut u: [V; STAGES] = [[0.0; STATE_LEN]; STAGES];
        u[0] = solve(&(*f0).into());
        for i in 1..STAGES {
            let mut yi = y0a;
            for j in 0..i {
                let a = M.a[i][j];
                if a != 0.0 {
                    for k in 0..STATE_LEN {
                        yi[k] += a * u[j][k];
                    }
                }
            }
            let mut r: V = system.rhs(&State::from(yi)).into();
            for j in 0..i {
                let c = M.c[i][j];
                if c != 0.0 {
                    let c = c * inv_h;
                    for k in 0..STATE_LEN {
                        r[k] += c * u[j][k];
                    }
                }
            }
            u[i] = solve(&r);
        }
        let mut y1 = y0a;
        let mut err = [0.0; STATE_LEN];
        for j in 0..STAGES {
            let (m, e) = (M.m[j], M.e[j]);
            for k in 0..STATE_LEN {
                if m != 0.0 {
                    y1[k] += m * u[j][k];
                }
                if e != 0.0 {
                    err[k] += e * u[j][k];
                }
            }
        }
        let (y1, err) = (State::from(y1), State::from(err));
        let error = self.error_norm(y0, &y1, &err);
        if error.is_finite() && error <= 1.0 && y1.iter().all(|v| v.is_finite()) {
            let mut d = [[0.0; STATE_LEN]; DENSE_VECTORS];
            for (r, dr) in d.iter_mut().enumerate() {
                for j in 0..STAGES {
                    let w = M.dense[r][j];
                    for k in 0..STATE_LEN {
                        dr[k] += w * u[j][k];
                    }
                }
            }
            let d = d.map(State::from);
            StepOutcome::Accepted {
                dense: Dense {
                    t0,
                    h,
                    t1: t0 + h,
                    y0: *y0,
                    y1,
                    d,
                },
                error,
            }
        } else {
            StepOutcome::Rejected {
                error: if error.is_finite() { error } else { f64::INFINITY },
            }
        }
    }

    fn error_norm(&self, y0: &State, y1: &State, err: &State) -> f64 {
        let mut sum = 0.0;
        for i in 0..STATE_LEN {
            let e = err[i] / self.tolerance.scale(i, y0, y1);
            sum += e * e;
        }
        (sum / STATE_LEN as f64).sqrt()
    }

    /// Proposed next step size from the error of the step just taken. Accepted steps use a
    /// PI controller (Gustafsson) once a previous accepted error is known.
    pub fn next_step_size(&mut self, h: f64, error: f64, accepted: bool) -> f64 {
        let k = Self::METHOD.error_order;
        let error = error.max(1e-10);
        if !accepted {
            let factor = (0.9 * error.powf(-1.0 / k)).clamp(0.1, 0.9);
            return h * factor;
        }
        // error^(-0.7/k) prev^(0.4/k) from one logarithm per step (the controller runs at
        // every step; two powers cost as much as a right-hand side).
        let log_error = error.ln();
        let factor = match self.previous_log_error {
            Some(log_prev) => 0.9 * ((-0.7 * log_error + 0.4 * log_prev) / k).exp(),
            None => 0.9 * (-log_error / k).exp(),
        };
        self.previous_log_error = Some(log_error);
        h * factor.clamp(0.2, 6.0)
    }
}

/// Dense output of one step: y(theta) = (1 - theta) y0 + theta (y1 + (1 - theta)
/// (d_0 + theta (d_1 + theta d_2))), the method's own interpolant.
#[derive(Debug, Clone, Copy)]
pub struct Dense {
    pub t0: f64,
    pub h: f64,
    /// End time, returned exactly for theta = 1 (a step cut to a stop time ends on it).
    pub t1: f64,
    pub y0: State,
    pub y1: State,
    pub d: [State; DENSE_VECTORS],
}

impl Dense {
    /// State at fraction `theta` in [0, 1] of the step; exactly y0 and y1 at the ends.
    #[inline(always)]
    pub fn at_fraction(&self, theta: f64) -> State {
        if theta == 0.0 {
            return self.y0;
        }
        if theta == 1.0 {
            return self.y1;
        }
        let t1 = 1.0 - theta;
        let inner = self.d[0] + (self.d[1] + self.d[2] * theta) * theta;
        self.y0 * t1 + (self.y1 + inner * t1) * theta
    }

    /// Time derivative dy/dt of the interpolant at fraction `theta`.
    pub fn derivative_at_fraction(&self, theta: f64) -> State {
        let q = self.d[0] + (self.d[1] + self.d[2] * theta) * theta;
        let dq = self.d[1] + self.d[2] * (2.0 * theta);
        (self.y1 - self.y0 + q * (1.0 - 2.0 * theta) + dq * (theta * (1.0 - theta))) / self.h
    }

    /// Component `i` of [`Dense::derivative_at_fraction`], for cheap scalar root finding.
    #[inline(always)]
    pub fn derivative_component(&self, theta: f64, i: usize) -> f64 {
        let q = self.d[0][i] + (self.d[1][i] + self.d[2][i] * theta) * theta;
        let dq = self.d[1][i] + self.d[2][i] * (2.0 * theta);
        (self.y1[i] - self.y0[i] + q * (1.0 - 2.0 * theta) + dq * (theta * (1.0 - theta))) / self.h
    }

    /// Time at fraction `theta`; exactly the step end for theta = 1.
    pub fn time_at(&self, theta: f64) -> f64 {
        if theta == 1.0 {
            self.t1
        } else {
            self.t0 + theta * self.h
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Rooted trees as lists of subtrees, all trees of each order up to `max`.
    #[derive(Debug, Clone)]
    struct Tree(Vec<Tree>);

    impl Tree {
        fn order(&self) -> usize {
            1 + self.0.iter().map(Tree::order).sum::<usize>()
        }
        fn factorial(&self) -> f64 {
            self.order() as f64 * self.0.iter().map(Tree::factorial).product::<f64>()
        }
    }

    fn trees(max: usize) -> Vec<Tree> {
        // Trees of order n: a root with a multiset of subtrees of total order n - 1. Build
        // multisets as non-increasing sequences of indices into the list of smaller trees.
        let mut all: Vec<Tree> = vec![Tree(vec![])];
        for n in 2..=max {
            let smaller = all.clone();
            let mut found = Vec::new();
            fn extend(
                smaller: &[Tree],
                remaining: usize,
                max_index: usize,
                current: &mut Vec<usize>,
                out: &mut Vec<Tree>,
            ) {
                if remaining == 0 {
                    out.push(Tree(current.iter().map(|&i| smaller[i].clone()).collect()));
                    return;
                }
                for i in (0..=max_index.min(smaller.len() - 1)).rev() {
                    let o = smaller[i].order();
                    if o <= remaining {
                        current.push(i);
                        extend(smaller, remaining - o, i, current, out);
                        current.pop();
                    }
                }
            }
            extend(&smaller, n - 1, smaller.len() - 1, &mut Vec::new(), &mut found);
            all.extend(found);
        }
        all
    }

    /// Elementary weights of a Rosenbrock method in the standard form with beta = alpha +
    /// Gamma (diagonal gamma included): the order conditions read sum_i b_i Phi_i(t) = 1 / t!.
    fn phi(t: &Tree, alpha: &[Vec<f64>], beta: &[Vec<f64>]) -> Vec<f64> {
        let s = alpha.len();
        match t.0.len() {
            0 => vec![1.0; s],
            1 => {
                let inner = phi(&t.0[0], alpha, beta);
                (0..s)
                    .map(|i| (0..=i).map(|j| beta[i][j] * inner[j]).sum())
                    .collect()
            }
            _ => {
                let mut out = vec![1.0; s];
                for child in &t.0 {
                    let inner = phi(child, alpha, beta);
                    for (i, o) in out.iter_mut().enumerate() {
                        *o *= (0..i).map(|j| alpha[i][j] * inner[j]).sum::<f64>();
                    }
                }
                out
            }
        }
    }

    fn check_order(alpha: &[Vec<f64>], beta: &[Vec<f64>], b: &[f64], order: usize, tol: f64) {
        let all = trees(order + 1);
        let mut worst_above = 0.0_f64;
        for t in &all {
            let value: f64 = phi(t, alpha, beta).iter().zip(b).map(|(p, w)| p * w).sum();
            let residual = value - 1.0 / t.factorial();
            if t.order() <= order {
                assert!(
                    residual.abs() < tol,
                    "order {} condition {t:?}: residual {residual:e}",
                    t.order()
                );
            } else {
                worst_above = worst_above.max(residual.abs());
            }
        }
        assert!(worst_above > 1e-6, "the weights are of order above {order}");
    }

    /// Standard-form coefficients (alpha, beta = alpha + Gamma) and weights of a transformed
    /// method: Gamma^-1 = I / gamma - C, alpha = A Gamma, b = m Gamma.
    fn standard_form(m: &Method, weights: &[f64; STAGES]) -> (Vec<Vec<f64>>, Vec<Vec<f64>>, Vec<f64>) {
        let s = STAGES;
        let mut gamma_inv = vec![vec![0.0; s]; s];
        for i in 0..s {
            for j in 0..i {
                gamma_inv[i][j] = -m.c[i][j];
            }
            gamma_inv[i][i] = 1.0 / m.gamma;
        }
        // Invert the lower-triangular Gamma^-1 by forward substitution, column by column.
        let mut gamma = vec![vec![0.0; s]; s];
        for col in 0..s {
            for i in col..s {
                let rhs = if i == col { 1.0 } else { 0.0 };
                let sum: f64 = (col..i).map(|k| gamma_inv[i][k] * gamma[k][col]).sum();
                gamma[i][col] = (rhs - sum) / gamma_inv[i][i];
            }
        }
        let prod = |left: &[f64]| -> Vec<f64> {
            (0..s)
                .map(|j| (0..s).map(|k| left[k] * gamma[k][j]).sum())
                .collect()
        };
        let alpha: Vec<Vec<f64>> = (0..s).map(|i| prod(&m.a[i])).collect();
        let beta: Vec<Vec<f64>> = (0..s)
            .map(|i| (0..s).map(|j| alpha[i][j] + gamma[i][j]).collect())
            .collect();
        (alpha, beta, prod(weights))
    }

    #[test]
    fn tree_counts() {
        let all = trees(6);
        let counts: Vec<usize> = (1..=6)
            .map(|n| all.iter().filter(|t| t.order() == n).count())
            .collect();
        assert_eq!(counts, [1, 1, 2, 4, 9, 20]);
    }

    #[test]
    fn rodas5p_satisfies_the_order_conditions() {
        let m = &RODAS5P;
        let (alpha, beta, b) = standard_form(m, &m.m);
        check_order(&alpha, &beta, &b, 5, 1e-10);
        let embedded: [f64; STAGES] = std::array::from_fn(|j| m.m[j] - m.e[j]);
        let (alpha, beta, b_hat) = standard_form(m, &embedded);
        check_order(&alpha, &beta, &b_hat, 4, 1e-10);
        // Stiffly accurate: the solution is the last stage's argument plus u_8.
        for j in 0..STAGES - 1 {
            assert_eq!(m.a[STAGES - 1][j], m.m[j]);
        }
    }

    #[test]
    fn ros34pw2_satisfies_the_order_conditions() {
        let t = &ROS34PW2;
        let alpha: Vec<Vec<f64>> = t.a.iter().map(|r| r.to_vec()).collect();
        let beta: Vec<Vec<f64>> = (0..4)
            .map(|i| {
                (0..4)
                    .map(|j| t.a[i][j] + t.g[i][j] + if i == j { t.gamma } else { 0.0 })
                    .collect()
            })
            .collect();
        check_order(&alpha, &beta, &t.b, 3, 1e-12);
        check_order(&alpha, &beta, &t.b_embedded, 2, 1e-12);
    }

    #[test]
    fn dense_output_matches_the_ends() {
        // At theta = 0 and 1 the interpolant is exact; just inside it is continuous.
        let d = Dense {
            t0: 0.0,
            h: 1.0,
            t1: 1.0,
            y0: State::from([1.0, 2.0, 3.0, 4.0, 5.0]),
            y1: State::from([2.0, 3.0, 4.0, 5.0, 6.0]),
            d: [
                State::from([0.3; STATE_LEN]),
                State::from([-0.2; STATE_LEN]),
                State::from([0.7; STATE_LEN]),
            ],
        };
        assert!((d.at_fraction(1e-15) - d.y0).norm() < 1e-12);
        assert!((d.at_fraction(1.0 - 1e-15) - d.y1).norm() < 1e-12);
    }

    #[test]
    fn the_dense_derivative_is_the_interpolant_s_derivative() {
        let dense = Dense {
            t0: 0.3,
            h: 0.002,
            t1: 0.302,
            y0: State::from([0.1, -1.0, 0.5, 2.0, 1.0e5]),
            y1: State::from([0.11, -0.5, 0.49, 1.5, 1.2e5]),
            d: [
                State::from([1e-3, 0.2, -2e-3, 0.1, 3e3]),
                State::from([-4e-4, 0.05, 1e-3, -0.2, -1e3]),
                State::from([2e-4, -0.1, 5e-4, 0.3, 5e2]),
            ],
        };
        let eps = 1e-6;
        for theta in [0.1, 0.25, 0.5, 0.75, 0.9] {
            let central =
                (dense.at_fraction(theta + eps) - dense.at_fraction(theta - eps)) / (2.0 * eps * dense.h);
            let full = dense.derivative_at_fraction(theta);
            for i in 0..STATE_LEN {
                let scale = central[i].abs().max(1.0);
                assert!((full[i] - central[i]).abs() < 1e-6 * scale, "theta {theta}, {i}");
                assert_eq!(
                    dense.derivative_component(theta, i),
                    full[i],
                    "theta {theta}, {i}"
                );
            }
        }
    }

    #[test]
    fn the_step_size_controller_keeps_its_limits() {
        let tolerance = Tolerance {
            rtol: 1e-6,
            atol: [1e-8; STATE_LEN],
        };
        // A tiny error (a step after an event) grows the step at most 6 times; a huge one
        // shrinks an accepted step at most 5 times and a rejected one at most 10 times.
        let mut fresh = Rosenbrock::new(tolerance);
        assert_eq!(fresh.next_step_size(1e-3, 1e-12, true), 6e-3);
        let mut fresh = Rosenbrock::new(tolerance);
        assert!((fresh.next_step_size(1e-3, 1e6, true) - 2e-4).abs() < 1e-18);
        assert!((fresh.next_step_size(1e-3, 1e6, false) - 1e-4).abs() < 1e-18);
        // A rejected step always shrinks, by at least 0.9.
        assert!(fresh.next_step_size(1e-3, 1.0001, false) <= 0.9e-3);
    }

    #[test]
    fn lu_solves_a_pivoting_system() {
        let a = [
            [0.0, 1.0, 0.0, 0.0, 0.0],
            [2.0, 0.0, 1.0, 0.0, 0.0],
            [0.0, 0.0, 0.0, 1.0, 3.0],
            [1.0, 1.0, 1.0, 1.0, 1.0],
            [0.0, 0.0, 5.0, 0.0, 1.0],
        ];
        let lu = Lu::factor(a).unwrap();
        let x_true = [1.0, -2.0, 3.0, 0.5, -1.5];
        let b = std::array::from_fn(|i| (0..5).map(|j| a[i][j] * x_true[j]).sum::<f64>());
        let x = lu.solve(&b);
        for i in 0..5 {
            assert!((x[i] - x_true[i]).abs() < 1e-12);
        }
    }

    #[test]
    fn kinematic_elimination_matches_the_full_solve() {
        // A hopper-like Jacobian: rows 0 and 2 are dy/dt = v, the rest dense and stiff.
        let mut jac = Jacobian::zeros();
        jac[(0, 1)] = 1.0;
        jac[(2, 3)] = 1.0;
        let rows = [
            [-1.5e4, -125.0, 1.0e5, -3.0, -2.0e-3],
            [7.0e4, 96.0, -7.7e4, -98.0, 1.5e-3],
            [2.0e5, 3.0e3, -2.0e5, -3.0e3, -40.0],
        ];
        for (i, r) in REDUCED.iter().enumerate() {
            for c in 0..STATE_LEN {
                jac[(*r, c)] = rows[i][c];
            }
        }
        let b = State::from([0.3, -1.0, 2.0, 0.1, 1.0e3]);
        for d in [1.0e-2, 1.0, 4.7e2, 1.0e5] {
            let fast = Factors::new(&jac, d).unwrap();
            assert!(matches!(fast, Factors::Kinematic { .. }));
            let mut w = [[0.0; STATE_LEN]; STATE_LEN];
            for i in 0..STATE_LEN {
                for j in 0..STATE_LEN {
                    w[i][j] = if i == j { d } else { 0.0 } - jac[(i, j)];
                }
            }
            let full = Factors::Full(Lu::factor(w).unwrap());
            let (x, y) = (fast.solve(&b), full.solve(&b));
            assert!((x - y).norm() <= 1e-10 * y.norm(), "d = {d}: {x} vs {y}");
        }
    }
}
