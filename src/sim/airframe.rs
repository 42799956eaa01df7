//! The simulated quad-X airframe: every physical parameter in one documented struct.

use nalgebra::{Matrix3, Matrix4, Vector3, Vector4};

use crate::dynamics::{DynamicsError, RigidBody, STANDARD_GRAVITY_M_S2};

/// Physical parameters of a quad-X multirotor. Defaults are the paper's reference airframe
/// (2.0 kg, inertia diag(0.0217, 0.0217, 0.040)) with a thrust-to-weight ratio of 2, so the
/// hover throttle is 0.5 like a well-sized PX4 vehicle (`MPC_THR_HOVER`).
///
/// Motors are numbered as PX4's quad-X: 1 front-right (CCW), 2 rear-left (CCW),
/// 3 front-left (CW), 4 rear-right (CW), spin directions seen from above.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct Airframe {
    /// Take-off mass \[kg], > 0. Default 2.0.
    pub mass_kg: f64,
    /// Inertia tensor about the centre of mass, body FRD, row-major [kg m^2]. Symmetric,
    /// positive definite. Default diag(0.0217, 0.0217, 0.040).
    pub inertia_kg_m2: [[f64; 3]; 3],
    /// Distance from the centre of mass to each rotor hub \[m], > 0. Default 0.25.
    pub arm_length_m: f64,
    /// Rotor thrust per rotor speed squared, `T = k_T w^2` [N/(rad/s)^2], > 0. Default 8.1e-6.
    pub thrust_coefficient: f64,
    /// Rotor drag torque per rotor speed squared, `Q = k_Q w^2` [N m/(rad/s)^2], > 0.
    /// Default 1.3e-7 (k_Q / k_T = 16 mm).
    pub torque_coefficient: f64,
    /// First-order motor time constant \[s], > 0. Default 0.02.
    pub motor_time_constant_s: f64,
    /// Highest rotor speed [rad/s], > 0. Default 1100 (9.8 N per rotor).
    pub max_rotor_speed_rad_s: f64,
    /// Rotor (induced) drag: horizontal body force per unit rotor speed and airspeed,
    /// `F = -k_d (sum w_i) v_air_xy` [N/((rad/s)(m/s))], >= 0. Default 1.2e-4. This is what
    /// makes forward flight need more than a tilted hover.
    pub rotor_drag_coefficient: f64,
    /// Parasitic drag area `C_d A` per body axis (F, R, D) [m^2], >= 0. Default (0.03, 0.03, 0.06).
    pub drag_area_m2: [f64; 3],
    /// Air density [kg/m^3], > 0. Default 1.225 (ISA sea level).
    pub air_density_kg_m3: f64,
}

impl Default for Airframe {
    fn default() -> Self {
        Self {
            mass_kg: 2.0,
            inertia_kg_m2: [[0.0217, 0.0, 0.0], [0.0, 0.0217, 0.0], [0.0, 0.0, 0.040]],
            arm_length_m: 0.25,
            thrust_coefficient: 8.1e-6,
            torque_coefficient: 1.3e-7,
            motor_time_constant_s: 0.02,
            max_rotor_speed_rad_s: 1100.0,
            rotor_drag_coefficient: 1.2e-4,
            drag_area_m2: [0.03, 0.03, 0.06],
            air_density_kg_m3: 1.225,
        }
    }
}

/// Why an airframe was refused.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum AirframeError {
    #[error("airframe: {0}")]
    Body(#[from] DynamicsError),
    #[error("airframe: {name} must be a finite number {rule}, got {value}")]
    Parameter {
        name: &'static str,
        rule: &'static str,
        value: f64,
    },
    #[error(
        "airframe cannot hover: all rotors at full speed give {max_thrust_n:.2} N against a \
         weight of {weight_n:.2} N; raise max_rotor_speed_rad_s or thrust_coefficient"
    )]
    CannotHover { max_thrust_n: f64, weight_n: f64 },
}

/// Hub positions (x forward, y right) as unit multiples of the arm, and spin directions
/// (+1 = clockwise seen from above), in PX4's quad-X motor order.
const ROTORS: [(f64, f64, f64); 4] = [
    (1.0, 1.0, -1.0),   // 1 front-right, CCW
    (-1.0, -1.0, -1.0), // 2 rear-left, CCW
    (1.0, -1.0, 1.0),   // 3 front-left, CW
    (-1.0, 1.0, 1.0),   // 4 rear-right, CW
];

/// An airframe that passed validation, with the quantities derived from it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Vehicle {
    pub airframe: Airframe,
    pub body: RigidBody,
    /// Rotor hub positions in body FRD \[m].
    pub rotor_positions_m: [Vector3<f64>; 4],
    /// Spin direction of each rotor, +1 clockwise seen from above.
    pub rotor_spin: [f64; 4],
    /// Thrust of one rotor at full speed \[N].
    pub max_rotor_thrust_n: f64,
    /// Maps normalised rotor thrusts (each 0..1) to `[L, M, N, T]`: body moments [N m]
    /// and collective thrust as a fraction of the total maximum (0..1).
    pub effectiveness: Matrix4<f64>,
    /// Inverse of `effectiveness` (a quad-X is exactly determined).
    pub allocation: Matrix4<f64>,
}

