//! 6-DOF rigid-body dynamics in the project's frames, and the integrators that advance it.
//!
//! Position is NED in the earth frame, velocity and rates are FRD in the body frame, and the
//! attitude is the quaternion that rotates body vectors into NED. Everything here is pure
//! `f64` maths on plain values: no I/O, no clocks, no randomness. The built-in simulator
//! steps its vehicle with it, and the tests of the learned physics model check against it.

mod euler;
mod rk4;

pub use euler::{EulerState, YawUnwrapper, wrap_pi};
pub use rk4::{Integrable, euler_step, rk4_step};

use nalgebra::{Matrix3, Quaternion, UnitQuaternion, Vector3};

/// Standard gravity [m/s^2], pointing down (+D) in NED.
pub const STANDARD_GRAVITY_M_S2: f64 = 9.806_65;

/// Why a rigid body's parameters were refused.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum DynamicsError {
    #[error("mass must be a finite number above zero, got {0} kg")]
    Mass(f64),
    #[error("inertia tensor has a non-finite entry: {0:?}")]
    InertiaNonFinite([[f64; 3]; 3]),
    #[error("inertia tensor must be symmetric (I_xy = I_yx, ...), got {0:?}")]
    InertiaNotSymmetric([[f64; 3]; 3]),
    #[error(
        "inertia tensor must be positive definite with principal moments that satisfy the \
         triangle inequality (no zero or negative moment), got {0:?}"
    )]
    InertiaNotPhysical([[f64; 3]; 3]),
}

/// Which integrator advances the rigid body.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Integrator {
    /// Classic fourth-order Runge-Kutta (the default, and what the physics model uses).
    #[default]
    Rk4,
    /// Explicit Euler: first order, the benchmark's baseline.
    Euler,
}

/// Mass properties of a rigid body.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RigidBody {
    mass_kg: f64,
    inertia_kg_m2: Matrix3<f64>,
    inertia_inv: Matrix3<f64>,
}

/// External force and moment on the body, gravity excluded (the dynamics add it).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Wrench {
    /// Net non-gravitational force in body FRD \[N].
    pub force_body_n: Vector3<f64>,
    /// Net moment about the centre of mass in body FRD [N m].
    pub moment_body_nm: Vector3<f64>,
}

/// The full rigid-body state. The same type carries its own time derivative during
/// integration, so the quaternion is a plain `Quaternion` that [`RigidBody::step`]
/// renormalises after each step.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RigidBodyState {
    /// Position of the centre of mass, NED earth frame \[m].
    pub position_ned_m: Vector3<f64>,
    /// Velocity of the centre of mass in body FRD [m/s].
    pub velocity_body_m_s: Vector3<f64>,
    /// Rotation from body FRD to earth NED (unit after every step).
    pub attitude: Quaternion<f64>,
    /// Angular velocity of the body relative to earth, in body FRD [rad/s].
    pub rates_body_rad_s: Vector3<f64>,
}

impl Default for RigidBodyState {
    fn default() -> Self {
        Self {
            position_ned_m: Vector3::zeros(),
            velocity_body_m_s: Vector3::zeros(),
            attitude: Quaternion::identity(),
            rates_body_rad_s: Vector3::zeros(),
        }
    }
}

impl RigidBodyState {
    /// The attitude as a unit quaternion (body -> NED).
    pub fn attitude_unit(&self) -> UnitQuaternion<f64> {
        UnitQuaternion::new_normalize(self.attitude)
    }

    /// Velocity in earth NED [m/s].
    pub fn velocity_ned_m_s(&self) -> Vector3<f64> {
        self.attitude_unit() * self.velocity_body_m_s
    }

    /// True when every component is a finite number.
    pub fn is_finite(&self) -> bool {
        self.position_ned_m.iter().all(|v| v.is_finite())
            && self.velocity_body_m_s.iter().all(|v| v.is_finite())
            && self.attitude.coords.iter().all(|v| v.is_finite())
            && self.rates_body_rad_s.iter().all(|v| v.is_finite())
    }
}

impl Integrable for RigidBodyState {
    fn add_scaled(&self, d: &Self, h: f64) -> Self {
        Self {
            position_ned_m: self.position_ned_m + d.position_ned_m * h,
            velocity_body_m_s: self.velocity_body_m_s + d.velocity_body_m_s * h,
            attitude: self.attitude + d.attitude * h,
            rates_body_rad_s: self.rates_body_rad_s + d.rates_body_rad_s * h,
        }
    }
}

