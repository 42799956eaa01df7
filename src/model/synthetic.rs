//! A synthetic flight for benchmarks and tests of the models: real rigid-body physics under
//! a simple rate loop, made in milliseconds without running the simulator.

use crate::replay::{ReplayBuffer, Source, Transition};

/// A synthetic flight, one long segment: the reference airframe under a simple rate loop
/// (moment proportional to the rate error) and collective thrust, flown on smooth
/// multi-sine rate and thrust commands, integrated at 1 kHz and sampled at 20 Hz. Real
/// physics, so a model can learn it, and no simulator run, so a benchmark or test makes
/// it in milliseconds.
pub fn synthetic_buffer(transitions: usize) -> ReplayBuffer {
    use crate::dynamics::{
        EulerState, Integrator, RigidBodyState, STANDARD_GRAVITY_M_S2, Wrench, YawUnwrapper,
    };
    use nalgebra::Vector3;
    let body = synthetic_body();
    let mut x = RigidBodyState {
        position_ned_m: Vector3::new(0.0, 0.0, -5.0),
        ..RigidBodyState::default()
    };
    let mut unwrap = YawUnwrapper::default();
    let mut buffer = ReplayBuffer::new(transitions.max(1));
    let hover = 0.5;
    let command = |t: f64| {
        let rates = Vector3::new(
            0.6 * (1.3 * t).sin() + 0.3 * (3.1 * t).sin(),
            0.6 * (1.1 * t + 1.0).sin() + 0.3 * (2.7 * t).sin(),
            0.3 * (0.7 * t).sin(),
        );
        (rates, hover + 0.05 * (0.9 * t).sin())
    };
    for i in 0..transitions {
        let t = i as f64 * 0.05;
        let (rates, thrust) = command(t);
        let state = EulerState::from_rigid_body(&x, &mut unwrap).to_array();
        buffer
            .push(Transition {
                time_s: t,
                state,
                action: [rates.x, rates.y, rates.z, thrust],
                dt_s: 0.05,
                source: Source::Chirp,
                segment: 0,
                measured: crate::telemetry::Measured::ALL,
                saturated: false,
            })
            .expect("synthetic flight is finite");
        for _ in 0..50 {
            let wrench = Wrench {
                force_body_n: Vector3::new(
                    -0.2 * x.velocity_body_m_s.x,
                    -0.2 * x.velocity_body_m_s.y,
                    -thrust / hover * 2.0 * STANDARD_GRAVITY_M_S2,
                ),
                moment_body_nm: body.inertia_kg_m2() * ((rates - x.rates_body_rad_s) * 12.0),
            };
            x = body.step(&x, &wrench, 1e-3, Integrator::Rk4);
        }
    }
    buffer
}

/// The synthetic flight's airframe: the reference one (2 kg, diag(0.0217, 0.0217, 0.040)).
pub fn synthetic_body() -> crate::dynamics::RigidBody {
    crate::dynamics::RigidBody::new(
        2.0,
        nalgebra::Matrix3::from_diagonal(&nalgebra::Vector3::new(0.0217, 0.0217, 0.040)),
    )
    .expect("the reference airframe is physical")
}

/// The synthetic flight's own forces as a nominal model: linear drag 0.2 N/(m/s) across,
/// and thrust that holds its 2 kg at a command of 0.5 (its rate loop is not first order,
/// so there is no rate response).
#[cfg(test)]
pub(crate) fn synthetic_nominal() -> crate::model::nominal::Nominal {
    crate::model::nominal::Nominal {
        thrust_n: 2.0 * crate::dynamics::STANDARD_GRAVITY_M_S2 / 0.5,
        hover_thrust: 0.5,
        drag_linear_n_s_m: [0.2, 0.2, 0.0],
        drag_quadratic_n_s2_m2: [0.0; 3],
        rate_time_constant_s: [f64::INFINITY; 3],
        rate_gain: [0.0; 3],
        rate_lag_gain: [0.0; 3],
        start_gain: crate::model::nominal::RECORDED_START,
        force_offset_n: [0.0; 3],
        rate_offset_rad_s: [0.0; 3],
        fit_r2: [0.0; 6],
        samples: 0,
        groups: Vec::new(),
    }
}

/// States near a hover at 5 m, drawn independently: small velocities, tilts and rates,
/// hover commands, as a replay's are between manoeuvres. Starts for imagination (the
/// synthetic flight above tumbles within seconds: its rates are not closed on attitude).
pub fn near_hover(transitions: usize) -> ReplayBuffer {
    use rand::RngExt;
    let mut rng = <rand_chacha::ChaCha8Rng as rand::SeedableRng>::seed_from_u64(9);
    let mut buffer = ReplayBuffer::new(transitions);
    for i in 0..transitions {
        let mut around = |spread: f64| spread * (2.0 * rng.random::<f64>() - 1.0);
        let mut state = [0.0; crate::model::STATE];
        for (k, spread) in [1.0, 1.0, 0.5, 1.0, 1.0, 0.3, 0.1, 0.1, 0.3, 0.3, 0.3, 0.2]
            .into_iter()
            .enumerate()
        {
            state[k] = around(spread);
        }
        state[2] -= 5.0;
        let action = [around(0.3), around(0.3), around(0.2), 0.5 + around(0.05)];
        buffer
            .push(Transition {
                time_s: i as f64 * 0.05,
                state,
                action,
                dt_s: 0.05,
                source: Source::Chirp,
                segment: 0,
                measured: crate::telemetry::Measured::ALL,
                saturated: false,
            })
            .expect("the draws are finite");
    }
    buffer
}
