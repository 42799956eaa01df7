//! Rotors: first-order motor dynamics with saturation, and the wrench they produce.

use nalgebra::Vector3;

use super::airframe::Vehicle;
use crate::dynamics::Wrench;

/// The four rotor speeds and their response to motor commands.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Motors {
    speeds_rad_s: [f64; 4],
    /// Fraction of nominal thrust each rotor delivers (fault injection). Default 1.
    efficiency: [f64; 4],
    /// `1 - exp(-dt / tau)`: the exact discretisation of the first-order lag for one step.
    alpha: f64,
}

impl Motors {
    /// Motors at rest, stepped every `dt_s`.
    pub fn new(vehicle: &Vehicle, dt_s: f64) -> Self {
        Self {
            speeds_rad_s: [0.0; 4],
            efficiency: [1.0; 4],
            alpha: 1.0 - (-dt_s / vehicle.airframe.motor_time_constant_s).exp(),
        }
    }

    /// Sets every rotor to the speed that gives `thrust` (a fraction of the rotor's
    /// maximum), as if it had been commanded that for a long time.
    pub fn settle_at(&mut self, vehicle: &Vehicle, thrust: f64) {
        self.speeds_rad_s = [Self::commanded_speed(vehicle, thrust); 4];
    }

    /// ESC command to rotor speed. Commands are normalised thrust (0..1, clamped) and the
    /// ESC maps them through a square root, so thrust is linear in the command the way a
    /// PX4 vehicle with a fitted `THR_MDL_FAC` behaves.
    fn commanded_speed(vehicle: &Vehicle, command: f64) -> f64 {
        vehicle.airframe.max_rotor_speed_rad_s * command.clamp(0.0, 1.0).sqrt()
    }

    /// Advances the rotor speeds one step towards `commands` and returns them.
    pub fn step(&mut self, vehicle: &Vehicle, commands: &[f64; 4]) -> [f64; 4] {
        let max = vehicle.airframe.max_rotor_speed_rad_s;
        for (speed, &command) in self.speeds_rad_s.iter_mut().zip(commands) {
            let target = Self::commanded_speed(vehicle, command);
            *speed = (*speed + self.alpha * (target - *speed)).clamp(0.0, max);
        }
        self.speeds_rad_s
    }

    pub fn set_efficiency(&mut self, index: usize, efficiency: f64) {
        if let Some(e) = self.efficiency.get_mut(index) {
            *e = efficiency.clamp(0.0, 1.0);
        }
    }

    pub fn speeds_rad_s(&self) -> [f64; 4] {
        self.speeds_rad_s
    }

    /// Thrust and moments of the rotors at their present speeds (no aerodynamic drag).
    pub fn wrench(&self, vehicle: &Vehicle) -> Wrench {
        let k_t = vehicle.airframe.thrust_coefficient;
        let k_q = vehicle.airframe.torque_coefficient;
        let mut force = Vector3::zeros();
        let mut moment = Vector3::zeros();
        for i in 0..4 {
            let w2 = self.efficiency[i] * self.speeds_rad_s[i] * self.speeds_rad_s[i];
            let thrust = Vector3::new(0.0, 0.0, -k_t * w2);
            force += thrust;
            moment += vehicle.rotor_positions_m[i].cross(&thrust);
            moment.z -= vehicle.rotor_spin[i] * k_q * w2;
        }
        Wrench {
            force_body_n: force,
            moment_body_nm: moment,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::sim::airframe::Airframe;

    #[test]
    fn rotor_reaches_63_percent_of_a_step_after_one_time_constant() {
        let vehicle = Airframe::default().validate().unwrap();
        let dt = 1e-3;
        let mut motors = Motors::new(&vehicle, dt);
        let steps = (vehicle.airframe.motor_time_constant_s / dt).round() as usize;
        for _ in 0..steps {
            motors.step(&vehicle, &[1.0; 4]);
        }
        let fraction = motors.speeds_rad_s()[0] / vehicle.airframe.max_rotor_speed_rad_s;
        assert!(
            (fraction - (1.0 - (-1.0f64).exp())).abs() < 1e-9,
            "{fraction}"
        );
    }

    #[test]
    fn commands_beyond_full_scale_saturate_at_max_speed() {
        let vehicle = Airframe::default().validate().unwrap();
        let mut motors = Motors::new(&vehicle, 1e-3);
        for _ in 0..1000 {
            motors.step(&vehicle, &[7.0, -3.0, 1.0, 0.25]);
        }
        let [a, b, c, d] = motors.speeds_rad_s();
        let max = vehicle.airframe.max_rotor_speed_rad_s;
        assert!((a - max).abs() < 1e-6 && b == 0.0 && (c - max).abs() < 1e-6);
        assert!((d - 0.5 * max).abs() < 1e-6);
    }

    #[test]
    fn wrench_matches_the_effectiveness_matrix() {
        let vehicle = Airframe::default().validate().unwrap();
        let mut motors = Motors::new(&vehicle, 1e-3);
        let thrusts = [0.7, 0.2, 0.4, 0.55];
        motors.speeds_rad_s = thrusts.map(|t| Motors::commanded_speed(&vehicle, t));
        let wrench = motors.wrench(&vehicle);
        let expected = vehicle.effectiveness * nalgebra::Vector4::from(thrusts);
        assert!((wrench.moment_body_nm - expected.xyz()).norm() < 1e-9);
        let collective = -wrench.force_body_n.z / (4.0 * vehicle.max_rotor_thrust_n);
        assert!((collective - expected.w).abs() < 1e-12);
    }
}
