//! The nominal model, identified from recorded flight before anything is trained: thrust
//! per unit of the thrust command, linear and quadratic drag per body axis, and a
//! first-order response of each body rate to its setpoint. These are what a physics prior
//! needs besides the mass and inertia, which come from the configuration.
//!
//! The equations, in body FRD with still air (state velocity `v`, rates `w`, thrust
//! command `T`, gravity in the body `g_b = R^T g e_z`):
//! - translation: `m (dv/dt + w x v - g_b) = -k T e_z - d1 . v - d2 . v|v|`, per axis;
//! - rates: `dw_i/dt = (K_i w_sp,i - w_i) / tau_i`, fitted step to step on the grid, the
//!   setpoint a mix of the period's and the one before (`K_i` split between them: the
//!   loop lags its setpoint by its motors and filters, a second order the first-order
//!   response alone would push into its gain). `K_i` is at most 1 ([`prior::RATE_GAIN`]):
//!   1 where the loop integrates its error, less where the airframe's damping holds a
//!   proportional loop back.
//!
//! A real log is not a chirp flight: the estimate lags, the thrust barely moves, a
//! least-squares fit happily finds negative drag (energy from nowhere, and a rollout that
//! runs away). So every parameter is fitted inside the range physics allows it and pulled
//! towards a prior built from the configured mass ([`prior`]), and every group is judged on
//! a fifth of the flight it did not see: the prior flies where it predicts better.

mod fit;
mod groups;
pub mod prior;
pub(super) mod rows;

use nalgebra::DVector;

use crate::dynamics::{RigidBody, STANDARD_GRAVITY_M_S2};
use crate::model::nominal::Nominal;
use crate::replay::Transition;
use fit::Parameter;
use prior::Prior;
use rows::Rows;

#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum IdentifyError {
    #[error(
        "{found} usable transitions (three in a row of one segment each); the nominal model \
         needs {needed}: record more flight"
    )]
    TooFew { found: usize, needed: usize },
}

/// Fewest transitions the fits are asked to work from.
pub const MIN_SAMPLES: usize = 200;

/// Identifies the nominal model of `body` from `transitions` (in recorded order): each
/// group fitted under the bounds physics sets and pulled towards the prior of
/// [`prior::Prior`], on four fifths of the flight; judged on the fifth held out, where the
/// prior flies instead if it predicts better; then the observer's gains ([`super::start`]),
/// judged the same way.
///
/// # Errors
/// [`IdentifyError::TooFew`] when there is too little flight.
pub fn identify(transitions: &[Transition], body: &RigidBody) -> Result<Nominal, IdentifyError> {
    let mass_kg = body.mass_kg();
    let all = Rows::new(transitions, mass_kg);
    if all.n < MIN_SAMPLES {
        return Err(IdentifyError::TooFew {
            found: all.n,
            needed: MIN_SAMPLES,
        });
    }
    let (seen_flight, held_out_flight) = rows::split(transitions);
    let (seen, held_out) = (
        Rows::new(&seen_flight, mass_kg),
        Rows::new(&held_out_flight, mass_kg),
    );
    let parts = groups::Parts {
        seen: &seen,
        held_out: &held_out,
        all: &all,
    };
    let prior = Prior::new(mass_kg, all.thrust.mean());
    let mut report = Vec::new();
    let mut drag_linear = [0.0; 3];
    let mut drag_quadratic = [0.0; 3];
    let drag = [prior.drag_linear(), prior.drag_quadratic()];
    for axis in 0..2 {
        let (b, group) = groups::linear(
            &format!("drag {}", ["F", "R"][axis]),
            &parts,
            |rows| rows.translation(axis),
            |rows| rows.force[axis].clone(),
            &drag,
        );
        [drag_linear[axis], drag_quadratic[axis]] = [b[0], b[1]];
        report.push(group);
    }
    // Along D the thrust first, the drag at its prior; then the drag beside that thrust.
    let vertical = |rows: &Rows| rows.translation(2);
    let force = |rows: &Rows| rows.force[2].clone();
    let fixed = |p: Parameter| Parameter::fixed(p.prior);
    let (b, thrust) = groups::linear(
        "thrust",
        &parts,
        vertical,
        force,
        &[prior.thrust(), fixed(drag[0]), fixed(drag[1])],
    );
    let thrust_n = b[0];
    report.push(thrust);
    let (b, group) = groups::linear(
        "drag D",
        &parts,
        vertical,
        force,
        &[Parameter::fixed(thrust_n), drag[0], drag[1]],
    );
    [drag_linear[2], drag_quadratic[2]] = [b[1], b[2]];
    report.push(group);
    let mut rate_time_constant_s = [0.0; 3];
    let mut rate_gain = [0.0; 3];
    let mut rate_lag_gain = [0.0; 3];
    for axis in 0..3 {
        let (rate, group) = groups::rate(&parts, axis, &prior);
        rate_time_constant_s[axis] = rate.time_constant_s;
        rate_gain[axis] = rate.gain;
        rate_lag_gain[axis] = rate.gain * rate.lag_share;
        report.push(group);
    }
    let mut nominal = Nominal {
        thrust_n,
        hover_thrust: mass_kg * STANDARD_GRAVITY_M_S2 / thrust_n,
        drag_linear_n_s_m: drag_linear,
        drag_quadratic_n_s2_m2: drag_quadratic,
        rate_time_constant_s,
        rate_gain,
        rate_lag_gain,
        start_gain: super::nominal::RECORDED_START,
        force_offset_n: [0.0; 3],
        rate_offset_rad_s: [0.0; 3],
        fit_r2: [0.0; 6],
        samples: all.n,
        groups: Vec::new(),
    };
    nominal.fit_r2 = explained(&nominal, &all);
    let (gain, observer) =
        super::start::judged_gain(&nominal, body, &seen_flight, &held_out_flight);
    nominal.start_gain = gain;
    report.push(observer);
    nominal.groups = report;
    Ok(nominal)
}

/// The share of the variance of each fit's target that `nominal` explains on `rows` (R^2):
/// the body force per axis, then the next rates.
fn explained(nominal: &Nominal, rows: &Rows) -> [f64; 6] {
    let r2 = |residual: f64, target: &DVector<f64>| {
        let total = rows::spread(target);
        if total > 0.0 {
            1.0 - residual / total
        } else {
            0.0
        }
    };
    let mut out = [0.0; 6];
    for axis in 0..3 {
        let mut b = vec![
            nominal.drag_linear_n_s_m[axis],
            nominal.drag_quadratic_n_s2_m2[axis],
        ];
        if axis == 2 {
            b.insert(0, nominal.thrust_n);
        }
        let residual =
            fit::mean_squared_error(&rows.translation(axis), &rows.force[axis], &b) * rows.n as f64;
        out[axis] = r2(residual, &rows.force[axis]);
        let gain = nominal.rate_gain[axis];
        let rate = groups::Rate {
            time_constant_s: nominal.rate_time_constant_s[axis],
            gain,
            lag_share: if gain > 0.0 {
                nominal.rate_lag_gain[axis] / gain
            } else {
                0.0
            },
        };
        out[3 + axis] = r2(
            rate.error(rows, axis) * rows.n as f64,
            &rows.rate_next[axis],
        );
    }
    out
}

#[cfg(test)]
mod tests;
