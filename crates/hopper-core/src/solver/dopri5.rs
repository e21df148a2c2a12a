//! The explicit Dormand–Prince 5(4) method for the non-stiff stretches of a run.
//!
//! Seven stages, the last one first-same-as-last (six right-hand sides per step), order 5 with
//! an embedded order-4 error estimate, and Shampine's order-4 dense output written in the same
//! form as the Rosenbrock interpolant (Hairer, Nørsett & Wanner, *Solving ODEs I*, II.5 and the
//! code DOPRI5). It carries Hairer's stiffness test: the quotient of the last two stages, both at
//! the step end, estimates the largest eigenvalue `|lambda|` along the error direction.

// Index loops over stages and components read as the tableau.
#![allow(clippy::needless_range_loop)]

use super::{Dense, StepOutcome, System, Tolerance};
use crate::model::{State, STATE_LEN};

const STAGES: usize = 7;

/// a_ij of the tableau (c_6 = c_7 = 1; row 7 is the solution's weights).
const A: [[f64; STAGES]; STAGES] = [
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

/// Weights of the error estimate: the order-5 solution minus the embedded order-4 one.
const E: [f64; STAGES] = [
    71.0 / 57600.0,
    0.0,
    -71.0 / 16695.0,
    71.0 / 1920.0,
    -17253.0 / 339200.0,
    22.0 / 525.0,
    -1.0 / 40.0,
];

/// Weights of the dense output's last term (Shampine's coefficients d_i).
const DENSE: [f64; STAGES] = [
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

/// Attempts one Dormand–Prince step of size `h` from `y0` at time `t0`, `f0 = f(y0)` known.
/// Six right-hand sides; no Jacobian.
#[inline(always)]
pub fn step<S: System>(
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
            let a = A[i][j] * h;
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
            // Row 7 is the solution: y1 is the last stage's argument.
            return finish(tolerance, t0, y0, &yi, &last_argument, &k, h);
        }
    }
    unreachable!("the stage loop returns at its last stage")
}

#[inline(always)]
fn finish(
    tolerance: &Tolerance,
    t0: f64,
    y0: &State,
    y1: &[f64; STATE_LEN],
    y6: &[f64; STATE_LEN],
    k: &[[f64; STATE_LEN]; STAGES],
    h: f64,
) -> ExplicitStep {
    let mut err = [0.0; STATE_LEN];
    let mut last = [0.0; STATE_LEN];
    for j in 0..STAGES {
        for c in 0..STATE_LEN {
            if E[j] != 0.0 {
                err[c] += E[j] * k[j][c];
            }
            if DENSE[j] != 0.0 {
                last[c] += DENSE[j] * k[j][c];
            }
        }
    }
    let (y1s, f1) = (State::from(*y1), State::from(k[STAGES - 1]));
    // Error norm and stiffness quotient, both in the tolerance's scaled components.
    let (mut sum, mut num, mut den) = (0.0, 0.0, 0.0);
    for c in 0..STATE_LEN {
        let scale = tolerance.atol[c] + tolerance.rtol * y0[c].abs().max(y1[c].abs());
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
        // Hairer's contd5: y0 + th (r2 + (1 - th) (r3 + th (r4 + (1 - th) r5))) in the
        // Rosenbrock form (1 - th) y0 + th (y1 + (1 - th) (d0 + th (d1 + th d2))):
        // d0 = r3, d1 = r4 + r5, d2 = -r5.
        let r2: State = y1s - y0;
        let r3: State = State::from(k[0]) * h - r2;
        let r4: State = r2 - f1 * h - r3;
        let r5: State = State::from(last) * h;
        StepOutcome::Accepted {
            dense: Dense {
                t0,
                h,
                t1: t0 + h,
                y0: *y0,
                y1: y1s,
                d: [r3, r4 + r5, -r5],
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
