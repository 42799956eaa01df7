//! Quaternion attitude P control with tilt prioritised over yaw, as PX4's `AttitudeControl`.

use nalgebra::{UnitQuaternion, Vector3};

/// Gains and limits of the attitude loop.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AttitudeGains {
    /// Rate demand per unit attitude error, roll/pitch/yaw [1/s]. Default (6.5, 6.5, 2.8),
    /// PX4's `MC_ROLL_P`, `MC_PITCH_P`, `MC_YAW_P`.
    pub p: Vector3<f64>,
    /// Largest rate this loop asks for [rad/s]. Default (220, 220, 200) deg/s, PX4's
    /// `MC_*RATE_MAX`.
    pub max_rate_rad_s: Vector3<f64>,
}

impl Default for AttitudeGains {
    fn default() -> Self {
        Self {
            p: Vector3::new(6.5, 6.5, 2.8),
            max_rate_rad_s: Vector3::new(220.0, 220.0, 200.0).map(f64::to_radians),
        }
    }
}

/// Body-rate setpoint [rad/s] that turns `attitude` towards `attitude_sp`, plus a yaw-rate
/// feed-forward `yaw_rate_ff_rad_s` about the earth's vertical.
///
/// The thrust axis is corrected first (the shortest rotation that aligns it); the yaw
/// error is then admitted in proportion to `p.yaw / p.roll`, so a large heading change
/// never costs tilt authority, which is what keeps a multirotor in the air.
pub fn rate_setpoint(
    gains: &AttitudeGains,
    attitude: &UnitQuaternion<f64>,
    attitude_sp: &UnitQuaternion<f64>,
    yaw_rate_ff_rad_s: f64,
) -> Vector3<f64> {
    let thrust_axis = attitude * Vector3::z();
    let thrust_axis_sp = attitude_sp * Vector3::z();
    let tilt_only = UnitQuaternion::rotation_between(&thrust_axis, &thrust_axis_sp)
        .map_or(*attitude_sp, |arc| arc * attitude);

    let yaw_weight = (gains.p.z / gains.p.x.max(f64::MIN_POSITIVE)).clamp(0.0, 1.0);
    let remaining = canonical(tilt_only.inverse() * attitude_sp);
    let half_yaw = remaining.k.atan2(remaining.w);
    let target = tilt_only
        * UnitQuaternion::from_axis_angle(&Vector3::z_axis(), 2.0 * yaw_weight * half_yaw);

    let error = canonical(attitude.inverse() * target);
    let mut rates = (2.0 * error.imag()).component_mul(&gains.p);
    rates += attitude.inverse_transform_vector(&Vector3::z()) * yaw_rate_ff_rad_s;
    rates.zip_map(&gains.max_rate_rad_s, |r, max| r.clamp(-max, max))
}

/// The same rotation with a non-negative scalar part (the short way round).
fn canonical(q: UnitQuaternion<f64>) -> nalgebra::Quaternion<f64> {
    let q = q.into_inner();
    if q.w < 0.0 { -q } else { q }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_roll_error_asks_for_roll_rate_only() {
        let gains = AttitudeGains::default();
        let sp = UnitQuaternion::from_euler_angles(0.1, 0.0, 0.0);
        let rates = rate_setpoint(&gains, &UnitQuaternion::identity(), &sp, 0.0);
        assert!(
            (rates.x - 0.65).abs() < 0.01 && rates.y.abs() < 1e-9 && rates.z.abs() < 1e-9,
            "{rates}"
        );
    }

    #[test]
    fn yaw_error_is_weighted_by_the_yaw_gain() {
        let gains = AttitudeGains::default();
        let sp = UnitQuaternion::from_euler_angles(0.0, 0.0, 0.2);
        let rates = rate_setpoint(&gains, &UnitQuaternion::identity(), &sp, 0.0);
        // Weight 2.8/6.5 on the angle, then gain 2.8: small-angle rate = 0.2 * w * 2.8.
        let expected = 0.2 * (2.8 / 6.5) * 2.8;
        assert!((rates.z - expected).abs() < 1e-3, "{rates}");
    }

    #[test]
    fn rate_demand_is_limited() {
        let gains = AttitudeGains::default();
        let sp = UnitQuaternion::from_euler_angles(3.0, 0.0, 0.0);
        let rates = rate_setpoint(&gains, &UnitQuaternion::identity(), &sp, 0.0);
        assert!(rates.x <= gains.max_rate_rad_s.x + 1e-12);
    }
}
