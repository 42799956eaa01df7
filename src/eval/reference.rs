//! References beside the in-distribution tables, each flown over the same rollouts from
//! the start the physics model's observer estimates ([`crate::model::start`]), position,
//! velocity and attitude integrated as the physics model integrates them (RK4, the wrench
//! held over the period):
//!
//! - [`on_recorded_rates`]: the nominal model flown on the recorded body rates. At each
//!   grid step the moment is the one that takes the rates from their recorded value to the
//!   next one, and the force is the nominal model's (drag and thrust). It is what a model
//!   whose rate response were perfect at every grid point would reach with the nominal
//!   forces, so it tells how much of a model's position and velocity error its rate
//!   response is to blame for.
//! - [`nominal_alone`]: the nominal model flown on the recorded commands, its rate loop's
//!   identified response included, with no learned residual: what the identified physics
//!   predicts by itself, so what training added to it (or took from it) shows.

use super::{Divergence, RmseTable, component_error, physical};
use crate::dynamics::RigidBody;
use crate::model::STATE;
use crate::model::nominal::Nominal;
use crate::model::physics::rows::RowPhysics;
use crate::model::start::{Observer, on_rates};
use crate::replay::{Sequence, Transition};

/// The RMSE of the nominal model of `body` flown on the recorded rates over `sequences`
/// (each `history + steps + 1` long, the rollouts of [`super::evaluate`]), each from the
/// start the physics model's observer estimates from its history.
pub fn on_recorded_rates(
    nominal: &Nominal,
    body: &RigidBody,
    sequences: &[Sequence],
    history: usize,
) -> RmseTable {
    scored(
        nominal,
        body,
        sequences,
        history,
        |physics, x, _, here, next| on_rates(physics, x, &here.action, &next.state[9..], here.dt_s),
    )
}

/// The RMSE of the nominal model of `body` alone, flown on the recorded commands over
/// `sequences` as [`on_recorded_rates`] is.
pub fn nominal_alone(
    nominal: &Nominal,
    body: &RigidBody,
    sequences: &[Sequence],
    history: usize,
) -> RmseTable {
    scored(
        nominal,
        body,
        sequences,
        history,
        |physics, x, before, here, _| {
            let (wrench, _) = physics.prior(x, &here.action, &before.action, here.dt_s);
            physics.rk4(x, &wrench, here.dt_s, &mut [[0.0; STATE]; 3])
        },
    )
}

/// Rollouts of `step(physics, x, before, here, next)` (the transition before `here`,
/// `here` itself and the one after it) over `sequences`, scored on what was measured,
/// each up to where it left the physical range.
fn scored(
    nominal: &Nominal,
    body: &RigidBody,
    sequences: &[Sequence],
    history: usize,
    step: impl Fn(
        &RowPhysics<f64>,
        &[f64; STATE],
        &Transition,
        &Transition,
        &Transition,
    ) -> [f64; STATE],
) -> RmseTable {
    let observer = Observer::new(nominal, body);
    let rollouts: Vec<Vec<[f64; STATE]>> = sequences
        .iter()
        .map(|sequence| {
            let mut x = observer.estimate(&sequence[..=history]);
            let mut errors = Vec::new();
            for k in history..sequence.len() - 1 {
                let (here, next) = (&sequence[k], &sequence[k + 1]);
                x = step(
                    observer.physics(),
                    &x,
                    &sequence[k.saturating_sub(1)],
                    here,
                    next,
                );
                if !physical(&x, &next.state) {
                    break;
                }
                errors.push(std::array::from_fn(|c| {
                    component_error(c, x[c], next.state[c])
                }));
            }
            errors
        })
        .collect();
    let steps = sequences.first().map_or(0, |s| s.len() - history - 1);
    let stopped: Vec<usize> = rollouts.iter().map(Vec::len).collect();
    let divergence = Divergence::new(&stopped, steps);
    let mut total = [0.0; STATE];
    let mut points = [0usize; STATE];
    for (sequence, errors) in sequences.iter().zip(&rollouts) {
        for (k, error) in errors.iter().enumerate() {
            if divergence.counts(errors.len(), steps, k) {
                let measured = sequence[history + k + 1].measured;
                for c in (0..STATE).filter(|&c| measured.component(c)) {
                    total[c] += error[c] * error[c];
                    points[c] += 1;
                }
            }
        }
    }
    RmseTable::from_squares(&total, &points, divergence)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::synthetic::{synthetic_body, synthetic_buffer, synthetic_nominal};

    #[test]
    fn a_vehicle_that_obeys_the_nominal_forces_is_flown_again_on_its_recorded_rates() {
        let buffer = synthetic_buffer(2000);
        let windows = crate::eval::id_windows(&buffer, 2, 128, 16, 3).unwrap();
        let table = on_recorded_rates(&synthetic_nominal(), &synthetic_body(), &windows, 2);
        let [position, velocity, attitude, rates] = table.overall();
        // Its rate loop answers a command stepped every period, so the samples do not say
        // quite how the rates moved between them, and some drift is left: 0.24 m, 0.12 m/s,
        // 0.0016 rad. Without the moment it is 1.1 m and 1.1 m/s; without the gyroscopic
        // term 0.33 m, 0.23 m/s and 0.0037 rad.
        assert!(position < 0.3, "position {position} m");
        assert!(velocity < 0.15, "velocity {velocity} m/s");
        assert!(attitude < 0.0025, "attitude {attitude} rad");
        assert_eq!(rates, 0.0);
    }

    #[test]
    fn forces_that_are_not_the_vehicle_s_show_in_the_reference() {
        let buffer = synthetic_buffer(2000);
        let windows = crate::eval::id_windows(&buffer, 2, 128, 16, 3).unwrap();
        let weak = Nominal {
            thrust_n: 0.95 * synthetic_nominal().thrust_n,
            ..synthetic_nominal()
        };
        let table = on_recorded_rates(&weak, &synthetic_body(), &windows, 2);
        let [position, velocity, ..] = table.overall();
        assert!(
            position > 0.5 && velocity > 0.2,
            "{position} m, {velocity} m/s"
        );
    }
}
