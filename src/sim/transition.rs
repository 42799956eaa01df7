//! The out-of-distribution test manoeuvres on the simulated vehicle, flown by the
//! autopilot's velocity controller and sampled as the SITL's telemetry reports them (the
//! estimate, and the rate setpoint and thrust the autopilot applied as the action): the
//! paper's hover-to-forward transition (a velocity step from hover to cruise), and a
//! climbing turn at cruise that no excitation flies.

use super::control::{Setpoint, TrajectorySetpoint};
use super::{Sim, SimConfig, SimError, Start};
use crate::dynamics::{EulerState, YawUnwrapper};

/// Hover at 5 m, then a step to 5 m/s north.
const ALTITUDE_M: f64 = 5.0;
const CRUISE_M_S: f64 = 5.0;
const HOVER_S: f64 = 4.0;
/// The climbing turn: 4 m/s north until settled, then turning right at 0.5 rad/s while
/// climbing at 1 m/s.
const TURN_SPEED_M_S: f64 = 4.0;
const TURN_RATE_RAD_S: f64 = 0.5;
const CLIMB_M_S: f64 = 1.0;
const CRUISE_S: f64 = 8.0;

/// A test manoeuvre.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Manoeuvre {
    /// The paper's: hover at 5 m, then a velocity step to 5 m/s north.
    HoverToForward,
    /// Cruise at 4 m/s, then a right turn at 0.5 rad/s climbing at 1 m/s.
    ClimbingTurn,
}

impl Manoeuvre {
    pub fn describe(self) -> &'static str {
        match self {
            Self::HoverToForward => "built-in SITL: hover at 5 m, velocity step to 5 m/s north",
            Self::ClimbingTurn => {
                "built-in SITL: at 4 m/s, a right turn at 0.5 rad/s climbing at 1 m/s"
            }
        }
    }

    /// When the manoeuvre proper begins [s of simulation].
    fn begins_s(self) -> f64 {
        match self {
            Self::HoverToForward => HOVER_S,
            Self::ClimbingTurn => CRUISE_S,
        }
    }

    /// What the velocity controller is told `t` seconds into the simulation.
    fn setpoint(self, t: f64) -> TrajectorySetpoint {
        let into = t - self.begins_s();
        match self {
            Self::HoverToForward if into < 0.0 => {
                TrajectorySetpoint::hold([0.0, 0.0, -ALTITUDE_M], 0.0)
            }
            Self::HoverToForward => TrajectorySetpoint {
                position_ned_m: [None, None, Some(-ALTITUDE_M)],
                velocity_ned_m_s: [Some(CRUISE_M_S), Some(0.0), None],
                acceleration_ned_m_s2: [0.0; 3],
                yaw_rad: 0.0,
            },
            Self::ClimbingTurn if into < 0.0 => TrajectorySetpoint {
                position_ned_m: [None, None, Some(-ALTITUDE_M)],
                velocity_ned_m_s: [Some(TURN_SPEED_M_S), Some(0.0), None],
                acceleration_ned_m_s2: [0.0; 3],
                yaw_rad: 0.0,
            },
            Self::ClimbingTurn => {
                let heading = TURN_RATE_RAD_S * into;
                let (sin, cos) = heading.sin_cos();
                let centripetal = TURN_SPEED_M_S * TURN_RATE_RAD_S;
                TrajectorySetpoint {
                    position_ned_m: [None; 3],
                    velocity_ned_m_s: [
                        Some(TURN_SPEED_M_S * cos),
                        Some(TURN_SPEED_M_S * sin),
                        Some(-CLIMB_M_S),
                    ],
                    acceleration_ned_m_s2: [-centripetal * sin, centripetal * cos, 0.0],
                    yaw_rad: heading,
                }
            }
        }
    }
}

/// One sample of the flight, as the telemetry reports it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Flown {
    pub time_s: f64,
    pub state: EulerState,
    /// The body-rate setpoint [rad/s] and collective thrust (0..1) the autopilot applied
    /// from this sample to the next, their mean over the period (the last sample's: the
    /// ones in force at it).
    pub action: [f64; 4],
}

/// `history` samples before `manoeuvre` begins, then `steps` samples of it (plus the
/// final state), one every `period_s` (the model grid's), from the simulated vehicle
/// flown with `seed`.
///
/// # Errors
/// [`SimError`] if the simulation diverges.
pub fn fly(
    manoeuvre: Manoeuvre,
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
    let record_from_s = manoeuvre.begins_s() - history as f64 * period_s;
    let samples = history + steps + 1;
    let mut unwrap = YawUnwrapper::default();
    let mut flown: Vec<Flown> = Vec::with_capacity(samples);
    let mut next_sample_s = record_from_s;
    // The rate target and thrust summed over the physics steps since the last sample.
    let (mut applied, mut steps_since) = ([0.0; 4], 0u32);
    while flown.len() < samples {
        let now = sim.time_s();
        sim.set_setpoint(Setpoint::Trajectory(manoeuvre.setpoint(now)))
            .expect("the manoeuvre's setpoints are valid");
        if now >= next_sample_s - 1e-9 {
            // The sample before flew the mean of what the autopilot applied since, as
            // the telemetry grid records it (`telemetry::Sample::period_action`).
            if let Some(last) = flown.last_mut().filter(|_| steps_since > 0) {
                last.action = applied.map(|sum| sum / f64::from(steps_since));
            }
            (applied, steps_since) = ([0.0; 4], 0);
            let x = sim.estimate().rigid_body();
            let (rates, thrust) = sim.autopilot().rate_target();
            flown.push(Flown {
                time_s: now,
                state: EulerState::from_rigid_body(&x, &mut unwrap),
                action: [rates.x, rates.y, rates.z, thrust],
            });
            next_sample_s += period_s;
        }
        sim.step()?;
        let (rates, thrust) = sim.autopilot().rate_target();
        for (sum, value) in applied.iter_mut().zip([rates.x, rates.y, rates.z, thrust]) {
            *sum += value;
        }
        steps_since += 1;
    }
    Ok(flown)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_transition_starts_in_hover_and_ends_fast() {
        let s = fly(Manoeuvre::HoverToForward, 10, 50, 0.05, 0).unwrap();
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

    #[test]
    fn the_climbing_turn_starts_straight_at_cruise_then_turns_and_climbs() {
        let s = fly(Manoeuvre::ClimbingTurn, 10, 50, 0.05, 0).unwrap();
        assert_eq!(s.len(), 61);
        let speed = |f: &Flown| f.state.velocity_body_m_s.norm();
        assert!(
            (speed(&s[0]) - 4.0).abs() < 0.5,
            "at cruise: {}",
            speed(&s[0])
        );
        assert!(s[0].state.euler_rad.z.abs() < 0.05, "heading north first");
        let last = &s[60];
        assert!(
            last.state.euler_rad.z > 0.8,
            "turned right: {}",
            last.state.euler_rad.z
        );
        assert!(
            last.state.position_ned_m.z < s[10].state.position_ned_m.z - 1.0,
            "climbed"
        );
        assert!(
            s.iter().any(|f| f.state.euler_rad.x > 0.1),
            "banked into the turn"
        );
    }
}
