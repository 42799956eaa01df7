//! Recursive least squares with exponential forgetting, for a handful of parameters.

use nalgebra::{SMatrix, SVector};

/// The estimate of `y = phi . theta + noise` over a window that fades by the
/// `forgetting` each update is given (a memory of `1 / (1 - forgetting)` samples).
///
/// Where the flight does not excite a direction, forgetting alone would let its
/// covariance grow without bound (and the next excitation throw the estimate far); the
/// covariance is held at or below the prior's instead, so an unexcited parameter rests
/// where it was with no more doubt than it started with.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Rls<const N: usize> {
    theta: SVector<f64, N>,
    covariance: SMatrix<f64, N, N>,
    ceiling: f64,
}

impl<const N: usize> Rls<N> {
    /// Starting at `theta` with one standard deviation `width` per parameter, against a
    /// sample noise of `noise` (one standard deviation of `y`'s).
    pub fn new(theta: [f64; N], width: [f64; N], noise: f64) -> Self {
        let covariance = SMatrix::from_diagonal(&SVector::from(width.map(|w| (w / noise).powi(2))));
        Self {
            theta: SVector::from(theta),
            ceiling: covariance.trace(),
            covariance,
        }
    }

    /// Takes one sample in and returns its innovation (`y` less what the estimate before
    /// it predicted). A sample that is not finite is left out.
    pub fn update(&mut self, phi: [f64; N], y: f64, forgetting: f64) -> f64 {
        let phi = SVector::from(phi);
        let innovation = y - phi.dot(&self.theta);
        if !innovation.is_finite() || phi.iter().any(|v| !v.is_finite()) {
            return 0.0;
        }
        let p_phi = self.covariance * phi;
        let gain = p_phi / (forgetting + phi.dot(&p_phi));
        self.theta += gain * innovation;
        self.covariance = (self.covariance - gain * p_phi.transpose()) / forgetting;
        // Symmetric, and no more doubt in all than at the start.
        self.covariance = (self.covariance + self.covariance.transpose()) * 0.5;
        let trace = self.covariance.trace();
        if trace > self.ceiling {
            self.covariance *= self.ceiling / trace;
        }
        innovation
    }

    pub fn theta(&self) -> [f64; N] {
        self.theta.into()
    }

    /// Holds each parameter inside `low..=high` (the range physics allows).
    pub fn clamp(&mut self, low: [f64; N], high: [f64; N]) {
        for i in 0..N {
            self.theta[i] = self.theta[i].clamp(low[i], high[i]);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{RngExt, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    #[test]
    fn it_finds_a_line_and_follows_it_when_it_moves() {
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        let mut rls = Rls::new([0.0, 0.0], [10.0, 10.0], 0.05);
        let mut sample = |rls: &mut Rls<2>, a: f64, b: f64| {
            let x = 2.0 * rng.random::<f64>() - 1.0;
            let noise = 0.1 * rng.random::<f64>() - 0.05;
            rls.update([x, 1.0], a * x + b + noise, 0.95);
        };
        for _ in 0..200 {
            sample(&mut rls, 2.0, -1.0);
        }
        let [a, b] = rls.theta();
        assert!((a - 2.0).abs() < 0.05 && (b + 1.0).abs() < 0.05, "{a} {b}");
        // A memory of 20 samples: 100 samples after the step it is the new line.
        for _ in 0..100 {
            sample(&mut rls, 1.5, -1.0);
        }
        let [a, _] = rls.theta();
        assert!((a - 1.5).abs() < 0.05, "{a}");
    }

    #[test]
    fn an_unexcited_parameter_stays_put_and_doubt_never_grows_past_the_start() {
        let mut rls = Rls::new([1.0, 0.0], [1.0, 1.0], 1.0);
        for _ in 0..1000 {
            // Only the second parameter is excited.
            rls.update([0.0, 1.0], 0.5, 0.9);
        }
        assert_eq!(rls.theta()[0], 1.0);
        assert!(rls.covariance.trace() <= 2.0 + 1e-9);
        assert_eq!(rls.update([f64::NAN, 1.0], 0.5, 0.9), 0.0);
        assert!(rls.theta().iter().all(|v| v.is_finite()));
    }
}
