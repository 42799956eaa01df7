//! Each motor's output beside the others': the autopilot's rate loops make up for a motor
//! that lost thrust by driving it harder (their integrators hide the loss from the rates
//! within seconds), so its share of the four's mean output rises and stays up.
//!
//! Four motors carry the thrust and three moments, so the shares are the moments the
//! loops ask for, and anything else that asks for a moment moves them too: the air's at
//! speed, a manoeuvre's, the chirps' (whose rates the mixer clips unevenly), and a
//! policy's that holds the vehicle otherwise than the autopilot does. They are taken, and
//! compared, in slow and steady flight under the autopilot's (or the pilot's) control
//! only.

/// How long the shares remember \[s]: a manoeuvre shifts the outputs for a fraction of a
/// second, a weak motor for good.
pub const MOTOR_MEMORY_S: f64 = 2.0;
/// Below this mean output the motors idle (landed, or spinning up): their shares say
/// nothing of the vehicle.
const IDLE_OUTPUT: f64 = 0.05;
/// The horizontal speed above which the shares are neither taken nor compared \[m/s].
pub const SLOW_M_S: f64 = 1.5;
/// The body-rate setpoint above which they are not either \[rad/s]: a manoeuvre asks
/// for moments.
pub const STEADY_RATE_RAD_S: f64 = 0.3;
/// How long flight must have been steady before its shares count \[s]: the rate loops'
/// integrators hold what fast flight asked of them for a while after it.
const SETTLED_S: f64 = 0.5;

/// Each motor's output over the four's mean, remembered for [`MOTOR_MEMORY_S`] of slow
/// flight.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub(super) struct MotorShares {
    shares: Option<[f64; 4]>,
    /// How long the flight has been steady \[s].
    steady_s: f64,
    /// Whether the newest outputs came in slow, steady flight under the autopilot.
    slow: bool,
}

impl MotorShares {
    /// Takes the outputs of one grid period of `period_s`, flown at `speed_m_s` over the
    /// ground (`None` where the period was not steady flight under the autopilot).
    pub(super) fn step(&mut self, outputs: [f64; 4], period_s: f64, speed_m_s: Option<f64>) {
        let mean = outputs.iter().sum::<f64>() / 4.0;
        let steady = speed_m_s.is_some_and(|speed| speed < SLOW_M_S)
            && mean.is_finite()
            && mean >= IDLE_OUTPUT;
        self.steady_s = if steady {
            self.steady_s + period_s
        } else {
            0.0
        };
        self.slow = self.steady_s >= SETTLED_S;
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
        // The loops settle for a while before the shares count again.
        let settle = |shares: &mut MotorShares| {
            let mut steps = 0;
            while shares.shares()[0].is_nan() {
                shares.step([0.55, 0.5, 0.5, 0.45], 0.05, Some(0.5));
                steps += 1;
                assert!(steps < 100, "never counted again");
            }
            let waited_s = f64::from(steps - 1) * 0.05;
            assert!((waited_s - SETTLED_S).abs() < 0.06, "{waited_s} s");
            assert!((shares.shares()[0] - 1.1).abs() < 1e-9);
        };
        shares.step([0.7, 0.5, 0.5, 0.45], 0.05, Some(3.0));
        assert!(shares.shares().iter().all(|s| s.is_nan()));
        settle(&mut shares);
        // So do idle motors and unsteady flight.
        shares.step([0.0, 0.01, 0.0, 0.0], 0.05, Some(0.0));
        assert!(shares.shares().iter().all(|s| s.is_nan()));
        settle(&mut shares);
        shares.step([0.7, 0.5, 0.5, 0.45], 0.05, None);
        assert!(shares.shares().iter().all(|s| s.is_nan()));
        settle(&mut shares);
    }
}
