//! Body-rate PID with feed-forward and anti-windup, structured as PX4's `RateControl`.
//!
//! PX4 outputs a normalised torque and tunes its gains per airframe. This controller outputs
//! an angular-acceleration demand [rad/s^2] that the autopilot multiplies by the inertia, so
//! one set of gains fits any airframe and the loop's designed response follows from the gains
//! and the motor time constant alone (see [`RateGains::designed_rise_time_s`]).

use nalgebra::Vector3;

/// Gains of the rate loop, per body axis (roll, pitch, yaw).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RateGains {
    /// Angular-acceleration demand per unit rate error [1/s]. Default (20, 20, 5): with a
    /// 20 ms motor the roll/pitch loop is a damped second-order system (zeta ~ 0.7).
    pub p: Vector3<f64>,
    /// Integral gain [1/s^2]. Default (26, 26, 6), PX4's I/P ratio of 1.3.
    pub i: Vector3<f64>,
    /// Derivative gain on the measured angular acceleration [-]. Default (0.05, 0.05, 0).
    pub d: Vector3<f64>,
    /// Feed-forward of the rate setpoint [1/s]. Default 0, as PX4's `MC_*RATE_FF`.
    pub ff: Vector3<f64>,
    /// Bound on the integrator's contribution [rad/s^2]. Default (10, 10, 5).
    pub integrator_limit_rad_s2: Vector3<f64>,
    /// Cut-off of the first-order filter on the differentiated gyro \[Hz]. Default 30, as
    /// PX4's `IMU_DGYRO_CUTOFF`.
    pub derivative_cutoff_hz: f64,
}

impl Default for RateGains {
    fn default() -> Self {
        Self {
            p: Vector3::new(20.0, 20.0, 5.0),
            i: Vector3::new(26.0, 26.0, 6.0),
            d: Vector3::new(0.05, 0.05, 0.0),
            ff: Vector3::zeros(),
            integrator_limit_rad_s2: Vector3::new(10.0, 10.0, 5.0),
            derivative_cutoff_hz: 30.0,
        }
    }
}

/// Per-axis flags from the mixer: the demand on this axis was cut in this direction.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct AxisSaturation {
    pub positive: [bool; 3],
    pub negative: [bool; 3],
}

/// The rate loop's state: integrator and derivative filter.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RateController {
    gains: RateGains,
    integral_rad_s2: Vector3<f64>,
    last_rate_rad_s: Option<Vector3<f64>>,
    filtered_accel_rad_s2: Vector3<f64>,
}

/// PX4 shrinks the integration rate for large errors so a big manoeuvre does not wind up
/// the integrator: factor `1 - (e / 400 deg/s)^2`, floored at zero.
const INTEGRATOR_ERROR_SCALE_RAD_S: f64 = 400.0 * std::f64::consts::PI / 180.0;

impl RateController {
    pub fn new(gains: RateGains) -> Self {
        Self {
            gains,
            integral_rad_s2: Vector3::zeros(),
            last_rate_rad_s: None,
            filtered_accel_rad_s2: Vector3::zeros(),
        }
    }

    /// Clears the integrator, as PX4 does while landed.
    pub fn reset_integral(&mut self) {
        self.integral_rad_s2 = Vector3::zeros();
    }

