//! What identification assumes of a vehicle before it sees its flight, and the range
//! physics allows each parameter: the prior a fit is pulled towards, and falls back to
//! where the flight predicts worse with the fit than without it.

use super::fit::Parameter;
use crate::dynamics::STANDARD_GRAVITY_M_S2;

/// The hover thrust command a vehicle may have: at full command its thrust is between
/// 1.1 and 10 times its weight.
pub const HOVER_THRUST: [f64; 2] = [0.1, 0.9];
/// The rate loop's time constant an autopilot's loop can have \[s]: faster than the
/// motors spin up is not a rate loop, slower than a second is not flying.
pub const RATE_TIME_CONSTANT_S: [f64; 2] = [0.01, 1.0];

/// The steady-state gain a rate loop can have: 1 where it integrates its error (PX4's and
/// ArduPilot's loops do, so a held setpoint is met), less where it is proportional only
/// and the airframe's own damping (the rotors' inflow when it turns) holds the rate back,
/// as in RotorPy's body-rate abstraction; never more, which a loop's overshoot at the
/// chirps' frequencies would otherwise read as gain.
pub const RATE_GAIN: [f64; 2] = [0.1, 1.0];

/// Linear drag per unit mass [1/s]: PX4's `EKF2_MCOEF` default (rotor momentum drag).
const DRAG_LINEAR_PER_KG: f64 = 0.15;
/// Quadratic drag per unit mass [1/m]: `rho / (2 EKF2_BCOEF)` with PX4's default ballistic
/// coefficient of 100 kg/m^2 and sea-level air.
const DRAG_QUADRATIC_PER_KG: f64 = 1.225 / (2.0 * 100.0);
/// Time constants of a tuned rate loop (roll, pitch, yaw) [s]: roll and pitch close near
/// 12 rad/s on a mid-size quad, yaw is slower (it turns by the rotors' reaction torque).
const RATE_TIME_CONSTANT_PRIOR_S: [f64; 3] = [0.08, 0.08, 0.2];

/// The prior of a vehicle of `mass_kg`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Prior {
    pub mass_kg: f64,
    /// The thrust command that holds the weight (the flight's mean, inside
    /// [`HOVER_THRUST`]).
    pub hover_thrust: f64,
}

impl Prior {
    /// For a vehicle of `mass_kg` whose flight's mean thrust command is `mean_thrust`: a
    /// multirotor flies near hover most of the time, so that is where its weight is held.
    pub fn new(mass_kg: f64, mean_thrust: f64) -> Self {
        let hover = if mean_thrust.is_finite() {
            mean_thrust.clamp(HOVER_THRUST[0], HOVER_THRUST[1])
        } else {
            0.5
        };
        Self {
            mass_kg,
            hover_thrust: hover,
        }
    }

    fn weight_n(&self) -> f64 {
        self.mass_kg * STANDARD_GRAVITY_M_S2
    }

    /// Body-up force per unit of thrust command \[N], within the thrust-to-weight range.
    pub fn thrust(&self) -> Parameter {
        let value = self.weight_n() / self.hover_thrust;
        Parameter {
            prior: value,
            width: 0.3 * value,
            low: self.weight_n() / HOVER_THRUST[1],
            high: self.weight_n() / HOVER_THRUST[0],
        }
    }

    /// Linear drag [N/(m/s)]: never negative (drag dissipates), at most a velocity time
    /// constant of half a second.
    pub fn drag_linear(&self) -> Parameter {
        let value = DRAG_LINEAR_PER_KG * self.mass_kg;
        Parameter {
            prior: value,
            width: value,
            low: 0.0,
            high: 2.0 * self.mass_kg,
        }
    }

    /// Quadratic drag [N/(m/s)^2]: never negative.
    pub fn drag_quadratic(&self) -> Parameter {
        let value = DRAG_QUADRATIC_PER_KG * self.mass_kg;
        Parameter {
            prior: value,
            width: 4.0 * value,
            low: 0.0,
            high: 0.5 * self.mass_kg,
        }
    }

    /// The rate loop's time constant on `axis` \[s].
    pub fn rate_time_constant_s(&self, axis: usize) -> f64 {
        RATE_TIME_CONSTANT_PRIOR_S[axis]
    }

    /// The share of the rate loop's response that comes a grid period late: half, a
    /// second-order loop's.
    pub fn rate_lag_share(&self) -> f64 {
        0.5
    }
}
