//! Where a physics rollout starts: the state estimate the vehicle reported, filtered over
//! the window's history by the nominal model flown on the recorded rates.
//!
//! A rollout carries the error of its first state to its end: a tilt error `e` turns the
//! thrust into a sideways acceleration `g e`, over all 128 steps. Every recorded state of
//! the history says something about the start, so the start is estimated from all of them
//! by a constant-gain observer (a steady-state Kalman filter): it predicts each recorded
//! state from its estimate of the one before (`on_rates`: the nominal forces, and the
//! moment that takes the recorded rate to the next) and moves towards the record by a gain
//! per quantity (position, velocity, attitude; the rates are taken as recorded).
//!
//! The gains are fitted on the replay ([`fit_gain`]): those that predict the next recorded
//! state best, which for a linear system with white noise is the Kalman gain. Where the
//! estimate's errors are slow (an EKF on a real vehicle), the fit finds high gains and the
//! start stays close to what was recorded.

use nalgebra::Vector3;

use super::STATE;
use super::nominal::{Group, Nominal, RECORDED_START, Source};
use super::physics::rows::RowPhysics;
use crate::dynamics::{RigidBody, wrap_pi};
use crate::replay::Transition;

/// The gains [`fit_gain`] tries, largest first.
const CANDIDATES: [f64; 13] = [
    1.0, 0.7, 0.5, 0.35, 0.25, 0.18, 0.12, 0.08, 0.05, 0.035, 0.025, 0.018, 0.012,
];

/// Transitions [`fit_gain`] reads at most (the newest): 17 minutes of flight on the grid
/// is plenty for three numbers, and keeps an hour-long replay's identification quick.
const FIT_TRANSITIONS: usize = 20_000;

/// One grid step of the model's physics from `x` under `action` held over `dt`, the force
/// the nominal model's and the moment the one that carries the rates to `next_rates`
/// (gyroscopic term included), which they are then set to.
pub(crate) fn on_rates(
    physics: &RowPhysics<f64>,
    x: &[f64; STATE],
    action: &[f64; 4],
    next_rates: &[f64],
    dt: f64,
) -> [f64; STATE] {
    // The force does not depend on the setpoint before; the moment is replaced.
    let (prior, _) = physics.prior(x, action, action, dt);
    let rates = [x[9], x[10], x[11]];
    let change = physics.moment(&std::array::from_fn(|i| (next_rates[i] - rates[i]) / dt));
    let momentum = physics.moment(&rates);
    let gyroscopic = Vector3::from(rates).cross(&Vector3::from(momentum));
    let wrench: [f64; 6] = std::array::from_fn(|a| {
        if a < 3 {
            prior[a]
        } else {
            change[a - 3] + gyroscopic[a - 3]
        }
    });
    let mut next = physics.rk4(x, &wrench, dt, &mut [[0.0; STATE]; 3]);
    next[9..].copy_from_slice(&next_rates[..3]);
    next
}

/// The observer of a nominal model.
#[derive(Debug, Clone)]
pub struct Observer {
    physics: RowPhysics<f64>,
    /// Position, velocity, attitude.
    gain: [f64; 3],
}

impl Observer {
    /// With the gains `nominal` was identified with.
    pub fn new(nominal: &Nominal, body: &RigidBody) -> Self {
        Self::with_gain(nominal, body, nominal.start_gain)
    }

    fn with_gain(nominal: &Nominal, body: &RigidBody, gain: [f64; 3]) -> Self {
        Self {
            physics: RowPhysics::new(nominal, body.mass_kg(), body.inertia_kg_m2()),
            gain,
        }
    }

    /// The physics it predicts with.
    pub(crate) fn physics(&self) -> &RowPhysics<f64> {
        &self.physics
    }

    /// The estimate of the last state of `past` (consecutive transitions of one flight,
    /// oldest first), from all of them.
    ///
    /// # Panics
    /// If `past` is empty (a rollout window always holds its start).
    pub fn estimate(&self, past: &[Transition]) -> [f64; STATE] {
        let mut estimate = past.first().expect("a window holds its start").state;
        for (k, pair) in past.windows(2).enumerate() {
            estimate = self.update(&estimate, &pair[0], &pair[1], k + 1).0;
        }
        estimate
    }