    /// One update: measured `rate`, setpoint `rate_sp` [rad/s], period `dt_s`, and the
    /// mixer's saturation from the last allocation. Returns the angular-acceleration
    /// demand [rad/s^2].
    pub fn update(
        &mut self,
        rate: &Vector3<f64>,
        rate_sp: &Vector3<f64>,
        dt_s: f64,
        saturation: &AxisSaturation,
    ) -> Vector3<f64> {
        let g = &self.gains;
        let error = rate_sp - rate;

        let raw_accel = self
            .last_rate_rad_s
            .map_or_else(Vector3::zeros, |last| (rate - last) / dt_s);
        self.last_rate_rad_s = Some(*rate);
        let rc = 1.0 / (std::f64::consts::TAU * g.derivative_cutoff_hz);
        let blend = dt_s / (dt_s + rc);
        self.filtered_accel_rad_s2 += (raw_accel - self.filtered_accel_rad_s2) * blend;

        let demand = g.p.component_mul(&error) + self.integral_rad_s2
            - g.d.component_mul(&self.filtered_accel_rad_s2)
            + g.ff.component_mul(rate_sp);

        for axis in 0..3 {
            let e = error[axis];
            // Anti-windup: never integrate further into a saturated direction.
            if (saturation.positive[axis] && e > 0.0) || (saturation.negative[axis] && e < 0.0) {
                continue;
            }
            let factor = (1.0 - (e / INTEGRATOR_ERROR_SCALE_RAD_S).powi(2)).max(0.0);
            let limit = g.integrator_limit_rad_s2[axis];
            self.integral_rad_s2[axis] =
                (self.integral_rad_s2[axis] + e * g.i[axis] * factor * dt_s).clamp(-limit, limit);
        }
        demand
    }
}

impl RateGains {
    /// Time for the body rate on `axis` to reach 90 % of a step in its setpoint, on the
    /// loop's design model: a rigid axis whose angular acceleration follows the demand
    /// through a first-order motor lag of `motor_time_constant_s`, with this controller
    /// running every `period_s` and the plant integrated every `plant_dt_s`. The
    /// simulated vehicle must meet it; a real one meets it only if its inertia and motor
    /// constant are what the autopilot believes.
    pub fn designed_rise_time_s(
        &self,
        axis: usize,
        motor_time_constant_s: f64,
        period_s: f64,
        plant_dt_s: f64,
    ) -> f64 {
        let mut controller = RateController::new(*self);
        let setpoint = Vector3::from_fn(|i, _| if i == axis { 1.0 } else { 0.0 });
        let (mut rate, mut accel, mut demand) =
            (Vector3::zeros(), Vector3::zeros(), Vector3::zeros());
        let plant_steps_per_update = (period_s / plant_dt_s).round().max(1.0) as usize;
        let alpha = 1.0 - (-plant_dt_s / motor_time_constant_s).exp();
        let mut t = 0.0;
        for step in 0..(10.0 / plant_dt_s) as usize {
            if step % plant_steps_per_update == 0 {
                demand = controller.update(&rate, &setpoint, period_s, &AxisSaturation::default());
            }
            accel += (demand - accel) * alpha;
            rate += accel * plant_dt_s;
            t += plant_dt_s;
            if rate[axis] >= 0.9 {
                return t;
            }
        }
        f64::INFINITY
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn default_roll_loop_is_designed_to_rise_in_about_a_tenth_of_a_second() {
        let t90 = RateGains::default().designed_rise_time_s(0, 0.02, 0.002, 0.001);
        assert!((0.05..0.15).contains(&t90), "{t90}");
    }

    #[test]
    fn integrator_removes_a_steady_disturbance() {
        // A constant disturbing acceleration of -2 rad/s^2 on a rigid axis.
        let mut controller = RateController::new(RateGains::default());
        let mut rate = Vector3::zeros();
        let dt = 0.002;
        for _ in 0..5000 {
            let demand =
                controller.update(&rate, &Vector3::zeros(), dt, &AxisSaturation::default());
            rate += (demand + Vector3::new(-2.0, 0.0, 0.0)) * dt;
        }
        assert!(rate.x.abs() < 1e-3, "{}", rate.x);
    }

    #[test]
    fn integrator_does_not_wind_up_against_saturation() {
        let mut controller = RateController::new(RateGains::default());
        let saturated = AxisSaturation {
            positive: [true; 3],
            negative: [false; 3],
        };
        for _ in 0..1000 {
            controller.update(
                &Vector3::zeros(),
                &Vector3::new(1.0, 1.0, 1.0),
                0.002,
                &saturated,
            );
        }
        assert_eq!(controller.integral_rad_s2, Vector3::zeros());
    }
}
