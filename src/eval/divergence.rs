//! When a rollout has diverged: its error past what a multirotor could fly apart from
//! the record. Such a rollout is stopped and counted, and left out of its table.

use crate::model::STATE;

/// Largest velocity error along a body axis a rollout may have [m/s]: past it, the model
/// has the vehicle faster than a multirotor flies.
const MAX_VELOCITY_ERROR_M_S: f64 = 50.0;
/// Largest body-rate error [rad/s]: 2000 deg/s, the end of a flight controller's gyro
/// range.
const MAX_RATE_ERROR_RAD_S: f64 = 35.0;
/// Largest position error \[m].
const MAX_POSITION_ERROR_M: f64 = 1000.0;

/// Whether a `predicted` state is still within the physical range of the `recorded` one:
/// finite, and off by less than a multirotor could fly apart from it.
pub fn physical(predicted: &[f64; STATE], recorded: &[f64; STATE]) -> bool {
    let off = |range: std::ops::Range<usize>, limit: f64| {
        range
            .into_iter()
            .all(|c| (predicted[c] - recorded[c]).abs() <= limit)
    };
    predicted.iter().all(|v| v.is_finite())
        && off(0..3, MAX_POSITION_ERROR_M)
        && off(3..6, MAX_VELOCITY_ERROR_M_S)
        && off(9..12, MAX_RATE_ERROR_RAD_S)
}

/// Rollouts that left the physical range, and where the first did.
#[derive(Debug, Clone, Copy, Default, PartialEq, serde::Serialize)]
pub struct Divergence {
    /// Rollouts stopped because they left the range ([`physical`]); the table is over the
    /// rest (over every rollout's steps before it stopped, when none is left).
    pub diverged: usize,
    /// Rollouts in all.
    pub rollouts: usize,
    /// The earliest step (1-based) a rollout diverged at.
    pub first_step: Option<usize>,
}

impl Divergence {
    /// Where each of `rollouts` stopped (`stopped[i]` is `steps` when it never did).
    pub(super) fn new(stopped: &[usize], steps: usize) -> Self {
        let diverged: Vec<usize> = stopped.iter().copied().filter(|&k| k < steps).collect();
        Self {
            diverged: diverged.len(),
            rollouts: stopped.len(),
            first_step: diverged.iter().min().map(|k| k + 1),
        }
    }

    /// Whether step `k` of a rollout that stopped at `stopped` counts.
    pub(super) fn counts(&self, stopped: usize, steps: usize, k: usize) -> bool {
        if self.diverged < self.rollouts {
            stopped == steps
        } else {
            k < stopped
        }
    }

    /// A line for the reader, when any diverged.
    pub fn describe(&self) -> Option<String> {
        (self.diverged > 0).then(|| {
            let over = if self.diverged < self.rollouts {
                "the RMSE is over the others"
            } else {
                "the RMSE is over the steps before each stopped"
            };
            format!(
                "{} of {} rollouts diverged (left the physical range), the first at step {}; {over}",
                self.diverged,
                self.rollouts,
                self.first_step.unwrap_or(0)
            )
        })
    }
}
