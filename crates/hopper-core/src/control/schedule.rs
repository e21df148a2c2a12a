//! Set-point schedules: step changes of the desired apex height on the fly.

use crate::error::{HopperError, Result};

/// Whether the change points of a schedule count hops or seconds.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ScheduleBasis {
    /// A change at `k` applies from hop `k` on (hop 0 is the first).
    Hop,
    /// A change at `t` applies to every hop that starts at or after `t` seconds.
    Time,
}

/// Desired apex heights (m) as steps: `(from, height)` pairs in increasing `from`.
#[derive(Debug, Clone, PartialEq)]
pub struct Schedule {
    pub basis: ScheduleBasis,
    points: Vec<(f64, f64)>,
}

impl Schedule {
    /// A constant set-point.
    pub fn constant(height_m: f64) -> Result<Self> {
        Schedule::new(ScheduleBasis::Hop, vec![(0.0, height_m)])
    }

    /// A schedule of steps; the first change point must be 0, change points increase, heights
    /// are finite and within (0, 10] m.
    pub fn new(basis: ScheduleBasis, points: Vec<(f64, f64)>) -> Result<Self> {
        if points.is_empty() {
            return Err(HopperError::invalid(
                "setpoint",
                "the schedule needs at least one point",
            ));
        }
        if points[0].0 != 0.0 {
            return Err(HopperError::invalid(
                "setpoint",
                format!("the first change point must be 0, got {}", points[0].0),
            ));
        }
        for (i, &(at, height)) in points.iter().enumerate() {
            if !at.is_finite() || at < 0.0 {
                return Err(HopperError::invalid(
                    "setpoint",
                    format!("change point {i} is {at}"),
                ));
            }
            if i > 0 && at <= points[i - 1].0 {
                return Err(HopperError::invalid(
                    "setpoint",
                    format!("change points must increase: {} then {at}", points[i - 1].0),
                ));
            }
            if !(height.is_finite() && height > 0.0 && height <= 10.0) {
                return Err(HopperError::invalid(
                    "setpoint",
                    format!("the height of step {i} must lie in (0, 10] m, got {height}"),
                ));
            }
        }
        Ok(Schedule { basis, points })
    }

    /// The set-point for hop `index` starting at `start_s`.
    pub fn at(&self, index: usize, start_s: f64) -> f64 {
        let key = match self.basis {
            ScheduleBasis::Hop => index as f64,
            ScheduleBasis::Time => start_s,
        };
        let i = self.points.partition_point(|&(at, _)| at <= key);
        self.points[i.max(1) - 1].1
    }

    /// The change points.
    pub fn points(&self) -> &[(f64, f64)] {
        &self.points
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn steps_apply_from_their_change_point() {
        let s = Schedule::new(ScheduleBasis::Hop, vec![(0.0, 0.1), (5.0, 0.2), (9.0, 0.15)]).unwrap();
        let got: Vec<f64> = (0..11).map(|i| s.at(i, 0.0)).collect();
        assert_eq!(got, [0.1, 0.1, 0.1, 0.1, 0.1, 0.2, 0.2, 0.2, 0.2, 0.15, 0.15]);
        let t = Schedule::new(ScheduleBasis::Time, vec![(0.0, 0.1), (2.0, 0.2)]).unwrap();
        assert_eq!(t.at(99, 1.999), 0.1);
        assert_eq!(t.at(0, 2.0), 0.2);
    }

    #[test]
    fn bad_schedules_are_rejected() {
        for points in [
            vec![],
            vec![(1.0, 0.1)],
            vec![(0.0, 0.1), (0.0, 0.2)],
            vec![(0.0, f64::NAN)],
            vec![(0.0, -0.1)],
        ] {
            assert!(Schedule::new(ScheduleBasis::Hop, points).is_err());
        }
    }
}
