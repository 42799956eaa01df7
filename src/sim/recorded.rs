//! The SITL flown as a test or a benchmark needs a flight: in-process, lockstep, recorded
//! on the daemon's grid as the daemon records it (the estimator's state, and the rate
//! setpoints and thrust the rate loop flew over each period, as ATTITUDE_TARGET reports).

use crate::dynamics::{EulerState, YawUnwrapper};
use crate::replay::{Source, Transition};
use crate::sim::control::{Setpoint, TrajectorySetpoint};
use crate::sim::{Sim, SimConfig, SimError, Start};
use crate::telemetry::Measured;

/// The grid the daemon records on \[s].
pub const PERIOD_S: f64 = 0.05;

/// A flight recorded on the grid.
#[derive(Debug, Clone, Default)]
pub struct Flown {
    pub transitions: Vec<Transition>,
    /// The motor outputs at the end of each transition's period (0..1, as
    /// SERVO_OUTPUT_RAW reports them).
    pub motors: Vec<[f64; 4]>,
}

/// `seconds` of the vehicle of `config` holding a square of 2 m sides at 5 m (a corner
/// every 3 s), from a hover: the vehicle as it ended, and the flight.
///
/// # Errors
/// [`SimError`] where the configuration is refused or the flight diverges.
pub fn square(config: SimConfig, seconds: f64) -> Result<(Sim, Vec<Transition>), SimError> {
    square_flown(config, seconds).map(|(sim, flown)| (sim, flown.transitions))
}

/// [`square`], with the motor outputs.
///
/// # Errors
/// As [`square`].
pub fn square_flown(config: SimConfig, seconds: f64) -> Result<(Sim, Flown), SimError> {
    let mut sim = Sim::new(SimConfig {
        start: Start::Hovering { altitude_m: 5.0 },
        ..config
    })?;
    let steps = (PERIOD_S / sim.dt_s()).round() as usize;
    let mut unwrap = YawUnwrapper::default();
    let corners = [[0.0, 0.0], [2.0, 0.0], [2.0, 2.0], [0.0, 2.0]];
    let mut out = Flown::default();
    for k in 0..(seconds / PERIOD_S) as usize {
        let t = k as f64 * PERIOD_S;
        let [n, e] = corners[(t / 3.0) as usize % 4];
        let hold = TrajectorySetpoint::hold([n, e, -5.0], 0.0);
        sim.set_setpoint(Setpoint::Trajectory(hold))
            .expect("a hold at a finite place is a valid setpoint");
        let state = EulerState::from_rigid_body(&sim.estimate().rigid_body(), &mut unwrap);
        let mut action = [0.0; 4];
        for _ in 0..steps {
            sim.step()?;
            let (rates, thrust) = sim.autopilot().rate_target();
            for (a, v) in action.iter_mut().zip([rates.x, rates.y, rates.z, thrust]) {
                *a += v / steps as f64;
            }
        }
        out.motors.push(sim.motor_commands());
        out.transitions.push(Transition {
            time_s: t,
            state: state.to_array(),
            action,
            dt_s: PERIOD_S,
            source: Source::Autopilot,
            segment: 0,
            measured: Measured::ALL,
            saturated: false,
        });
    }
    Ok((sim, out))
}
