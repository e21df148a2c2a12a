//! The robot's measurement path: an IR height sensor with noise and a low-pass filter, and a
//! quantised linear encoder on the stroke; the controllers see the apex these sensors give.

use crate::error::{HopperError, Result, Shown};

/// Sensor settings. The IR sensor samples the body height at `ir_rate_hz` with Gaussian noise
/// of `ir_noise_m` (standard deviation), filtered by a first-order low-pass at
/// `ir_cutoff_hz` (0: unfiltered); the encoder reports the stroke in steps of
/// `encoder_resolution_m` (0: exact). The measured apex of a hop is the largest filtered body
/// height between lift-off and the apex, minus the body offset and the encoder stroke then.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SensorModel {
    pub ir_rate_hz: f64,
    pub ir_noise_m: f64,
    pub ir_cutoff_hz: f64,
    pub encoder_resolution_m: f64,
    /// Seed of the noise; each sample's draw depends only on (seed, sample index).
    pub seed: u64,
}

impl Default for SensorModel {
    /// 500 Hz IR with 2 mm noise filtered at 30 Hz; a 0.1 mm encoder.
    fn default() -> Self {
        SensorModel {
            ir_rate_hz: 500.0,
            ir_noise_m: 0.002,
            ir_cutoff_hz: 30.0,
            encoder_resolution_m: 1e-4,
            seed: 0,
        }
    }
}

/// Fastest IR sampling rate accepted, Hz (a real IR sensor delivers at most a few kHz).
pub const MAX_IR_RATE_HZ: f64 = 1e5;

impl SensorModel {
    /// Checks every field; the error names it.
    pub fn validate(&self) -> Result<()> {
        let check = |name: &str, v: f64, positive: bool| {
            let ok = v.is_finite() && if positive { v > 0.0 } else { v >= 0.0 };
            if ok {
                Ok(())
            } else {
                Err(HopperError::invalid(
                    name,
                    format!(
                        "must be finite and {}, got {}",
                        if positive { "> 0" } else { ">= 0" },
                        Shown(v)
                    ),
                ))
            }
        };
        check("ir_rate_hz", self.ir_rate_hz, true)?;
        if self.ir_rate_hz > MAX_IR_RATE_HZ {
            // Every sample is taken from the dense output: a rate without bound would take
            // the run as long (1e7 Hz: half a second per hop).
            return Err(HopperError::invalid(
                "ir_rate_hz",
                format!(
                    "must be at most {MAX_IR_RATE_HZ} Hz, got {}",
                    Shown(self.ir_rate_hz)
                ),
            ));
        }
        check("ir_noise_m", self.ir_noise_m, false)?;
        check("ir_cutoff_hz", self.ir_cutoff_hz, false)?;
        check("encoder_resolution_m", self.encoder_resolution_m, false)?;
        if self.ir_cutoff_hz >= 0.5 * self.ir_rate_hz {
            return Err(HopperError::invalid(
                "ir_cutoff_hz",
                format!(
                    "must lie below half the sampling rate ({} Hz)",
                    0.5 * self.ir_rate_hz
                ),
            ));
        }
        Ok(())
    }
}

/// Running state of the sensors during a simulation.
#[derive(Debug, Clone)]
pub struct Sensors {
    model: SensorModel,
    period_s: f64,
    alpha: f64,
    next_index: u64,
    filtered_m: f64,
    /// Largest filtered reading since the last reset, and the encoder stroke then.
    peak: Option<(f64, f64)>,
}

