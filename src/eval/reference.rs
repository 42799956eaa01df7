//! A reference beside the in-distribution tables: the nominal model flown on the recorded
//! body rates. At each grid step the moment is the one that takes the rates from their
//! recorded value to the next one, and the force is the nominal model's (drag and thrust);
//! position, velocity and attitude are integrated as the physics model integrates them
//! (RK4, the wrench held over the period).
//!
//! It is what a model whose rate response were perfect at every grid point would reach
//! with the nominal forces, so it tells how much of a model's position and velocity error
//! its rate response is to blame for. What is left comes from the grid: a 20 Hz sample of
//! the rates does not say how they moved between samples, and attitude integrated from
//! them drifts. On the main job (seed 0) it is 0.16 m, 0.062 m/s and 0.004 rad over the
//! paper's 128 steps, where the physics model is at 0.24 m, 0.106 m/s and 0.007 rad. Given
//! the recorded attitude as well, the nominal forces alone leave 0.067 m and 0.027 m/s:
//! most of the reference's drift is attitude integrated from the rates' samples.

use nalgebra::Vector3;

use super::{RmseTable, component_error};
use crate::dynamics::{EulerState, Integrator, RigidBody, Wrench, YawUnwrapper};
use crate::model::STATE;
use crate::model::identify::Nominal;
use crate::replay::Sequence;

/// The RMSE of the nominal model of `body` flown on the recorded rates over `sequences`
/// (each `history + steps + 1` long, the rollouts of [`super::evaluate`]).
pub fn on_recorded_rates(
    nominal: &Nominal,
    body: &RigidBody,
    sequences: &[Sequence],
    history: usize,
) -> RmseTable {
    let inertia = body.inertia_kg_m2();
    let mut total = [0.0; STATE];
    let mut points = 0usize;
    for sequence in sequences {
        let mut x = sequence[history].state;
        for pair in sequence[history..].windows(2) {
            let (here, next) = (&pair[0], &pair[1]);
            let dt = here.dt_s;
            let rates = Vector3::new(x[9], x[10], x[11]);
            let recorded = Vector3::new(next.state[9], next.state[10], next.state[11]);
            // The force does not depend on the setpoint before; the moment is replaced.
            let force = nominal
                .wrench(inertia, &x, &here.action, &here.action, dt)
                .force_body_n;
            let wrench = Wrench {
                force_body_n: force,
                moment_body_nm: inertia * (recorded - rates) / dt + rates.cross(&(inertia * rates)),
            };
            let stepped = body.step(
                &EulerState::from_array(&x).to_rigid_body(),
                &wrench,
                dt,
                Integrator::Rk4,
            );
            let mut unwrap = YawUnwrapper::default();
            unwrap.unwrap(x[8]);
            x = EulerState::from_rigid_body(&stepped, &mut unwrap).to_array();
            x[9..].copy_from_slice(&next.state[9..]);
            for (c, sum) in total.iter_mut().enumerate() {
                *sum += component_error(c, x[c], next.state[c]).powi(2);
            }
            points += 1;
        }
    }
    RmseTable::from_components(&total.map(|s| (s / points.max(1) as f64).sqrt()))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::dynamics::STANDARD_GRAVITY_M_S2;
    use crate::model::synthetic::synthetic_buffer;
    use nalgebra::Matrix3;

    /// The synthetic flight's own forces: linear drag 0.2 N/(m/s) across, and thrust
    /// that holds its 2 kg at a command of 0.5.
    fn synthetic_nominal() -> Nominal {
        Nominal {
            thrust_n: 2.0 * STANDARD_GRAVITY_M_S2 / 0.5,
            hover_thrust: 0.5,
            drag_linear_n_s_m: [0.2, 0.2, 0.0],
            drag_quadratic_n_s2_m2: [0.0; 3],
            rate_time_constant_s: [f64::INFINITY; 3],
            rate_gain: [0.0; 3],
            rate_lag_gain: [0.0; 3],
            fit_r2: [0.0; 6],
            samples: 0,
        }
    }

    fn synthetic_body() -> RigidBody {
        RigidBody::new(
            2.0,
            Matrix3::from_diagonal(&Vector3::new(0.0217, 0.0217, 0.040)),
        )
        .unwrap()
    }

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
