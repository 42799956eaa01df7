//! The out-of-distribution test manoeuvre on the simulated vehicle: a hover-to-forward
//! transition flown by the autopilot's velocity controller (a velocity step from hover to
//! cruise), sampled as the SITL's telemetry reports it: the estimate, and the rate setpoint
//! and thrust the autopilot applied as the action. No chirp collection contains it.

use super::control::{Setpoint, TrajectorySetpoint};
use super::{Sim, SimConfig, SimError, Start};
use crate::dynamics::{EulerState, RigidBodyState, YawUnwrapper};

/// The manoeuvre: hover at 5 m, then a step to 5 m/s north.
const ALTITUDE_M: f64 = 5.0;
const CRUISE_M_S: f64 = 5.0;
const HOVER_S: f64 = 4.0;

/// One sample of the flight, as the telemetry reports it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Flown {
    pub time_s: f64,
    pub state: EulerState,
    /// The applied body-rate setpoint [rad/s] and collective thrust (0..1).
    pub action: [f64; 4],
}

/// `history` hover samples before the step, then `steps` samples of the transition (plus
/// the final state), one every `period_s` (the model grid's), from the simulated vehicle
/// flown with `seed`.
///
/// # Errors
/// [`SimError`] if the simulation diverges.
pub fn hover_to_forward(
    history: usize,
    steps: usize,
    period_s: f64,
    seed: u64,
) -> Result<Vec<Flown>, SimError> {
    let mut sim = Sim::new(SimConfig {
        seed,
        start: Start::Hovering {
            altitude_m: ALTITUDE_M,
        },
        ..SimConfig::default()
    })?;
    let hold = TrajectorySetpoint::hold([0.0, 0.0, -ALTITUDE_M], 0.0);
    sim.set_setpoint(Setpoint::Trajectory(hold))
        .expect("a hold setpoint is valid");
    let step_at_s = HOVER_S;
    let record_from_s = step_at_s - history as f64 * period_s;
    let samples = history + steps + 1;
    let mut unwrap = YawUnwrapper::default();
    let mut flown = Vec::with_capacity(samples);
    let mut stepped = false;
    let mut next_sample_s = record_from_s;
    while flown.len() < samples {
        let now = sim.time_s();
        if !stepped && now >= step_at_s - 1e-9 {
            sim.set_setpoint(Setpoint::Trajectory(TrajectorySetpoint {
                position_ned_m: [None, None, Some(-ALTITUDE_M)],
                velocity_ned_m_s: [Some(CRUISE_M_S), Some(0.0), None],
                acceleration_ned_m_s2: [0.0; 3],
                yaw_rad: 0.0,
            }))
            .expect("a velocity setpoint is valid");
            stepped = true;
        }
        if now >= next_sample_s - 1e-9 {
            let estimate = sim.estimate();
            let x = RigidBodyState {
                position_ned_m: estimate.position_ned_m,
                velocity_body_m_s: estimate
                    .attitude
                    .inverse_transform_vector(&estimate.velocity_ned_m_s),
                attitude: *estimate.attitude.quaternion(),
                rates_body_rad_s: estimate.rates_body_rad_s,
            };
            let (rates, thrust) = sim.autopilot().rate_target();
            flown.push(Flown {
                time_s: now,
                state: EulerState::from_rigid_body(&x, &mut unwrap),
                action: [rates.x, rates.y, rates.z, thrust],
            });
            next_sample_s += period_s;
        }
        sim.step()?;
    }
    Ok(flown)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_transition_starts_in_hover_and_ends_fast() {
        let s = hover_to_forward(10, 50, 0.05, 0).unwrap();
        assert_eq!(s.len(), 61);
        let speed = |f: &Flown| f.state.velocity_body_m_s.norm();
        assert!(speed(&s[0]) < 0.3, "hovering first: {}", speed(&s[0]));
        assert!(speed(&s[60]) > 3.0, "fast at the end: {}", speed(&s[60]));
        for pair in s.windows(2) {
            assert!((pair[1].time_s - pair[0].time_s - 0.05).abs() < 2e-3);
        }
        // The vehicle pitches forward (nose down, negative pitch) to accelerate.
        assert!(s.iter().any(|f| f.state.euler_rad.y < -0.2));
    }
}
