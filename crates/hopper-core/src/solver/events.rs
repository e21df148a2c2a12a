//! Event location on the dense output: sampling inside the step, then Illinois root refinement.

/// Refines the crossing of `g` on `[lo, hi]` with `g(lo) <= 0 < g(hi)` until the bracket is
/// narrower than `tol`; returns the right end, where `g > 0` strictly (the state the
/// integration restarts from is on the new side of the guard).
pub fn refine_root<G: FnMut(f64) -> f64>(
    mut g: G,
    mut lo: f64,
    mut g_lo: f64,
    mut hi: f64,
    mut g_hi: f64,
    tol: f64,
) -> f64 {
    let mut side = 0i8;
    for _ in 0..200 {
        let width = hi - lo;
        if width <= tol {
            break;
        }
        let mut c = if g_hi != g_lo {
            (lo * g_hi - hi * g_lo) / (g_hi - g_lo)
        } else {
            0.5 * (lo + hi)
        };
        if !c.is_finite() || c <= lo || c >= hi {
            c = 0.5 * (lo + hi);
        }
        // Keep each trial at least tol/2 inside the bracket so it always shrinks to tol.
        let margin = (0.5 * tol).min(0.25 * width);
        c = c.clamp(lo + margin, hi - margin);
        let g_c = g(c);
        if g_c > 0.0 {
            hi = c;
            g_hi = g_c;
            if side == -1 {
                g_lo *= 0.5;
            }
            side = -1;
        } else {
            lo = c;
            g_lo = g_c;
            if side == 1 {
                g_hi *= 0.5;
            }
            side = 1;
        }
    }
    hi
}

/// Finds the earliest fraction of a step at which any guard becomes positive.
///
/// `guards(theta, out)` fills the guard values at fraction `theta`; all guards are `<= 0` at
/// `theta = 0`. The step is sampled at `samples` interior-and-end points so that a guard
/// crossing and returning between step ends is still seen; the first sample interval with a
/// positive guard is refined per guard and the earliest right bracket end is returned.
#[inline(always)]
pub fn locate_first<const N: usize, G: FnMut(f64, &mut [f64; N])>(
    mut guards: G,
    samples: usize,
    tol_fraction: f64,
) -> Option<f64> {
    // The guards at theta = 0 are needed only to start a refinement: most steps see no
    // crossing, so they are evaluated when the first interval shows one.
    let mut prev: Option<[f64; N]> = None;
    let mut current = [0.0; N];
    let mut prev_theta = 0.0;
    for s in 1..=samples {
        let theta = if s == samples {
            1.0
        } else {
            s as f64 / samples as f64
        };
        guards(theta, &mut current);
        if current.iter().any(|v| *v > 0.0) {
            let prev = prev.unwrap_or_else(|| {
                let mut start = [0.0; N];
                guards(0.0, &mut start);
                start
            });
            let mut earliest = theta;
            for i in 0..N {
                if current[i] > 0.0 {
                    let mut scratch = [0.0; N];
                    let root = refine_root(
                        |th| {
                            guards(th, &mut scratch);
                            scratch[i]
                        },
                        prev_theta,
                        prev[i].min(0.0),
                        theta,
                        current[i],
                        tol_fraction,
                    );
                    earliest = earliest.min(root);
                }
            }
            return Some(earliest);
        }
        prev = Some(current);
        prev_theta = theta;
    }
    None
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn finds_both_crossings_inside_one_step() {
        // A guard that rises above zero and falls back inside the step (scipy#9228).
        let found = locate_first::<1, _>(|th, out| out[0] = 0.01 - (th - 0.4).powi(2), 8, 1e-12);
        let root = found.expect("a crossing inside the step");
        assert!((root - 0.3).abs() < 1e-10, "{root}");
    }

    #[test]
    fn right_end_is_strictly_past_the_root() {
        for shift in [0.1, 0.5, 0.999_999, 1.0] {
            let root = refine_root(|x| x - shift, 0.0, -shift, 1.0, 1.0 - shift + 1e-300, 1e-13);
            assert!(root - shift > 0.0 || (root == 1.0 && shift == 1.0));
            assert!(root - shift <= 1e-13 + 1e-15);
        }
    }

    #[test]
    fn picks_the_earliest_of_several_guards() {
        let found = locate_first::<3, _>(
            |th, out| {
                out[0] = th - 0.7;
                out[1] = th - 0.2;
                out[2] = -1.0;
            },
            4,
            1e-12,
        );
        assert!((found.unwrap() - 0.2).abs() < 1e-11);
    }

    #[test]
    fn picks_the_earliest_of_two_guards_crossing_between_the_same_samples() {
        // Both roots lie between the samples at 0.5 and 0.75, in either order of the guards.
        for (first, second) in [(0, 1), (1, 0)] {
            let found = locate_first::<3, _>(
                |th, out| {
                    out[first] = th - 0.55;
                    out[second] = th - 0.7;
                    out[2] = -1.0;
                },
                4,
                1e-12,
            );
            let root = found.unwrap();
            assert!((root - 0.55).abs() < 1e-11, "guards {first}, {second}: {root}");
        }
    }
}
