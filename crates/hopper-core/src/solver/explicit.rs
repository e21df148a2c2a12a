//! Explicit 5(4) Runge–Kutta pairs for the non-stiff stretches of a run: Tsitouras 5(4) and Dormand–Prince 5(4).
//!
//! Both have seven stages, the last first-same-as-last (six right-hand sides per step), order 5
//! with an embedded order-4 error estimate, and a free order-4 interpolant, written in the same
//! form as the Rosenbrock one. Dormand–Prince: Hairer, Nørsett & Wanner, *Solving ODEs I*, II.5,
//! and the code DOPRI5 (Shampine's dense output). Tsitouras: Ch. Tsitouras, "Runge-Kutta pairs
//! of order 5(4) satisfying only the first column simplifying assumption", Comput. Math. Appl.
//! 62 (2011) 770, with the coefficients and interpolant as published with OrdinaryDiffEq.jl (the
//! paper's last error weight has its sign reversed). Both carry Hairer's stiffness test: the two
//! last stages are evaluated at the step end, so their quotient estimates the largest
//! eigenvalue `|lambda|` along the error direction.

// Index loops over stages and components read as the tableau.
#![allow(clippy::needless_range_loop)]

use super::{Dense, StepOutcome, System, Tolerance};
use crate::model::{State, STATE_LEN};

const STAGES: usize = 7;

/// Right-hand sides a step evaluates (the first stage is the last one of the step before).
pub const RHS_PER_STEP: u64 = STAGES as u64 - 1;

/// How a method's interpolant is formed from its stages.
#[derive(Debug, Clone, Copy)]
enum Interpolant {
    /// Hairer's `contd5`: weights of its last term (Shampine's d_i).
    Hairer([f64; STAGES]),
    /// `y(theta) = y0 + h sum_i b_i(theta) k_i`, `b_i(theta) = sum_p r_ip theta^(p+1)`.
    Polynomial([[f64; 4]; STAGES]),
}

/// An explicit 5(4) pair with seven stages, c_6 = c_7 = 1 and the solution as row 7 (first
/// same as last).
#[derive(Debug, Clone, Copy)]
pub struct ExplicitMethod {
    a: [[f64; STAGES]; STAGES],
    /// Weights of the error estimate: the order-5 solution minus the embedded order-4 one.
    e: [f64; STAGES],
    interpolant: Interpolant,
}

/// Dormand–Prince 5(4).
pub const DOPRI5: ExplicitMethod = ExplicitMethod {
    a: DOPRI5_A,
    e: DOPRI5_E,
    interpolant: Interpolant::Hairer(DOPRI5_DENSE),
};

const TSIT5_A32: f64 = 0.335_480_655_492_357;
const TSIT5_A42: f64 = -6.359_448_489_975_075;
const TSIT5_A43: f64 = 4.362_295_432_869_581;
const TSIT5_A52: f64 = -11.748_883_564_062_83;
const TSIT5_A53: f64 = 7.495_539_342_889_836;
const TSIT5_A54: f64 = -0.092_495_066_361_755_25;
const TSIT5_A62: f64 = -12.920_969_317_847_11;
const TSIT5_A63: f64 = 8.159_367_898_576_159;
const TSIT5_A64: f64 = -0.071_584_973_281_401;
const TSIT5_A65: f64 = -0.028_269_050_394_068_383;

