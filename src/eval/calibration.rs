//! How well an ensemble's spread tells its error.

use crate::model::STATE;

/// Whether an ensemble knows when it does not know: its spread against its error.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct Calibration {
    /// Share of the errors (every component of every step of every rollout) inside twice
    /// the members' spread: about 0.95 for a spread that is the error's true deviation.
    pub within_2_sigma: f64,
    /// Pearson correlation, over every step of every rollout, of the error's size with the
    /// spread's (each component in units of its RMSE, so that all twelve count alike).
    pub spread_error_correlation: f64,
    /// The mean spread, per group (position, velocity, attitude, rates), RMS of the
    /// group's three components.
    pub mean_spread: [f64; 4],
}

impl Calibration {
    /// From `errors` and `spreads` `[rollout * step][12]` and the per-component RMSE.
    /// `errors` is not a number where the component was not measured: those are left out.
    pub(super) fn new(
        errors: &[[f64; STATE]],
        spreads: &[[f64; STATE]],
        rmse: &[f64; STATE],
    ) -> Self {
        let points = errors.len().max(1) as f64;
        let scored = || {
            errors
                .iter()
                .zip(spreads)
                .flat_map(|(e, s)| e.iter().zip(s))
                .filter(|(e, _)| !e.is_nan())
        };
        let inside = scored().filter(|(e, s)| e.abs() <= 2.0 * **s).count();
        // Each row's size over the components its error row scored.
        let size = |row: &[f64; STATE], error: &[f64; STATE]| {
            let terms: Vec<f64> = (0..STATE)
                .filter(|&c| !error[c].is_nan())
                .map(|c| (row[c] / rmse[c].max(1e-12)).powi(2))
                .collect();
            (terms.iter().sum::<f64>() / terms.len().max(1) as f64).sqrt()
        };
        let e: Vec<f64> = errors.iter().map(|e| size(e, e)).collect();
        let s: Vec<f64> = spreads
            .iter()
            .zip(errors)
            .map(|(s, e)| size(s, e))
            .collect();
        let mut mean_spread = [0.0; 4];
        for row in spreads {
            for (c, v) in row.iter().enumerate() {
                mean_spread[c / 3] += v * v;
            }
        }
        Self {
            within_2_sigma: inside as f64 / scored().count().max(1) as f64,
            spread_error_correlation: pearson(&e, &s),
            mean_spread: mean_spread.map(|v| (v / (3.0 * points)).sqrt()),
        }
    }
}

/// Pearson's correlation of `x` and `y` (0 where either does not vary).
fn pearson(x: &[f64], y: &[f64]) -> f64 {
    let n = x.len().min(y.len()) as f64;
    if n < 2.0 {
        return 0.0;
    }
    let (mx, my) = (x.iter().sum::<f64>() / n, y.iter().sum::<f64>() / n);
    let (mut sxy, mut sxx, mut syy) = (0.0, 0.0, 0.0);
    for (a, b) in x.iter().zip(y) {
        sxy += (a - mx) * (b - my);
        sxx += (a - mx).powi(2);
        syy += (b - my).powi(2);
    }
    if sxx <= 0.0 || syy <= 0.0 || !(sxx * syy).is_finite() {
        return 0.0;
    }
    sxy / (sxx * syy).sqrt()
}
