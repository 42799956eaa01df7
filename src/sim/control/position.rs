//! Position P and velocity PID with hover-thrust feed-forward, as PX4's `PositionControl`.

use nalgebra::{Rotation3, UnitQuaternion, Vector3};

use super::TrajectorySetpoint;
use crate::dynamics::STANDARD_GRAVITY_M_S2;
use crate::sim::sensors::Estimate;

/// Gains and limits of the position and velocity loops, with PX4's defaults.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PositionGains {
    /// Velocity demand per metre of position error, N/E/D [1/s]. Default (0.95, 0.95, 1.0)
    /// (`MPC_XY_P`, `MPC_Z_P`).
    pub position_p: Vector3<f64>,
    /// Acceleration per unit velocity error [1/s]. Default (1.8, 1.8, 4.0)
    /// (`MPC_XY_VEL_P_ACC`, `MPC_Z_VEL_P_ACC`).
    pub velocity_p: Vector3<f64>,
    /// [1/s^2]. Default (0.4, 0.4, 2.0) (`MPC_*_VEL_I_ACC`).
    pub velocity_i: Vector3<f64>,
    /// [-]. Default (0.2, 0.2, 0.0) (`MPC_*_VEL_D_ACC`).
    pub velocity_d: Vector3<f64>,
    /// Horizontal speed limit [m/s]. Default 12 (`MPC_XY_VEL_MAX`).
    pub max_speed_xy_m_s: f64,
    /// Climb-rate limit [m/s]. Default 3 (`MPC_Z_VEL_MAX_UP`).
    pub max_speed_up_m_s: f64,
    /// Descent-rate limit [m/s]. Default 1.5 (`MPC_Z_VEL_MAX_DN`).
    pub max_speed_down_m_s: f64,
    /// Largest tilt of the thrust axis \[rad]. Default 45 deg (`MPC_TILTMAX_AIR`).
    pub max_tilt_rad: f64,
    /// Collective thrust range (fractions of full thrust). Default 0.12..1 (`MPC_THR_MIN`,
    /// `MPC_THR_MAX`).
    pub thrust_min: f64,
    pub thrust_max: f64,
}

impl Default for PositionGains {
    fn default() -> Self {
        Self {
            position_p: Vector3::new(0.95, 0.95, 1.0),
            velocity_p: Vector3::new(1.8, 1.8, 4.0),
            velocity_i: Vector3::new(0.4, 0.4, 2.0),
            velocity_d: Vector3::new(0.2, 0.2, 0.0),
            max_speed_xy_m_s: 12.0,
            max_speed_up_m_s: 3.0,
            max_speed_down_m_s: 1.5,
            max_tilt_rad: 45f64.to_radians(),
            thrust_min: 0.12,
            thrust_max: 1.0,
        }
    }
}

/// What the position loop hands to the attitude loop.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AttitudeTarget {
    pub attitude: UnitQuaternion<f64>,
    /// Collective thrust, fraction of full thrust.
    pub thrust: f64,
}

/// State of the velocity loop: integrator and the velocity derivative estimate.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PositionController {
    gains: PositionGains,
    integral_m_s2: Vector3<f64>,
    last_velocity: Option<Vector3<f64>>,
    accel_estimate_m_s2: Vector3<f64>,
}

/// Cut-off of the filter on the differentiated velocity \[Hz].
const VELOCITY_DERIVATIVE_CUTOFF_HZ: f64 = 5.0;

impl PositionController {
    pub fn new(gains: PositionGains) -> Self {
        Self {
            gains,
            integral_m_s2: Vector3::zeros(),
            last_velocity: None,
            accel_estimate_m_s2: Vector3::zeros(),
        }
    }

