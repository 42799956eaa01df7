//! The paper's 12-D state: the quaternion inside, Euler angles at the edges.

use std::f64::consts::{PI, TAU};

use nalgebra::{UnitQuaternion, Vector3};

use super::RigidBodyState;

/// The paper's 12-D state: position NED \[m], velocity body FRD [m/s], roll/pitch/yaw
/// (ZYX Euler) \[rad] with yaw unwrapped, body rates p/q/r [rad/s].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct EulerState {
    pub position_ned_m: Vector3<f64>,
    pub velocity_body_m_s: Vector3<f64>,
    /// Roll, pitch, yaw \[rad]. Yaw is continuous (may leave [-pi, pi]).
    pub euler_rad: Vector3<f64>,
    pub rates_body_rad_s: Vector3<f64>,
}

impl EulerState {
    /// Length of [`EulerState::to_array`].
    pub const LEN: usize = 12;

    /// Converts `x`, unwrapping its yaw against the previous sample seen by `unwrapper`.
    pub fn from_rigid_body(x: &RigidBodyState, unwrapper: &mut YawUnwrapper) -> Self {
        let (roll, pitch, yaw) = x.attitude_unit().euler_angles();
        Self {
            position_ned_m: x.position_ned_m,
            velocity_body_m_s: x.velocity_body_m_s,
            euler_rad: Vector3::new(roll, pitch, unwrapper.unwrap(yaw)),
            rates_body_rad_s: x.rates_body_rad_s,
        }
    }

    /// Back to the quaternion form (the yaw's turns are dropped, the attitude is the same).
    pub fn to_rigid_body(&self) -> RigidBodyState {
        let e = self.euler_rad;
        RigidBodyState {
            position_ned_m: self.position_ned_m,
            velocity_body_m_s: self.velocity_body_m_s,
            attitude: *UnitQuaternion::from_euler_angles(e.x, e.y, e.z).quaternion(),
            rates_body_rad_s: self.rates_body_rad_s,
        }
    }

    /// From [`EulerState::to_array`]'s layout.
    pub fn from_array(x: &[f64; Self::LEN]) -> Self {
        let v = |i: usize| Vector3::new(x[i], x[i + 1], x[i + 2]);
        Self {
            position_ned_m: v(0),
            velocity_body_m_s: v(3),
            euler_rad: v(6),
            rates_body_rad_s: v(9),
        }
    }

    /// `[n, e, d, u, v, w, roll, pitch, yaw, p, q, r]`, the order of the paper's tables.
    pub fn to_array(&self) -> [f64; Self::LEN] {
        let mut out = [0.0; Self::LEN];
        for (i, group) in [
            self.position_ned_m,
            self.velocity_body_m_s,
            self.euler_rad,
            self.rates_body_rad_s,
        ]
        .iter()
        .enumerate()
        {
            out[3 * i..3 * i + 3].copy_from_slice(group.as_slice());
        }
        out
    }
}

/// Makes a yaw sequence continuous: each new yaw is placed within pi of the last one.
#[derive(Debug, Clone, Copy, Default)]
pub struct YawUnwrapper {
    last_rad: Option<f64>,
}

impl YawUnwrapper {
    pub fn unwrap(&mut self, yaw_rad: f64) -> f64 {
        let unwrapped = match self.last_rad {
            None => yaw_rad,
            Some(last) => last + wrap_pi(yaw_rad - last),
        };
        self.last_rad = Some(unwrapped);
        unwrapped
    }
}

/// Wraps an angle into [-pi, pi).
pub fn wrap_pi(angle_rad: f64) -> f64 {
    (angle_rad + PI).rem_euclid(TAU) - PI
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn yaw_keeps_counting_past_half_a_turn() {
        let mut unwrapper = YawUnwrapper::default();
        let yaws: Vec<f64> = (0..40)
            .map(|i| unwrapper.unwrap(wrap_pi(0.3 * i as f64)))
            .collect();
        for (i, yaw) in yaws.iter().enumerate() {
            assert!((yaw - 0.3 * i as f64).abs() < 1e-12, "step {i}: {yaw}");
        }
    }

    #[test]
    fn round_trips_through_the_quaternion_form() {
        let x = RigidBodyState {
            position_ned_m: Vector3::new(1.0, 2.0, -3.0),
            velocity_body_m_s: Vector3::new(4.0, -0.5, 0.2),
            attitude: *UnitQuaternion::from_euler_angles(0.2, -0.4, 2.9).quaternion(),
            rates_body_rad_s: Vector3::new(0.1, 0.2, -0.3),
        };
        let e = EulerState::from_rigid_body(&x, &mut YawUnwrapper::default());
        assert!((e.euler_rad - Vector3::new(0.2, -0.4, 2.9)).norm() < 1e-12);
        let back = e.to_rigid_body();
        assert!(back.attitude_unit().angle_to(&x.attitude_unit()) < 1e-12);
        assert_eq!(e.to_array()[8], e.euler_rad.z);
        assert_eq!(e.to_array()[3], 4.0);
    }
}
