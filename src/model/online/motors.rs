//! Each motor's output beside the others': the autopilot's rate loops make up for a motor
//! that lost thrust by driving it harder (their integrators hide the loss from the rates
//! within seconds), so its share of the four's mean output rises and stays up.
//!
//! Four motors carry the thrust and three moments, so the shares are the moments the
//! loops ask for, and anything else that asks for a moment moves them too: the air's at
//! speed, and the chirps' (whose rates the mixer clips unevenly). They are taken, and
//! compared, in slow flight under the autopilot's or the policy's control only.

/// How long the shares remember \[s]: a manoeuvre shifts the outputs for a fraction of a
/// second, a weak motor for good.
pub const MOTOR_MEMORY_S: f64 = 2.0;
/// Below this mean output the motors idle (landed, or spinning up): their shares say
/// nothing of the vehicle.
const IDLE_OUTPUT: f64 = 0.05;
/// The horizontal speed above which the shares are neither taken nor compared \[m/s].
pub const SLOW_M_S: f64 = 1.5;

/// Each motor's output over the four's mean, remembered for [`MOTOR_MEMORY_S`] of slow
/// flight.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub(super) struct MotorShares {
    shares: Option<[f64; 4]>,
    /// Whether the newest outputs came in slow flight, unexcited.
    slow: bool,
}

impl MotorShares {
    /// Takes the outputs of one grid period of `period_s`, flown at `speed_m_s` over the
    /// ground (`None` where the period was excited).
    pub(super) fn step(&mut self, outputs: [f64; 4], period_s: f64, speed_m_s: Option<f64>) {
        let mean = outputs.iter().sum::<f64>() / 4.0;
        self.slow = speed_m_s.is_some_and(|speed| speed < SLOW_M_S)
            && mean.is_finite()
            && mean >= IDLE_OUTPUT;
        if !self.slow {
            return;
        }
        let now = outputs.map(|output| output / mean);
        let keep = (-period_s / MOTOR_MEMORY_S).exp();
        self.shares = Some(match self.shares {
            Some(shares) => std::array::from_fn(|i| keep * shares[i] + (1.0 - keep) * now[i]),
            None => now,
        });
    }

    /// The shares now; NaN until outputs came (a vehicle that does not send them) and
    /// while the vehicle flies fast.
    pub(super) fn shares(&self) -> [f64; 4] {
        self.shares.filter(|_| self.slow).unwrap_or([f64::NAN; 4])
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_motor_driven_harder_than_the_others_has_the_larger_share() {
        let mut shares = MotorShares::default();
        assert!(shares.shares().iter().all(|s| s.is_nan()));
        for _ in 0..400 {
            shares.step([0.55, 0.5, 0.5, 0.45], 0.05, Some(0.5));
        }
        let [a, b, c, d] = shares.shares();
        assert!((a - 1.1).abs() < 1e-9 && (b - 1.0).abs() < 1e-9, "{a} {b}");
        assert!((c - 1.0).abs() < 1e-9 && (d - 0.9).abs() < 1e-9, "{c} {d}");
        // Fast flight leaves them as they were, unsaid until the vehicle slows again.
        shares.step([0.7, 0.5, 0.5, 0.45], 0.05, Some(3.0));
        assert!(shares.shares().iter().all(|s| s.is_nan()));
        shares.step([0.55, 0.5, 0.5, 0.45], 0.05, Some(0.5));
        assert!((shares.shares()[0] - 1.1).abs() < 1e-9);
        // So do idle motors.
        shares.step([0.0, 0.01, 0.0, 0.0], 0.05, Some(0.0));
        assert!(shares.shares().iter().all(|s| s.is_nan()));
        shares.step([0.55, 0.5, 0.5, 0.45], 0.05, Some(0.5));
        assert!((shares.shares()[0] - 1.1).abs() < 1e-9);
    }
}