fn splitmix64(mut z: u64) -> u64 {
    z = z.wrapping_add(0x9E37_79B9_7F4A_7C15);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

/// A standard normal draw that depends only on (seed, index): Box-Muller on two hashed uniforms.
fn normal(seed: u64, index: u64) -> f64 {
    let a = splitmix64(seed ^ splitmix64(index.wrapping_mul(2)));
    let b = splitmix64(seed ^ splitmix64(index.wrapping_mul(2) + 1));
    let u1 = ((a >> 11) as f64 + 0.5) / (1u64 << 53) as f64;
    let u2 = (b >> 11) as f64 / (1u64 << 53) as f64;
    (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
}

impl Sensors {
    pub fn new(model: SensorModel, initial_body_m: f64) -> Self {
        let period_s = 1.0 / model.ir_rate_hz;
        let alpha = if model.ir_cutoff_hz > 0.0 {
            1.0 - (-std::f64::consts::TAU * model.ir_cutoff_hz * period_s).exp()
        } else {
            1.0
        };
        Sensors {
            model,
            period_s,
            alpha,
            next_index: 1,
            filtered_m: initial_body_m,
            peak: None,
        }
    }

    /// The filtered IR reading (m) after the last sample (the initial body height before any).
    pub fn reading_m(&self) -> f64 {
        self.filtered_m
    }

    /// The encoder's reading of a stroke (m): rounded to the resolution.
    pub fn encoder_m(&self, stroke_m: f64) -> f64 {
        let res = self.model.encoder_resolution_m;
        if res > 0.0 {
            (stroke_m / res).round() * res
        } else {
            stroke_m
        }
    }

    /// Time of the next IR sample.
    pub fn next_sample_s(&self) -> f64 {
        self.next_index as f64 * self.period_s
    }

    /// Takes the sample due now from the true body height and stroke; `tracking` says whether
    /// the sample counts toward the hop's measured apex (in flight after lift-off).
    pub fn sample(&mut self, body_m: f64, stroke_m: f64, tracking: bool) {
        let noisy = body_m + self.model.ir_noise_m * normal(self.model.seed, self.next_index);
        self.filtered_m += self.alpha * (noisy - self.filtered_m);
        self.next_index += 1;
        if tracking && self.peak.is_none_or(|(best, _)| self.filtered_m > best) {
            let res = self.model.encoder_resolution_m;
            let encoder = if res > 0.0 {
                (stroke_m / res).round() * res
            } else {
                stroke_m
            };
            self.peak = Some((self.filtered_m, encoder));
        }
    }

    /// The measured apex foot height of the hop (body reading minus offset and encoder stroke)
    /// and a reset for the next hop; NaN if no sample fell in the flight.
    pub fn take_apex(&mut self, body_offset_m: f64) -> f64 {
        self.peak
            .take()
            .map_or(f64::NAN, |(body, stroke)| body - body_offset_m - stroke)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn noise_is_standard_normal_and_reproducible() {
        let draws: Vec<f64> = (0..200_000).map(|i| normal(7, i)).collect();
        let mean = draws.iter().sum::<f64>() / draws.len() as f64;
        let var = draws.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / draws.len() as f64;
        assert!(mean.abs() < 0.01 && (var - 1.0).abs() < 0.01, "{mean} {var}");
        // Consecutive draws are independent: each sample has uniforms of its own (sharing one
        // with the next sample correlates the squares, about 0.06).
        let squares: Vec<f64> = draws.iter().map(|x| x * x).collect();
        let m2 = squares.iter().sum::<f64>() / squares.len() as f64;
        let cov: f64 = squares.windows(2).map(|w| (w[0] - m2) * (w[1] - m2)).sum::<f64>();
        let var2: f64 = squares.iter().map(|x| (x - m2).powi(2)).sum::<f64>();
        assert!(
            (cov / var2).abs() < 0.02,
            "lag-one correlation of the squares {}",
            cov / var2
        );
        assert_eq!(normal(7, 12345), normal(7, 12345));
        assert_ne!(normal(7, 12345), normal(8, 12345));
    }

    #[test]
    fn the_sampling_rate_is_bounded() {
        let at = |ir_rate_hz: f64| SensorModel {
            ir_rate_hz,
            ..SensorModel::default()
        };
        assert!(at(MAX_IR_RATE_HZ).validate().is_ok());
        for bad in [MAX_IR_RATE_HZ * 1.000_001, 1e300, f64::INFINITY, f64::NAN, 0.0] {
            let err = at(bad).validate().unwrap_err().to_string();
            assert!(err.contains("ir_rate_hz"), "{bad}: {err}");
        }
    }

    #[test]
    fn only_samples_in_flight_count_toward_the_apex() {
        // No noise and no filter lag: the reading is the height. A higher sample before the
        // lift-off (not tracking) does not count.
        let model = SensorModel {
            ir_noise_m: 0.0,
            ir_cutoff_hz: 0.0,
            encoder_resolution_m: 0.0,
            ..SensorModel::default()
        };
        let mut s = Sensors::new(model, 0.0);
        s.sample(2.0, 0.0, false);
        s.sample(1.0, 0.0, true);
        s.sample(0.5, 0.0, true);
        assert_eq!(s.take_apex(0.0), 1.0);
        s.sample(3.0, 0.0, false);
        assert!(s.take_apex(0.0).is_nan());
    }

    #[test]
    fn the_filter_lags_and_the_encoder_quantises() {
        let model = SensorModel {
            ir_noise_m: 0.0,
            ..SensorModel::default()
        };
        let mut s = Sensors::new(model, 0.0);
        for _ in 0..5 {
            s.sample(1.0, 0.123_456, true);
        }
        let measured = s.take_apex(0.0);
        // Five samples of a 30 Hz filter at 500 Hz reach 1 - (1 - alpha)^5 of a unit step.
        let alpha = 1.0 - (-std::f64::consts::TAU * 30.0 / 500.0).exp();
        let expected_body = 1.0 - (1.0 - alpha).powi(5);
        assert!((measured - (expected_body - 0.1235)).abs() < 1e-12, "{measured}");
        assert!(s.take_apex(0.0).is_nan());
    }
}
