//! Control allocation: body moments and collective thrust to four motor commands, keeping
//! attitude authority when the motors saturate.

use nalgebra::{Vector3, Vector4};

use super::rate::AxisSaturation;
use crate::sim::airframe::Vehicle;

/// Motor commands (normalised thrust, each 0..1) and what had to give way.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Allocation {
    pub motors: [f64; 4],
    pub saturation: AxisSaturation,
}

/// Allocates `moment_nm` (body FRD) and `thrust` (fraction of total maximum, 0..1).
///
/// Priorities, as PX4's multirotor allocator: roll and pitch first, then collective thrust,
/// then yaw. Roll/pitch demands wider than the motors' range are scaled down; the
/// collective is shifted (down or up) to fit them; yaw gets what room is left.
pub fn allocate(vehicle: &Vehicle, moment_nm: &Vector3<f64>, thrust: f64) -> Allocation {
    let a = &vehicle.allocation;
    let mut saturation = AxisSaturation::default();
    let flag = |saturation: &mut AxisSaturation, axis: usize, demand: f64| {
        if demand > 0.0 {
            saturation.positive[axis] = true;
        } else if demand < 0.0 {
            saturation.negative[axis] = true;
        }
    };

    let mut roll_pitch = a * Vector4::new(moment_nm.x, moment_nm.y, 0.0, 0.0);
    let yaw = a * Vector4::new(0.0, 0.0, moment_nm.z, 0.0);

    let spread = roll_pitch.max() - roll_pitch.min();
    if spread > 1.0 {
        roll_pitch /= spread;
        flag(&mut saturation, 0, moment_nm.x);
        flag(&mut saturation, 1, moment_nm.y);
    }
    let mut motors = roll_pitch.add_scalar(thrust.clamp(0.0, 1.0));
    if motors.max() > 1.0 {
        motors.add_scalar_mut(1.0 - motors.max());
    }
    if motors.min() < 0.0 {
        motors.add_scalar_mut(-motors.min());
    }

    let mut yaw_share: f64 = 1.0;
    for i in 0..4 {
        if yaw[i] > 0.0 {
            yaw_share = yaw_share.min((1.0 - motors[i]) / yaw[i]);
        } else if yaw[i] < 0.0 {
            yaw_share = yaw_share.min(motors[i] / -yaw[i]);
        }
    }
    let yaw_share = yaw_share.max(0.0);
    if yaw_share < 1.0 {
        flag(&mut saturation, 2, moment_nm.z);
    }
    motors += yaw * yaw_share;

    Allocation {
        motors: motors.map(|m| m.clamp(0.0, 1.0)).into(),
        saturation,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::sim::airframe::Airframe;

    fn vehicle() -> Vehicle {
        Airframe::default().validate().unwrap()
    }

    #[test]
    fn unsaturated_demand_is_produced_exactly() {
        let v = vehicle();
        let moment = Vector3::new(0.3, -0.2, 0.05);
        let out = allocate(&v, &moment, 0.5);
        let produced = v.effectiveness * Vector4::from(out.motors);
        assert!((produced.xyz() - moment).norm() < 1e-12);
        assert!((produced.w - 0.5).abs() < 1e-12);
        assert_eq!(out.saturation, AxisSaturation::default());
    }

    #[test]
    fn keeps_roll_authority_at_full_throttle_by_giving_up_thrust() {
        let v = vehicle();
        let moment = Vector3::new(1.0, 0.0, 0.0);
        let out = allocate(&v, &moment, 1.0);
        let produced = v.effectiveness * Vector4::from(out.motors);
        assert!((produced.x - 1.0).abs() < 1e-12, "roll {}", produced.x);
        assert!(produced.w < 1.0);
    }

    #[test]
    fn yaw_gives_way_first_and_is_flagged() {
        let v = vehicle();
        let moment = Vector3::new(0.5, 0.0, 5.0);
        let out = allocate(&v, &moment, 0.5);
        let produced = v.effectiveness * Vector4::from(out.motors);
        assert!((produced.x - 0.5).abs() < 1e-12);
        assert!(produced.z > 0.0 && produced.z < 5.0);
        assert!(out.saturation.positive[2] && !out.saturation.positive[0]);
    }

    #[test]
    fn commands_stay_within_range_for_any_demand() {
        let v = vehicle();
        for (l, m, n, t) in [
            (50.0, -40.0, 9.0, 0.0),
            (-3.0, 3.0, -3.0, 1.0),
            (0.0, 0.0, 0.0, 2.0),
        ] {
            let out = allocate(&v, &Vector3::new(l, m, n), t);
            assert!(
                out.motors.iter().all(|m| (0.0..=1.0).contains(m)),
                "{:?}",
                out.motors
            );
        }
    }
}