impl Airframe {
    /// Checks every parameter and derives the vehicle.
    ///
    /// # Errors
    /// [`AirframeError`] naming the first parameter out of range, a refused mass or
    /// inertia, or an airframe too weak to hover.
    pub fn validate(&self) -> Result<Vehicle, AirframeError> {
        let positive = [
            ("arm_length_m", self.arm_length_m),
            ("thrust_coefficient", self.thrust_coefficient),
            ("torque_coefficient", self.torque_coefficient),
            ("motor_time_constant_s", self.motor_time_constant_s),
            ("max_rotor_speed_rad_s", self.max_rotor_speed_rad_s),
            ("air_density_kg_m3", self.air_density_kg_m3),
        ];
        for (name, value) in positive {
            if !(value.is_finite() && value > 0.0) {
                return Err(AirframeError::Parameter {
                    name,
                    rule: "above zero",
                    value,
                });
            }
        }
        let non_negative = [
            ("rotor_drag_coefficient", self.rotor_drag_coefficient),
            ("drag_area_m2[0]", self.drag_area_m2[0]),
            ("drag_area_m2[1]", self.drag_area_m2[1]),
            ("drag_area_m2[2]", self.drag_area_m2[2]),
        ];
        for (name, value) in non_negative {
            if !(value.is_finite() && value >= 0.0) {
                return Err(AirframeError::Parameter {
                    name,
                    rule: "at or above zero",
                    value,
                });
            }
        }
        let inertia = Matrix3::from_fn(|r, c| self.inertia_kg_m2[r][c]);
        let body = RigidBody::new(self.mass_kg, inertia)?;

        let max_rotor_thrust_n = self.thrust_coefficient * self.max_rotor_speed_rad_s.powi(2);
        let weight_n = self.mass_kg * STANDARD_GRAVITY_M_S2;
        if 4.0 * max_rotor_thrust_n <= weight_n {
            return Err(AirframeError::CannotHover {
                max_thrust_n: 4.0 * max_rotor_thrust_n,
                weight_n,
            });
        }

        let hub = self.arm_length_m / std::f64::consts::SQRT_2;
        let rotor_positions_m = ROTORS.map(|(x, y, _)| Vector3::new(x * hub, y * hub, 0.0));
        let rotor_spin = ROTORS.map(|(_, _, spin)| spin);
        let torque_per_thrust_m = self.torque_coefficient / self.thrust_coefficient;
        let mut effectiveness = Matrix4::zeros();
        for i in 0..4 {
            // Rotor force (0, 0, -T) at r: moment r x F = (-y T, x T, 0); the drag torque
            // opposes the spin.
            let column = Vector4::new(
                -rotor_positions_m[i].y * max_rotor_thrust_n,
                rotor_positions_m[i].x * max_rotor_thrust_n,
                -rotor_spin[i] * torque_per_thrust_m * max_rotor_thrust_n,
                0.25,
            );
            effectiveness.set_column(i, &column);
        }
        let allocation = effectiveness.try_inverse().expect(
            "a quad-X effectiveness matrix with positive arm and coefficients is invertible",
        );
        Ok(Vehicle {
            airframe: *self,
            body,
            rotor_positions_m,
            rotor_spin,
            max_rotor_thrust_n,
            effectiveness,
            allocation,
        })
    }
}

impl Vehicle {
    /// Collective thrust (fraction of the total maximum) that balances the weight.
    pub fn hover_thrust(&self) -> f64 {
        self.body.mass_kg() * STANDARD_GRAVITY_M_S2 / (4.0 * self.max_rotor_thrust_n)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn default_airframe_hovers_at_half_throttle() {
        let vehicle = Airframe::default().validate().unwrap();
        assert!(
            (vehicle.hover_thrust() - 0.5).abs() < 0.01,
            "{}",
            vehicle.hover_thrust()
        );
    }

    #[test]
    fn front_right_rotor_spinning_faster_rolls_left_pitches_up_and_yaws_right() {
        let vehicle = Airframe::default().validate().unwrap();
        let column = vehicle.effectiveness.column(0);
        assert!(column[0] < 0.0 && column[1] > 0.0 && column[2] > 0.0);
    }

    #[test]
    fn refuses_negative_mass_with_a_message_naming_it() {
        let airframe = Airframe {
            mass_kg: -1.0,
            ..Default::default()
        };
        let error = airframe.validate().unwrap_err();
        assert!(error.to_string().contains("mass"), "{error}");
    }

    #[test]
    fn refuses_zero_inertia() {
        let airframe = Airframe {
            inertia_kg_m2: [[0.0; 3]; 3],
            ..Default::default()
        };
        assert!(matches!(
            airframe.validate(),
            Err(AirframeError::Body(DynamicsError::InertiaNotPhysical(_)))
        ));
    }

    #[test]
    fn refuses_nan_and_non_positive_parameters() {
        let nan_arm = Airframe {
            arm_length_m: f64::NAN,
            ..Default::default()
        };
        assert!(matches!(
            nan_arm.validate(),
            Err(AirframeError::Parameter {
                name: "arm_length_m",
                ..
            })
        ));
        let stiff = Airframe {
            motor_time_constant_s: 0.0,
            ..Default::default()
        };
        assert!(matches!(
            stiff.validate(),
            Err(AirframeError::Parameter {
                name: "motor_time_constant_s",
                ..
            })
        ));
        let negative_drag = Airframe {
            drag_area_m2: [0.03, -0.1, 0.06],
            ..Default::default()
        };
        assert!(negative_drag.validate().is_err());
    }

    #[test]
    fn refuses_an_airframe_that_cannot_lift_itself() {
        let heavy = Airframe {
            mass_kg: 5.0,
            ..Default::default()
        };
        assert!(matches!(
            heavy.validate(),
            Err(AirframeError::CannotHover { .. })
        ));
    }
}