#[allow(clippy::excessive_precision)] // the published digits
/// Tsitouras 5(4). The first column follows from the row sums c_i.
pub const TSIT5: ExplicitMethod = ExplicitMethod {
    a: [
        [0.0; STAGES],
        [0.161, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0],
        [0.327 - TSIT5_A32, TSIT5_A32, 0.0, 0.0, 0.0, 0.0, 0.0],
        [
            0.9 - TSIT5_A42 - TSIT5_A43,
            TSIT5_A42,
            TSIT5_A43,
            0.0,
            0.0,
            0.0,
            0.0,
        ],
        [
            0.980_025_540_904_509_7 - TSIT5_A52 - TSIT5_A53 - TSIT5_A54,
            TSIT5_A52,
            TSIT5_A53,
            TSIT5_A54,
            0.0,
            0.0,
            0.0,
        ],
        [
            1.0 - TSIT5_A62 - TSIT5_A63 - TSIT5_A64 - TSIT5_A65,
            TSIT5_A62,
            TSIT5_A63,
            TSIT5_A64,
            TSIT5_A65,
            0.0,
            0.0,
        ],
        [
            0.096_460_766_818_065_23,
            0.01,
            0.479_889_650_414_499_6,
            1.379_008_574_103_742,
            -3.290_069_515_436_081,
            2.324_710_524_099_774,
            0.0,
        ],
    ],
    e: [
        -0.001_780_011_052_225_777_1,
        -0.000_816_434_459_656_746_9,
        0.007_880_878_010_261_995,
        -0.144_711_007_173_262_9,
        0.582_357_165_452_555_2,
        -0.458_082_105_929_187,
        1.0 / 66.0,
    ],
    interpolant: Interpolant::Polynomial([
        [
            1.0,
            -2.763_706_197_274_826,
            2.913_255_461_821_912_6,
            -1.053_088_497_729_021_6,
        ],
        [0.0, 0.1317, -0.2234, 0.1017],
        [
            0.0,
            3.930_296_236_894_751_6,
            -5.941_033_872_131_505,
            2.490_627_285_651_253,
        ],
        [
            0.0,
            -12.411_077_166_933_676,
            30.338_188_630_282_32,
            -16.548_102_889_244_902,
        ],
        [
            0.0,
            37.509_313_416_511_04,
            -88.178_904_894_766_4,
            47.379_521_962_819_28,
        ],
        [
            0.0,
            -27.896_526_289_197_286,
            65.091_894_674_793_66,
            -34.870_657_861_496_61,
        ],
        [0.0, 1.5, -4.0, 2.5],
    ]),
};

/// a_ij of Dormand–Prince (c_6 = c_7 = 1; row 7 is the solution's weights).
const DOPRI5_A: [[f64; STAGES]; STAGES] = [
    [0.0; STAGES],
    [1.0 / 5.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0],
    [3.0 / 40.0, 9.0 / 40.0, 0.0, 0.0, 0.0, 0.0, 0.0],
    [44.0 / 45.0, -56.0 / 15.0, 32.0 / 9.0, 0.0, 0.0, 0.0, 0.0],
    [
        19372.0 / 6561.0,
        -25360.0 / 2187.0,
        64448.0 / 6561.0,
        -212.0 / 729.0,
        0.0,
        0.0,
        0.0,
    ],
    [
        9017.0 / 3168.0,
        -355.0 / 33.0,
        46732.0 / 5247.0,
        49.0 / 176.0,
        -5103.0 / 18656.0,
        0.0,
        0.0,
    ],
    [
        35.0 / 384.0,
        0.0,
        500.0 / 1113.0,
        125.0 / 192.0,
        -2187.0 / 6784.0,
        11.0 / 84.0,
        0.0,
    ],
];

/// Dormand–Prince's error weights.
const DOPRI5_E: [f64; STAGES] = [
    71.0 / 57600.0,
    0.0,
    -71.0 / 16695.0,
    71.0 / 1920.0,
    -17253.0 / 339200.0,
    22.0 / 525.0,
    -1.0 / 40.0,
];

/// Weights of Dormand–Prince's dense output's last term (Shampine's coefficients d_i).
const DOPRI5_DENSE: [f64; STAGES] = [
    -12715105075.0 / 11282082432.0,
    0.0,
    87487479700.0 / 32700410799.0,
    -10690763975.0 / 1880347072.0,
    701980252875.0 / 199316789632.0,
    -1453857185.0 / 822651844.0,
    69997945.0 / 29380423.0,
];

/// Largest `h |lambda|` along the error direction that the method's stability region holds
/// comfortably (its boundary crosses the negative real axis near 3.3; Hairer's DOPRI5 uses 3.25).
pub const STIFFNESS_LIMIT: f64 = 3.25;

/// One attempted explicit step and its stiffness estimate.
#[derive(Debug, Clone, Copy)]
pub struct ExplicitStep {
    pub outcome: StepOutcome,
    /// f(y1), known for free (first same as last): the next step's first stage.
    pub f1: State,
    /// `h |lambda|` estimated from the two stages at the step end (0 when they coincide).
    pub h_lambda: f64,
}

