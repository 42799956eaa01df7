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

/// Lower edges of the speed bins of [`Coverage::speed_tilt_s`] [m/s] (the last is open).
pub const SPEED_BINS_M_S: [f64; 6] = [0.0, 1.0, 2.0, 3.0, 4.0, 6.0];
/// Lower edges of its tilt bins \[deg] (the last is open).
pub const TILT_BINS_DEG: [f64; 6] = [0.0, 5.0, 10.0, 15.0, 20.0, 30.0];

/// The ranges a collection covered: what a reader checks before trusting a model.
#[derive(Debug, Clone, PartialEq, Default, serde::Serialize)]
pub struct Coverage {
    /// Body rates p, q, r: [min, max] [rad/s].
    pub rates_rad_s: [[f64; 2]; 3],
    /// Body velocity u, v, w: [min, max] [m/s].
    pub velocity_m_s: [[f64; 2]; 3],
    /// Thrust command: [min, max].
    pub thrust: [f64; 2],
    /// Seconds flown per speed bin (rows, [`SPEED_BINS_M_S`]) and tilt bin (columns,
    /// [`TILT_BINS_DEG`]): where in the flight envelope the data lies.
    pub speed_tilt_s: [[f64; 6]; 6],
}

/// The bin of `value` among lower `edges`.
fn bin(edges: &[f64; 6], value: f64) -> usize {
    edges.iter().rposition(|&edge| value >= edge).unwrap_or(0)
}

/// The speed bin ([`SPEED_BINS_M_S`]) and tilt bin ([`TILT_BINS_DEG`]) `t` was flown in.
pub fn cell(t: &Transition) -> (usize, usize) {
    let [u, v, w] = [t.state[3], t.state[4], t.state[5]];
    let speed = (u * u + v * v + w * w).sqrt();
    // The angle between the body's down axis and the vertical.
    let tilt = (t.state[6].cos() * t.state[7].cos())
        .clamp(-1.0, 1.0)
        .acos();
    (
        bin(&SPEED_BINS_M_S, speed),
        bin(&TILT_BINS_DEG, tilt.to_degrees()),
    )
}

impl Coverage {
    /// Seconds in each speed bin, over every tilt.
    pub fn speed_s(&self) -> [f64; SPEED_BINS_M_S.len()] {
        self.speed_tilt_s.map(|row| row.iter().sum())
    }

    pub fn of<'a>(transitions: impl IntoIterator<Item = &'a Transition>) -> Self {
        let mut rates = [[f64::INFINITY, f64::NEG_INFINITY]; 3];
        let mut velocity = [[f64::INFINITY, f64::NEG_INFINITY]; 3];
        let mut thrust = [f64::INFINITY, f64::NEG_INFINITY];
        let mut speed_tilt_s = [[0.0; 6]; 6];
        let mut any = false;
        for t in transitions {
            any = true;
            let (speed, tilt) = cell(t);
            speed_tilt_s[speed][tilt] += t.dt_s;
            thrust = [thrust[0].min(t.action[3]), thrust[1].max(t.action[3])];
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
                thrust,
                speed_tilt_s,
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

    #[test]
    fn coverage_bins_each_second_by_speed_and_tilt() {
        let at = |u: f64, roll_deg: f64| Transition {
            time_s: 0.0,
            state: [
                0.0,
                0.0,
                0.0,
                u,
                0.0,
                0.0,
                roll_deg.to_radians(),
                0.0,
                0.0,
                0.0,
                0.0,
                0.0,
            ],
            action: [0.0, 0.0, 0.0, 0.5],
            dt_s: 0.05,
            source: super::super::Source::Chirp,
            segment: 0,
            measured: crate::telemetry::Measured::ALL,
            saturated: false,
        };
        let flown = [at(0.2, 2.0), at(0.2, 2.0), at(2.5, 12.0), at(9.0, 40.0)];
        let coverage = Coverage::of(&flown);
        assert!((coverage.speed_tilt_s[0][0] - 0.10).abs() < 1e-12, "hover");
        assert!(
            (coverage.speed_tilt_s[2][2] - 0.05).abs() < 1e-12,
            "2-3 m/s, 10-15 deg"
        );
        assert!(
            (coverage.speed_tilt_s[5][5] - 0.05).abs() < 1e-12,
            "the open bins"
        );
        let total: f64 = coverage.speed_tilt_s.iter().flatten().sum();
        assert!((total - 0.20).abs() < 1e-12);
        assert_eq!(coverage.thrust, [0.5, 0.5]);
    }
}