    /// One update of position and velocity control towards `sp`. `hover_thrust` is the
    /// collective that balances the weight (PX4's `MPC_THR_HOVER`). While `landed` the
    /// integrators are held at zero, as PX4 does.
    pub fn update(
        &mut self,
        estimate: &Estimate,
        sp: &TrajectorySetpoint,
        hover_thrust: f64,
        dt_s: f64,
        landed: bool,
    ) -> AttitudeTarget {
        let g = self.gains;
        let velocity = estimate.velocity_ned_m_s;
        let mut velocity_sp = Vector3::from_fn(|axis, _| {
            match (sp.position_ned_m[axis], sp.velocity_ned_m_s[axis]) {
                (Some(p), ff) => {
                    g.position_p[axis] * (p - estimate.position_ned_m[axis]) + ff.unwrap_or(0.0)
                }
                (None, Some(v)) => v,
                (None, None) => unreachable!("a validated trajectory setpoint controls every axis"),
            }
        });
        let horizontal = velocity_sp.xy().norm();
        if horizontal > g.max_speed_xy_m_s {
            let scale = g.max_speed_xy_m_s / horizontal;
            velocity_sp.x *= scale;
            velocity_sp.y *= scale;
        }
        velocity_sp.z = velocity_sp
            .z
            .clamp(-g.max_speed_up_m_s, g.max_speed_down_m_s);

        let raw_accel = self
            .last_velocity
            .map_or_else(Vector3::zeros, |last| (velocity - last) / dt_s);
        self.last_velocity = Some(velocity);
        let rc = 1.0 / (std::f64::consts::TAU * VELOCITY_DERIVATIVE_CUTOFF_HZ);
        self.accel_estimate_m_s2 += (raw_accel - self.accel_estimate_m_s2) * (dt_s / (dt_s + rc));

        let error = velocity_sp - velocity;
        let accel_sp = g.velocity_p.component_mul(&error) + self.integral_m_s2
            - g.velocity_d.component_mul(&self.accel_estimate_m_s2)
            + Vector3::from(sp.acceleration_ned_m_s2);

        // Thrust direction from the horizontal demand against gravity, tilt-limited; its
        // length from the vertical demand, scaled by the hover thrust.
        let mut direction =
            Vector3::new(accel_sp.x, accel_sp.y, -STANDARD_GRAVITY_M_S2).normalize();
        let tilt = (-direction.z).clamp(-1.0, 1.0).acos();
        let tilt_limited = tilt > g.max_tilt_rad;
        if tilt_limited {
            let horizontal = direction.xy().normalize() * g.max_tilt_rad.sin();
            direction = Vector3::new(horizontal.x, horizontal.y, -g.max_tilt_rad.cos());
        }
        let vertical = (accel_sp.z - STANDARD_GRAVITY_M_S2) * hover_thrust / STANDARD_GRAVITY_M_S2;
        let wanted = vertical / direction.z;
        let thrust = wanted.clamp(g.thrust_min, g.thrust_max);

        if landed {
            self.integral_m_s2 = Vector3::zeros();
        } else {
            let step = g.velocity_i.component_mul(&error) * dt_s;
            if !tilt_limited {
                self.integral_m_s2.x += step.x;
                self.integral_m_s2.y += step.y;
            }
            // Positive D error asks for less thrust: hold the integrator at either limit.
            let thrust_high = wanted >= g.thrust_max && error.z < 0.0;
            let thrust_low = wanted <= g.thrust_min && error.z > 0.0;
            if !(thrust_high || thrust_low) {
                self.integral_m_s2.z += step.z;
            }
            self.integral_m_s2 = self
                .integral_m_s2
                .map(|v| v.clamp(-STANDARD_GRAVITY_M_S2, STANDARD_GRAVITY_M_S2));
        }

        AttitudeTarget {
            attitude: attitude_from_thrust_axis(&direction, sp.yaw_rad),
            thrust,
        }
    }
}

/// The attitude whose thrust (-z body) points along `thrust_direction` (NED, unit) with
/// heading `yaw_rad`.
fn attitude_from_thrust_axis(thrust_direction: &Vector3<f64>, yaw_rad: f64) -> UnitQuaternion<f64> {
    let body_z = -thrust_direction;
    let heading_y = Vector3::new(-yaw_rad.sin(), yaw_rad.cos(), 0.0);
    let body_x = heading_y.cross(&body_z).normalize();
    let body_y = body_z.cross(&body_x);
    UnitQuaternion::from_rotation_matrix(&Rotation3::from_basis_unchecked(&[
        body_x, body_y, body_z,
    ]))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn level_thrust_axis_gives_pure_heading() {
        let q = attitude_from_thrust_axis(&Vector3::new(0.0, 0.0, -1.0), 0.7);
        let (roll, pitch, yaw) = q.euler_angles();
        assert!(roll.abs() < 1e-12 && pitch.abs() < 1e-12 && (yaw - 0.7).abs() < 1e-12);
    }

    #[test]
    fn forward_acceleration_pitches_nose_down() {
        let forward = Vector3::new(0.3, 0.0, -1.0).normalize();
        let (_, pitch, _) = attitude_from_thrust_axis(&forward, 0.0).euler_angles();
        assert!(pitch < -0.2, "{pitch}");
    }

    #[test]
    fn at_the_setpoint_the_vehicle_asks_for_hover_thrust_level() {
        let mut controller = PositionController::new(PositionGains::default());
        let estimate = Estimate {
            position_ned_m: Vector3::new(0.0, 0.0, -5.0),
            velocity_ned_m_s: Vector3::zeros(),
            attitude: UnitQuaternion::identity(),
            rates_body_rad_s: Vector3::zeros(),
        };
        let target = controller.update(
            &estimate,
            &TrajectorySetpoint::hold([0.0, 0.0, -5.0], 0.0),
            0.5,
            0.02,
            false,
        );
        assert!((target.thrust - 0.5).abs() < 1e-12);
        assert!(target.attitude.angle() < 1e-12);
    }

    #[test]
    fn tilt_is_limited_for_a_large_horizontal_demand() {
        let mut controller = PositionController::new(PositionGains::default());
        let estimate = Estimate {
            position_ned_m: Vector3::zeros(),
            velocity_ned_m_s: Vector3::zeros(),
            attitude: UnitQuaternion::identity(),
            rates_body_rad_s: Vector3::zeros(),
        };
        let target = controller.update(
            &estimate,
            &TrajectorySetpoint::hold([1000.0, 0.0, 0.0], 0.0),
            0.5,
            0.02,
            false,
        );
        let tilt = (target.attitude * Vector3::z()).z.acos();
        assert!(tilt <= 45f64.to_radians() + 1e-9, "{}", tilt.to_degrees());
    }
}