/// Attempts one step of `method` of size `h` from `y0` at time `t0`, `f0 = f(y0)` known.
/// Six right-hand sides; no Jacobian.
#[inline(always)]
pub fn step<S: System>(
    method: &ExplicitMethod,
    system: &S,
    tolerance: &Tolerance,
    t0: f64,
    y0: &State,
    f0: &State,
    h: f64,
) -> ExplicitStep {
    type V = [f64; STATE_LEN];
    let y0a: V = (*y0).into();
    let mut k: [V; STAGES] = [[0.0; STATE_LEN]; STAGES];
    k[0] = (*f0).into();
    let mut last_argument = y0a;
    for i in 1..STAGES {
        let mut yi = y0a;
        for j in 0..i {
            let a = method.a[i][j] * h;
            if a != 0.0 {
                for c in 0..STATE_LEN {
                    yi[c] += a * k[j][c];
                }
            }
        }
        k[i] = system.rhs(&State::from(yi)).into();
        if i == STAGES - 2 {
            last_argument = yi;
        }
        if i == STAGES - 1 {
            // Row 7 is the solution: y1 is the last stage's argument. Finishing inside the loop
            // keeps the last two arguments where they are; carrying them out of it measured 8 %
            // slower on the hops benchmark.
            return finish(method, tolerance, t0, y0, &yi, &last_argument, &k, h);
        }
    }
    unreachable!("the stage loop returns at its last stage")
}

#[inline(always)]
#[allow(clippy::too_many_arguments)]
fn finish(
    method: &ExplicitMethod,
    tolerance: &Tolerance,
    t0: f64,
    y0: &State,
    y1: &[f64; STATE_LEN],
    y6: &[f64; STATE_LEN],
    k: &[[f64; STATE_LEN]; STAGES],
    h: f64,
) -> ExplicitStep {
    let mut err = [0.0; STATE_LEN];
    for j in 0..STAGES {
        if method.e[j] != 0.0 {
            for c in 0..STATE_LEN {
                err[c] += method.e[j] * k[j][c];
            }
        }
    }
    let (y1s, f1) = (State::from(*y1), State::from(k[STAGES - 1]));
    // Error norm and stiffness quotient, both in the tolerance's scaled components.
    let (mut sum, mut num, mut den) = (0.0, 0.0, 0.0);
    for c in 0..STATE_LEN {
        let scale = tolerance.scale(c, y0, &y1s);
        let e = h * err[c] / scale;
        sum += e * e;
        let dk = (k[STAGES - 1][c] - k[STAGES - 2][c]) / scale;
        let dy = (y1[c] - y6[c]) / scale;
        num += dk * dk;
        den += dy * dy;
    }
    let error = (sum / STATE_LEN as f64).sqrt();
    let h_lambda = if den > 0.0 { h * (num / den).sqrt() } else { 0.0 };
    let outcome = if error.is_finite() && error <= 1.0 && y1.iter().all(|v| v.is_finite()) {
        let d = interpolant(method, y0, &y1s, &f1, k, h);
        StepOutcome::Accepted {
            dense: Dense {
                t0,
                h,
                t1: t0 + h,
                y0: *y0,
                y1: y1s,
                d,
            },
            error,
        }
    } else {
        StepOutcome::Rejected {
            error: if error.is_finite() { error } else { f64::INFINITY },
        }
    };
    ExplicitStep {
        outcome,
        f1,
        h_lambda,
    }
}

/// The vectors d of the `Dense` form (1 - th) y0 + th (y1 + (1 - th) (d0 + th (d1 + th d2))).
#[inline(always)]
fn interpolant(
    method: &ExplicitMethod,
    y0: &State,
    y1: &State,
    f1: &State,
    k: &[[f64; STATE_LEN]; STAGES],
    h: f64,
) -> [State; 3] {
    // h sum_j w_j k_j.
    let weighted = |w: [f64; STAGES]| {
        let mut v = [0.0; STATE_LEN];
        for j in 0..STAGES {
            if w[j] != 0.0 {
                for c in 0..STATE_LEN {
                    v[c] += w[j] * k[j][c];
                }
            }
        }
        State::from(v) * h
    };
    match &method.interpolant {
        Interpolant::Hairer(dense) => {
            // Hairer's contd5: y0 + th (r2 + (1 - th) (r3 + th (r4 + (1 - th) r5))), so
            // d0 = r3, d1 = r4 + r5, d2 = -r5.
            let r2: State = y1 - y0;
            let r3: State = State::from(k[0]) * h - r2;
            let r4: State = r2 - f1 * h - r3;
            let r5 = weighted(*dense);
            [r3, r4 + r5, -r5]
        }
        Interpolant::Polynomial(r) => {
            // y(th) = y0 + c1 th + c2 th^2 + c3 th^3 + c4 th^4 with c_p = h sum_i r_ip k_i, and
            // c1 + c2 + c3 + c4 = y1 - y0: d0 = -(c2 + c3 + c4), d1 = -(c3 + c4), d2 = -c4.
            let [c2, c3, c4] = [1, 2, 3].map(|p| weighted(std::array::from_fn(|j| r[j][p])));
            [-(c2 + c3 + c4), -(c3 + c4), -c4]
        }
    }
}
