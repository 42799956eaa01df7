//! The simulated autopilot's flight controllers, cascaded as PX4 cascades them:
//! position P -> velocity PID -> thrust vector and attitude -> attitude P -> rate PID ->
//! control allocation. These are what "the autopilot's PID" means when the daemon hands the
//! vehicle back, and what holds it between chirps.
//!
//! Pure: the cascade takes the estimate and returns motor commands. It never sees the true
//! state, only what the sensors told it.

mod allocation;
mod attitude;
mod position;
mod rate;

pub use allocation::{Allocation, allocate};
pub use attitude::{AttitudeGains, rate_setpoint};
pub use position::{AttitudeTarget, PositionController, PositionGains};
pub use rate::{AxisSaturation, RateController, RateGains};

use nalgebra::{UnitQuaternion, Vector3};

use super::airframe::Vehicle;
use super::sensors::Estimate;

/// A trajectory setpoint as PX4's `trajectory_setpoint`: per NED axis a position (with
/// optional velocity feed-forward) or a velocity alone, plus acceleration feed-forward and
/// heading.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TrajectorySetpoint {
    pub position_ned_m: [Option<f64>; 3],
    pub velocity_ned_m_s: [Option<f64>; 3],
    pub acceleration_ned_m_s2: [f64; 3],
    pub yaw_rad: f64,
}

impl TrajectorySetpoint {
    /// Hold a position with a heading.
    pub fn hold(position_ned_m: [f64; 3], yaw_rad: f64) -> Self {
        Self {
            position_ned_m: position_ned_m.map(Some),
            velocity_ned_m_s: [None; 3],
            acceleration_ned_m_s2: [0.0; 3],
            yaw_rad,
        }
    }
}

/// What the autopilot is asked to fly.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Setpoint {
    /// Body rates [rad/s] and collective thrust (0..1): offboard rate control, what the
    /// chirp excitation and the learned policy send.
    Rates {
        rates_rad_s: Vector3<f64>,
        thrust: f64,
    },
    /// Attitude and collective thrust (0..1).
    Attitude {
        attitude: UnitQuaternion<f64>,
        thrust: f64,
    },
    /// Position / velocity control.
    Trajectory(TrajectorySetpoint),
}

/// Why a setpoint was refused. A refused setpoint leaves the previous one in force.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum SetpointError {
    #[error(
        "setpoint field {0} is not a finite number (NaN or infinite); the previous setpoint stays in force"
    )]
    NonFinite(&'static str),
    #[error("collective thrust must be within 0..=1, got {0}")]
    Thrust(f64),
    #[error("trajectory setpoint axis {0} has neither a position nor a velocity")]
    AxisUncontrolled(usize),
}

impl Setpoint {
    /// # Errors
    /// [`SetpointError`] for any non-finite number, a thrust outside 0..=1, or a trajectory
    /// axis with nothing to follow.
    pub fn validate(&self) -> Result<(), SetpointError> {
        let finite = |name, values: &[f64]| {
            if values.iter().all(|v| v.is_finite()) {
                Ok(())
            } else {
                Err(SetpointError::NonFinite(name))
            }
        };
        let thrust_ok = |t: f64| {
            if (0.0..=1.0).contains(&t) {
                Ok(())
            } else {
                Err(SetpointError::Thrust(t))
            }
        };
        match self {
            Self::Rates {
                rates_rad_s,
                thrust,
            } => {
                finite("rates_rad_s", rates_rad_s.as_slice())?;
                finite("thrust", &[*thrust])?;
                thrust_ok(*thrust)
            }
            Self::Attitude { attitude, thrust } => {
                finite("attitude", attitude.coords.as_slice())?;
                finite("thrust", &[*thrust])?;
                thrust_ok(*thrust)
            }
            Self::Trajectory(sp) => {
                for axis in 0..3 {
                    let (p, v) = (sp.position_ned_m[axis], sp.velocity_ned_m_s[axis]);
                    if p.is_none() && v.is_none() {
                        return Err(SetpointError::AxisUncontrolled(axis));
                    }
                    finite("position_ned_m", &[p.unwrap_or(0.0)])?;
                    finite("velocity_ned_m_s", &[v.unwrap_or(0.0)])?;
                }
                finite("acceleration_ned_m_s2", &sp.acceleration_ned_m_s2)?;
                finite("yaw_rad", &[sp.yaw_rad])
            }
        }
    }
}

/// How often each loop runs \[Hz]. Each must divide the physics rate.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct LoopRates {
    /// Rate loop and allocation. Default 500.
    pub rate_hz: u32,
    /// Attitude loop. Default 250.
    pub attitude_hz: u32,
    /// Position and velocity loops (the estimator's output rate). Default 50.
    pub position_hz: u32,
}

impl Default for LoopRates {
    fn default() -> Self {
        Self {
            rate_hz: 500,
            attitude_hz: 250,
            position_hz: 50,
        }
    }
}

/// Every gain of the cascade.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct ControllerParams {
    pub rate: RateGains,
    pub attitude: AttitudeGains,
    pub position: PositionGains,
    pub loop_rates: LoopRates,
}

/// Which loops run on a physics tick.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct Due {
    pub rate: bool,
    pub attitude: bool,
    pub position: bool,
}

/// The cascade with its state and its latest outputs.
#[derive(Debug, Clone)]
pub struct Autopilot {
    params: ControllerParams,
    /// Physics ticks between runs of the rate, attitude and position loops.
    divisors: [u64; 3],
    physics_dt_s: f64,
    rate: RateController,
    position: PositionController,
    setpoint: Setpoint,
    attitude_target: AttitudeTarget,
    rate_sp_rad_s: Vector3<f64>,
    allocation: Allocation,
}