    /// The estimate of `next` from the estimate of `here`'s state, the `updates`-th, and
    /// the squared innovation of each quantity (summed over its three components).
    ///
    /// The gain starts as a running mean's (1/2, 1/3, ...) and settles at the observer's:
    /// the first recorded state is not known better than the ones after it. A quantity
    /// `next` did not measure (interpolated between slower samples) corrects nothing.
    fn update(
        &self,
        estimate: &[f64; STATE],
        here: &Transition,
        next: &Transition,
        updates: usize,
    ) -> ([f64; STATE], [f64; 3]) {
        let (measured, next) = (next.measured, &next.state);
        let predicted = on_rates(&self.physics, estimate, &here.action, &next[9..], here.dt_s);
        let mut updated = predicted;
        let mut innovation = [0.0; 3];
        for c in (0..9).filter(|&c| measured.component(c)) {
            let quantity = c / 3;
            let gain = self.gain[quantity].max(1.0 / (updates as f64 + 1.0));
            let error = match quantity {
                2 => wrap_pi(next[c] - predicted[c]),
                _ => next[c] - predicted[c],
            };
            innovation[quantity] += error * error;
            updated[c] = predicted[c] + gain * error;
        }
        (updated, innovation)
    }

    /// Mean squared innovation of each quantity over the flights of `transitions`.
    fn innovation(&self, transitions: &[Transition]) -> [f64; 3] {
        let mut total = [0.0; 3];
        let mut count = 0usize;
        let mut estimate = None;
        let mut updates = 0;
        for pair in transitions.windows(2) {
            let (here, next) = (&pair[0], &pair[1]);
            if here.segment != next.segment || here.dt_s <= 0.0 {
                estimate = None;
                continue;
            }
            let from = estimate.get_or_insert_with(|| {
                updates = 0;
                here.state
            });
            updates += 1;
            let (updated, innovation) = self.update(from, here, next, updates);
            *from = updated;
            for (sum, i) in total.iter_mut().zip(innovation) {
                *sum += i;
            }
            count += 1;
        }
        total.map(|t| t / count.max(1) as f64)
    }
}

/// The observer's gains for the flights of `transitions` (recorded order) under
/// `nominal`: per quantity, the candidate that predicts the next recorded state best.
/// Attitude is fitted first (its prediction needs only the rates), then velocity (which
/// the attitude tilts), then position; [`RECORDED_START`] where there is nothing to fit.
pub fn fit_gain(nominal: &Nominal, body: &RigidBody, transitions: &[Transition]) -> [f64; 3] {
    let newest = &transitions[transitions.len().saturating_sub(FIT_TRANSITIONS)..];
    let mut gain = RECORDED_START;
    for quantity in [2, 1, 0] {
        let mut best = (f64::INFINITY, RECORDED_START[quantity]);
        for candidate in CANDIDATES {
            gain[quantity] = candidate;
            let cost = Observer::with_gain(nominal, body, gain).innovation(newest)[quantity];
            if cost < best.0 {
                best = (cost, candidate);
            }
        }
        gain[quantity] = best.1;
    }
    gain
}

/// [`fit_gain`] on the `seen` flight, judged on the `held_out` one: a quantity whose fitted
/// gain predicts the held-out record worse than taking each state as recorded keeps
/// [`RECORDED_START`]. Also the group's report.
pub fn judged_gain(
    nominal: &Nominal,
    body: &RigidBody,
    seen: &[Transition],
    held_out: &[Transition],
) -> ([f64; 3], Group) {
    let fitted = fit_gain(nominal, body, seen);
    let error = Observer::with_gain(nominal, body, fitted).innovation(held_out);
    let recorded = Observer::with_gain(nominal, body, RECORDED_START).innovation(held_out);
    let names = ["position", "velocity", "attitude"];
    let mut gain = fitted;
    let mut fell_back = Vec::new();
    for q in 0..3 {
        if error[q] > recorded[q] || error[q].is_nan() {
            gain[q] = RECORDED_START[q];
            fell_back.push(names[q]);
        }
    }
    let source = if fell_back.is_empty() {
        Source::Fit
    } else {
        Source::Prior {
            why: format!(
                "{} as recorded: the fitted gain predicts the held-out flight worse",
                fell_back.join(", ")
            ),
        }
    };
    let group = Group {
        name: "observer".to_owned(),
        value: gain.to_vec(),
        std: vec![None; 3],
        at_bound: vec![false; 3],
        held_out_error: Some(error.iter().sum()),
        prior_error: recorded.iter().sum(),
        source,
    };
    (gain, group)
}

#[cfg(test)]
mod tests;
