//! Problems with known solutions, shared by the tests and the benchmarks.

use crate::model::{Jacobian, State};
use crate::params::Params;
use crate::sim::{RunOptions, Timing};
use crate::solver::System;

/// A linear oscillator with damping, y'' + 2 zeta w y' + w^2 y = 0 in the first two state
/// components, and a stiff linear decay p' = -lambda (p - 1) in the last one; exact solution
/// known, for convergence-order checks of the integrator.
#[derive(Debug, Clone, Copy)]
pub struct LinearTestProblem {
    pub omega: f64,
    pub zeta: f64,
    pub lambda: f64,
}

impl LinearTestProblem {
    pub fn initial(&self) -> State {
        State::from([1.0, 0.0, 0.0, 0.0, 2.0])
    }

    /// Exact solution at time t from [`LinearTestProblem::initial`].
    pub fn exact(&self, t: f64) -> State {
        let (w, z) = (self.omega, self.zeta);
        let wd = w * (1.0 - z * z).sqrt();
        let e = (-z * w * t).exp();
        let y = e * ((wd * t).cos() + z * w / wd * (wd * t).sin());
        let v = -e * w * w / wd * (wd * t).sin();
        State::from([y, v, 0.0, 0.0, 1.0 + (-self.lambda * t).exp()])
    }
}

impl System for LinearTestProblem {
    fn rhs(&self, y: &State) -> State {
        State::from([
            y[1],
            -2.0 * self.zeta * self.omega * y[1] - self.omega * self.omega * y[0],
            0.0,
            0.0,
            -self.lambda * (y[4] - 1.0),
        ])
    }

    fn jacobian(&self, _y: &State) -> Jacobian {
        let mut j = Jacobian::zeros();
        j[(0, 1)] = 1.0;
        j[(1, 0)] = -self.omega * self.omega;
        j[(1, 1)] = -2.0 * self.zeta * self.omega;
        j[(4, 4)] = -self.lambda;
        j
    }
}

/// The default robot with the valve closed and nothing dissipating: total energy is an
/// invariant of the exact solution.
pub fn conservative_drop() -> (Params, RunOptions) {
    let p = Params {
        static_friction_n: 0.0,
        dynamic_friction_n: 0.0,
        viscous_friction_n_s_m: 0.0,
        stop_damping_n_s_m: 0.0,
        ground_damping_n_s_m: 0.0,
        ..Params::default()
    };
    let options = RunOptions {
        timing: Timing::Closed,
        initial_foot_height_m: 0.2,
        ..RunOptions::default()
    };
    (p, options)
}

/// The paper's open-loop drop test: valve closed, released from `height_m`.
pub fn drop_test(height_m: f64) -> (Params, RunOptions) {
    let options = RunOptions {
        timing: Timing::Closed,
        initial_foot_height_m: height_m,
        ..RunOptions::default()
    };
    (Params::default(), options)
}
