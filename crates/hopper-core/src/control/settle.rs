//! Settling, defined once: within a band around the set-point and staying there.

/// The settling band: |H - H_d| <= max(relative * H_d, absolute_m).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Band {
    pub relative: f64,
    pub absolute_m: f64,
}

impl Default for Band {
    /// +-5 % or +-1 cm, whichever is wider.
    fn default() -> Self {
        Band {
            relative: 0.05,
            absolute_m: 0.01,
        }
    }
}

impl Band {
    /// Whether `height` is within the band around `setpoint`.
    pub fn contains(&self, height: f64, setpoint: f64) -> bool {
        (height - setpoint).abs() <= (self.relative * setpoint.abs()).max(self.absolute_m)
    }
}

/// The number of hops after `from` until the apex heights enter the band and stay in it to the
/// end of the series: the smallest `n >= 1` such that hops `from + n - 1 ..` are all within the
/// band of their set-points. `None` if the series ends outside the band (or is empty from there).
pub fn settling_hop(heights: &[f64], setpoints: &[f64], from: usize, band: Band) -> Option<usize> {
    let n = heights.len().min(setpoints.len());
    if from >= n {
        return None;
    }
    let mut first_inside = None;
    for i in (from..n).rev() {
        if band.contains(heights[i], setpoints[i]) {
            first_inside = Some(i);
        } else {
            break;
        }
    }
    first_inside.map(|i| i - from + 1)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn settling_counts_hops_until_the_band_holds() {
        let sp = [0.2; 8];
        let h = [0.1, 0.15, 0.23, 0.195, 0.205, 0.191, 0.2, 0.2];
        assert_eq!(settling_hop(&h, &sp, 0, Band::default()), Some(4));
        // A later violation restarts the count.
        let h2 = [0.1, 0.2, 0.2, 0.25, 0.2, 0.2, 0.2, 0.2];
        assert_eq!(settling_hop(&h2, &sp, 0, Band::default()), Some(5));
        assert_eq!(settling_hop(&[0.1, 0.1], &sp, 0, Band::default()), None);
        // The wider of the two: +-1 cm around a low set-point (5 % would be 5 mm), +-5 % around
        // a high one (2 cm at 0.4 m).
        assert!(Band::default().contains(0.109, 0.1));
        assert!(Band::default().contains(0.091, 0.1));
        assert!(!Band::default().contains(0.115, 0.1));
        assert!(Band::default().contains(0.418, 0.4));
        assert!(!Band::default().contains(0.421, 0.4));
    }
}