impl RigidBody {
    /// A rigid body of `mass_kg` with the full inertia tensor `inertia_kg_m2` (body FRD,
    /// about the centre of mass).
    ///
    /// # Errors
    /// [`DynamicsError`] when the mass is not a positive finite number, or the tensor is
    /// not finite, not symmetric, or not a physical inertia (positive definite, principal
    /// moments obeying the triangle inequality).
    pub fn new(mass_kg: f64, inertia_kg_m2: Matrix3<f64>) -> Result<Self, DynamicsError> {
        if !(mass_kg.is_finite() && mass_kg > 0.0) {
            return Err(DynamicsError::Mass(mass_kg));
        }
        let rows: [[f64; 3]; 3] = inertia_kg_m2.transpose().into();
        if inertia_kg_m2.iter().any(|v| !v.is_finite()) {
            return Err(DynamicsError::InertiaNonFinite(rows));
        }
        let scale = inertia_kg_m2.abs().max().max(f64::MIN_POSITIVE);
        if (inertia_kg_m2 - inertia_kg_m2.transpose()).abs().max() > 1e-12 * scale {
            return Err(DynamicsError::InertiaNotSymmetric(rows));
        }
        let principal = inertia_kg_m2.symmetric_eigenvalues();
        let (a, b, c) = (principal[0], principal[1], principal[2]);
        let physical = principal.iter().all(|&m| m > 0.0)
            && a + b >= c * (1.0 - 1e-12)
            && b + c >= a * (1.0 - 1e-12)
            && a + c >= b * (1.0 - 1e-12);
        let inverse = inertia_kg_m2.try_inverse();
        match inverse {
            Some(inertia_inv) if physical => Ok(Self {
                mass_kg,
                inertia_kg_m2,
                inertia_inv,
            }),
            _ => Err(DynamicsError::InertiaNotPhysical(rows)),
        }
    }

    pub fn mass_kg(&self) -> f64 {
        self.mass_kg
    }

    pub fn inertia_kg_m2(&self) -> &Matrix3<f64> {
        &self.inertia_kg_m2
    }

    /// The time derivative of `x` under the external `wrench` plus gravity.
    ///
    /// Newton-Euler in the body frame: `v' = F/m + R^T g - w x v`,
    /// `w' = J^-1 (M - w x J w)`, `p' = R v`, `q' = q (0, w) / 2`.
    pub fn derivative(&self, x: &RigidBodyState, wrench: &Wrench) -> RigidBodyState {
        let attitude = x.attitude_unit();
        let w = x.rates_body_rad_s;
        let v = x.velocity_body_m_s;
        let gravity_body =
            attitude.inverse_transform_vector(&Vector3::new(0.0, 0.0, STANDARD_GRAVITY_M_S2));
        RigidBodyState {
            position_ned_m: attitude * v,
            velocity_body_m_s: wrench.force_body_n / self.mass_kg + gravity_body - w.cross(&v),
            attitude: x.attitude * Quaternion::from_imag(w) * 0.5,
            rates_body_rad_s: self.inertia_inv
                * (wrench.moment_body_nm - w.cross(&(self.inertia_kg_m2 * w))),
        }
    }

    /// Advance `x` by `h` seconds with the wrench held constant over the step (the
    /// simulator's actuators are sampled once per physics step), then renormalise the
    /// quaternion.
    pub fn step(
        &self,
        x: &RigidBodyState,
        wrench: &Wrench,
        h: f64,
        integrator: Integrator,
    ) -> RigidBodyState {
        let f = |_t: f64, s: &RigidBodyState| self.derivative(s, wrench);
        let mut next = match integrator {
            Integrator::Rk4 => rk4_step(x, 0.0, h, f),
            Integrator::Euler => euler_step(x, 0.0, h, f),
        };
        next.attitude = next.attitude.normalize();
        next
    }

    /// Kinetic energy of rotation `w^T J w / 2` \[J].
    pub fn rotational_energy_j(&self, x: &RigidBodyState) -> f64 {
        0.5 * x
            .rates_body_rad_s
            .dot(&(self.inertia_kg_m2 * x.rates_body_rad_s))
    }

    /// Angular momentum in the earth frame `R J w` [kg m^2/s].
    pub fn angular_momentum_ned(&self, x: &RigidBodyState) -> Vector3<f64> {
        x.attitude_unit() * (self.inertia_kg_m2 * x.rates_body_rad_s)
    }
}

#[cfg(test)]
mod tests;
