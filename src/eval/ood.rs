//! The out-of-distribution test sequence: a hover-to-forward-flight transition, flown by
//! the autopilot's velocity controller (a velocity step from hover to cruise), which no
//! chirp collection contains.
//!
//! On the built-in SITL it is flown here, in the pure simulator, sampled as the SITL's
//! telemetry reports it (the estimate, and the rate setpoint and thrust the autopilot
//! applied as the action). For a real vehicle, record the same manoeuvre (a tlog or a
//! PX4 log) and pass it with `eval --ood FILE`.

use std::path::Path;

use nalgebra::Vector3;

use crate::dynamics::{EulerState, RigidBodyState, YawUnwrapper};
use crate::replay::{Sequence, Source, Transition};
use crate::sim::control::{Setpoint, TrajectorySetpoint};
use crate::sim::{Sim, SimConfig, SimError, Start};

/// The manoeuvre: hover at 5 m, then a step to 5 m/s north.
const ALTITUDE_M: f64 = 5.0;
const CRUISE_M_S: f64 = 5.0;
const HOVER_S: f64 = 4.0;
const PERIOD_S: f64 = 0.05;

/// `history` hover steps before the step, then `steps` steps of the transition (plus the
/// final state), on a 20 Hz grid, from the built-in SITL flown with `seed`.
///
/// # Errors
/// [`SimError`] if the simulation diverges.
pub fn hover_to_forward(history: usize, steps: usize, seed: u64) -> Result<Sequence, SimError> {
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
    let record_from_s = step_at_s - history as f64 * PERIOD_S;
    let samples = history + steps + 1;
    let mut unwrap = YawUnwrapper::default();
    let mut sequence: Sequence = Vec::with_capacity(samples);
    let mut stepped = false;
    let mut next_sample_s = record_from_s;
    while sequence.len() < samples {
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
            sequence.push(Transition {
                time_s: now,
                state: EulerState::from_rigid_body(&x, &mut unwrap).to_array(),
                action: [rates.x, rates.y, rates.z, thrust],
                dt_s: PERIOD_S,
                source: Source::Autopilot,
                segment: 0,
            });
            next_sample_s += PERIOD_S;
        }
        sim.step()?;
    }
    Ok(sequence)
}

/// The test sequence from a recorded flight (`.tlog`, `.ulg`, or this daemon's replay
/// file): the first stretch long enough, from its start.
///
/// # Errors
/// A message naming the file and what is missing.
pub fn from_log(path: &Path, history: usize, steps: usize) -> anyhow::Result<Sequence> {
    use anyhow::Context;
    let transitions = crate::replay::read_recorded(path).context("the test flight")?;
    let length = history + steps + 1;
    let buffer = crate::replay::ReplayBuffer::holding(transitions);
    buffer.first_window(length).with_context(|| {
        format!(
            "{} holds no contiguous stretch of {length} steps ({:.1} s) for the test rollout",
            path.display(),
            length as f64 * PERIOD_S
        )
    })
}

/// Peak forward speed of a test sequence [m/s] (the report says what was flown).
pub fn peak_speed_m_s(sequence: &Sequence) -> f64 {
    sequence
        .iter()
        .map(|t| Vector3::new(t.state[3], t.state[4], t.state[5]).norm())
        .fold(0.0, f64::max)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_transition_starts_in_hover_and_ends_fast() {
        let s = hover_to_forward(10, 50, 0).unwrap();
        assert_eq!(s.len(), 61);
        let speed = |t: &Transition| Vector3::new(t.state[3], t.state[4], t.state[5]).norm();
        assert!(speed(&s[0]) < 0.3, "hovering first: {}", speed(&s[0]));
        assert!(speed(&s[60]) > 3.0, "fast at the end: {}", speed(&s[60]));
        for pair in s.windows(2) {
            assert!((pair[1].time_s - pair[0].time_s - PERIOD_S).abs() < 2e-3);
        }
        // The vehicle pitches forward (nose down, negative pitch) to accelerate.
        assert!(s.iter().any(|t| t.state[7] < -0.2));
    }
}
