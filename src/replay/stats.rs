//! Normalisation statistics and coverage of recorded data.

use super::Transition;

/// Running mean and standard deviation per state and action dimension (Welford).
#[derive(Debug, Clone, PartialEq, Default, serde::Serialize)]
pub struct Normaliser {
    pub count: u64,
    pub mean: Vec<f64>,
    #[serde(skip)]
    m2: Vec<f64>,
}

impl Normaliser {
    pub fn add(&mut self, values: &[f64]) {
        if self.mean.is_empty() {
            self.mean = vec![0.0; values.len()];
            self.m2 = vec![0.0; values.len()];
        }
        self.count += 1;
        let n = self.count as f64;
        for (i, &v) in values.iter().enumerate() {
            let delta = v - self.mean[i];
            self.mean[i] += delta / n;
            self.m2[i] += delta * (v - self.mean[i]);
        }
    }

    /// Standard deviation per dimension, floored so that a constant dimension normalises
    /// to zero instead of dividing by zero.
    pub fn std(&self) -> Vec<f64> {
        let n = self.count.max(2) as f64 - 1.0;
        self.m2.iter().map(|m| (m / n).sqrt().max(1e-6)).collect()
    }
}

/// The ranges a collection covered: what a reader checks before trusting a model.
#[derive(Debug, Clone, PartialEq, Default, serde::Serialize)]
pub struct Coverage {
    /// Body rates p, q, r: [min, max] [rad/s].
    pub rates_rad_s: [[f64; 2]; 3],
    /// Body velocity u, v, w: [min, max] [m/s].
    pub velocity_m_s: [[f64; 2]; 3],
}

impl Coverage {
    pub fn of<'a>(transitions: impl IntoIterator<Item = &'a Transition>) -> Self {
        let mut rates = [[f64::INFINITY, f64::NEG_INFINITY]; 3];
        let mut velocity = [[f64::INFINITY, f64::NEG_INFINITY]; 3];
        let mut any = false;
        for t in transitions {
            any = true;
            for axis in 0..3 {
                let v = t.state[3 + axis];
                velocity[axis] = [velocity[axis][0].min(v), velocity[axis][1].max(v)];
                let r = t.state[9 + axis];
                rates[axis] = [rates[axis][0].min(r), rates[axis][1].max(r)];
            }
        }
        if any {
            Self {
                rates_rad_s: rates,
                velocity_m_s: velocity,
            }
        } else {
            Self::default()
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn mean_and_std_of_a_known_sample() {
        let mut n = Normaliser::default();
        for v in [2.0, 4.0, 4.0, 4.0, 5.0, 5.0, 7.0, 9.0] {
            n.add(&[v, 1.0]);
        }
        assert!((n.mean[0] - 5.0).abs() < 1e-12);
        assert!((n.std()[0] - (32.0f64 / 7.0).sqrt()).abs() < 1e-12);
        assert_eq!(
            n.std()[1],
            1e-6,
            "a constant dimension is floored, not zero"
        );
    }
}