impl Autopilot {
    /// A cascade for loops stepped from a physics clock of `physics_hz`, whose rates the
    /// caller has validated to divide it.
    pub fn new(params: ControllerParams, physics_hz: u32, setpoint: Setpoint) -> Self {
        let r = params.loop_rates;
        let divisor = |hz: u32| u64::from(physics_hz / hz);
        Self {
            params,
            divisors: [
                divisor(r.rate_hz),
                divisor(r.attitude_hz),
                divisor(r.position_hz),
            ],
            physics_dt_s: 1.0 / f64::from(physics_hz),
            rate: RateController::new(params.rate),
            position: PositionController::new(params.position),
            setpoint,
            attitude_target: AttitudeTarget {
                attitude: UnitQuaternion::identity(),
                thrust: 0.0,
            },
            rate_sp_rad_s: Vector3::zeros(),
            allocation: Allocation::default(),
        }
    }

    pub fn params(&self) -> &ControllerParams {
        &self.params
    }

    /// Replaces the setpoint; a refused one leaves the old one in force.
    ///
    /// # Errors
    /// [`SetpointError`] from [`Setpoint::validate`].
    pub fn set_setpoint(&mut self, setpoint: Setpoint) -> Result<(), SetpointError> {
        setpoint.validate()?;
        self.setpoint = setpoint;
        Ok(())
    }

    pub fn setpoint(&self) -> &Setpoint {
        &self.setpoint
    }

    /// The loops that run on physics tick `tick`.
    pub fn due(&self, tick: u64) -> Due {
        let [rate, attitude, position] = self.divisors.map(|d| tick.is_multiple_of(d));
        Due {
            rate,
            attitude,
            position,
        }
    }

    /// Runs the loops in `due`, outermost first, and returns the motor commands (held
    /// between rate-loop runs).
    pub fn run(
        &mut self,
        due: Due,
        vehicle: &Vehicle,
        estimate: &Estimate,
        landed: bool,
    ) -> [f64; 4] {
        let dt = |divisor: u64| divisor as f64 * self.physics_dt_s;
        if let (Setpoint::Trajectory(sp), true) = (&self.setpoint, due.position) {
            self.attitude_target = self.position.update(
                estimate,
                sp,
                vehicle.hover_thrust(),
                dt(self.divisors[2]),
                landed,
            );
        }
        if due.attitude {
            let target = match self.setpoint {
                Setpoint::Rates { .. } => None,
                Setpoint::Attitude { attitude, thrust } => {
                    Some(AttitudeTarget { attitude, thrust })
                }
                Setpoint::Trajectory(_) => Some(self.attitude_target),
            };
            if let Some(target) = target {
                self.attitude_target = target;
                self.rate_sp_rad_s = rate_setpoint(
                    &self.params.attitude,
                    &estimate.attitude,
                    &target.attitude,
                    0.0,
                );
            }
        }
        if due.rate {
            let thrust = match self.setpoint {
                Setpoint::Rates {
                    rates_rad_s,
                    thrust,
                } => {
                    self.rate_sp_rad_s = rates_rad_s;
                    thrust
                }
                _ => self.attitude_target.thrust,
            };
            if landed {
                self.rate.reset_integral();
            }
            let accel = self.rate.update(
                &estimate.rates_body_rad_s,
                &self.rate_sp_rad_s,
                dt(self.divisors[0]),
                &self.allocation.saturation,
            );
            let moment = vehicle.body.inertia_kg_m2() * accel;
            self.allocation = allocate(vehicle, &moment, thrust);
        }
        self.allocation.motors
    }

    /// The attitude the attitude loop is steering to (the last one it was given).
    pub fn attitude_target(&self) -> UnitQuaternion<f64> {
        self.attitude_target.attitude
    }

    /// The body rates [rad/s] and collective thrust the rate loop is flying now: what a
    /// PX4 autopilot reports in ATTITUDE_TARGET.
    pub fn rate_target(&self) -> (Vector3<f64>, f64) {
        let thrust = match self.setpoint {
            Setpoint::Rates { thrust, .. } => thrust,
            _ => self.attitude_target.thrust,
        };
        (self.rate_sp_rad_s, thrust)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn refuses_a_nan_rate_setpoint() {
        let sp = Setpoint::Rates {
            rates_rad_s: Vector3::new(0.0, f64::NAN, 0.0),
            thrust: 0.5,
        };
        assert_eq!(sp.validate(), Err(SetpointError::NonFinite("rates_rad_s")));
    }

    #[test]
    fn refuses_thrust_out_of_range() {
        let sp = Setpoint::Rates {
            rates_rad_s: Vector3::zeros(),
            thrust: 1.5,
        };
        assert_eq!(sp.validate(), Err(SetpointError::Thrust(1.5)));
    }

    #[test]
    fn refuses_a_trajectory_axis_with_nothing_to_follow() {
        let mut sp = TrajectorySetpoint::hold([0.0, 0.0, -5.0], 0.0);
        sp.position_ned_m[1] = None;
        assert_eq!(
            Setpoint::Trajectory(sp).validate(),
            Err(SetpointError::AxisUncontrolled(1))
        );
        sp.velocity_ned_m_s[1] = Some(f64::INFINITY);
        assert!(matches!(
            Setpoint::Trajectory(sp).validate(),
            Err(SetpointError::NonFinite(_))
        ));
    }
}
