//! The built-in simulated vehicle: a quad-X airframe with motors, aerodynamics, wind,
//! ground contact and noisy sensors, flown by PX4-like cascaded controllers.
//!
//! It stands in for a real vehicle in tests and demos. A step is: sensors -> controllers
//! (each at its own rate) -> motor lag -> wind and drag -> rigid-body RK4 -> ground contact.
//! Stepping is pure computation on an injected seed: the same configuration and seed give
//! the same flight, and it runs as fast as the CPU allows. It must never read a clock or
//! touch I/O; serving it over MAVLink is the endpoint's job.

pub mod airframe;
pub mod changes;
pub mod control;
pub mod endpoint;
pub mod environment;
pub mod mission;
pub mod motors;
pub mod recorded;
pub mod sensors;
pub mod transition;

use nalgebra::{UnitQuaternion, Vector3};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

use crate::dynamics::{Integrator, RigidBody, RigidBodyState, STANDARD_GRAVITY_M_S2, Wrench};
use airframe::{Airframe, AirframeError, Vehicle};
use changes::{ChangeError, Changes};
use control::{Autopilot, ControllerParams, Setpoint, SetpointError, TrajectorySetpoint};
use environment::{Wind, WindConfig, WindError, drag_body_n};
use motors::Motors;
use sensors::{Estimate, EstimatorState, ImuSample, SensorError, SensorNoise};

/// Where the vehicle starts.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Start {
    /// Level at the origin, resting on the ground, motors stopped (PX4 SITL's start).
    OnGround,
    /// At the origin `altitude_m` above the ground, motors at hover, holding position.
    Hovering { altitude_m: f64 },
}

/// Everything that defines a simulated flight.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SimConfig {
    pub airframe: Airframe,
    pub controllers: ControllerParams,
    pub wind: WindConfig,
    pub noise: SensorNoise,
    /// Physics rate \[Hz]. Default 1000.
    pub physics_hz: u32,
    /// Default RK4.
    pub integrator: Integrator,
    /// Seeds the wind and the sensors (separate streams). Default 0.
    pub seed: u64,
    /// Default on the ground.
    pub start: Start,
    /// What changes about the vehicle as it flies. Default nothing.
    pub changes: Changes,
}

impl Default for SimConfig {
    fn default() -> Self {
        Self {
            airframe: Airframe::default(),
            controllers: ControllerParams::default(),
            wind: WindConfig::default(),
            noise: SensorNoise::default(),
            physics_hz: 1000,
            integrator: Integrator::Rk4,
            seed: 0,
            start: Start::OnGround,
            changes: Changes::default(),
        }
    }
}

/// Why a simulation could not be built or went on.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum SimError {
    #[error(transparent)]
    Airframe(#[from] AirframeError),
    #[error(transparent)]
    Wind(#[from] WindError),
    #[error(transparent)]
    Sensors(#[from] SensorError),
    #[error(transparent)]
    Change(#[from] ChangeError),
    #[error(
        "with the payload on board the vehicle weighs {weight_n:.1} N and its rotors give at most {max_thrust_n:.1} N: it could not hover"
    )]
    PayloadTooHeavy { weight_n: f64, max_thrust_n: f64 },
    #[error("physics rate must be between 100 and 100000 Hz, got {0}")]
    PhysicsRate(u32),
    #[error(
        "{name} loop rate {hz} Hz must be above zero and divide the physics rate of {physics_hz} Hz"
    )]
    LoopRate {
        name: &'static str,
        hz: u32,
        physics_hz: u32,
    },
    #[error("start altitude must be a finite number above zero, got {0} m")]
    StartAltitude(f64),
    #[error(
        "simulation diverged at t = {time_s:.3} s (state is no longer finite); the flight was stopped"
    )]
    Diverged { time_s: f64 },
}

/// A simulated vehicle in flight.
#[derive(Debug, Clone)]
pub struct Sim {
    config: SimConfig,
    vehicle: Vehicle,
    dt_s: f64,
    tick: u64,
    state: RigidBodyState,
    motors: Motors,
    motor_commands: [f64; 4],
    autopilot: Autopilot,
    wind: Wind,
    wind_ned_m_s: Vector3<f64>,
    wind_rng: ChaCha8Rng,
    sensor_rng: ChaCha8Rng,
    imu: ImuSample,
    estimate: Estimate,
    estimator: EstimatorState,
    specific_force_body_m_s2: Vector3<f64>,
    landed: bool,
    /// External wrench injected by fault injection (a gust's moment).
    disturbance: Wrench,
    /// Each rotor's thrust share left by fault injection (a failed motor), under the
    /// scripted changes'.
    fault_efficiency: [f64; 4],
    /// The body with the scripted payload on board and how far its centre of gravity
    /// moved, body FRD \[m].
    loaded: Option<(RigidBody, Vector3<f64>)>,
}

impl Sim {
    /// # Errors
    /// [`SimError`] naming the first parameter that is out of range.
    pub fn new(config: SimConfig) -> Result<Self, SimError> {
        let vehicle = config.airframe.validate()?;
        config.wind.validate()?;
        config.noise.validate()?;
        config.changes.validate()?;
        let loaded = match config.changes.payload {
            Some(payload) => {
                let (body, shift) = payload.loaded(&vehicle.body)?;
                let weight_n = body.mass_kg() * STANDARD_GRAVITY_M_S2;
                let max_thrust_n = 4.0 * vehicle.max_rotor_thrust_n;
                if weight_n >= max_thrust_n {
                    return Err(SimError::PayloadTooHeavy {
                        weight_n,
                        max_thrust_n,
                    });
                }
                Some((body, shift))
            }
            None => None,
        };
        let physics_hz = config.physics_hz;
        if !(100..=100_000).contains(&physics_hz) {
            return Err(SimError::PhysicsRate(physics_hz));
        }
        let rates = config.controllers.loop_rates;
        for (name, hz) in [
            ("rate", rates.rate_hz),
            ("attitude", rates.attitude_hz),
            ("position", rates.position_hz),
        ] {
            if hz == 0 || hz > physics_hz || !physics_hz.is_multiple_of(hz) {
                return Err(SimError::LoopRate {
                    name,
                    hz,
                    physics_hz,
                });
            }
        }
        let dt_s = 1.0 / f64::from(physics_hz);
        let mut motors = Motors::new(&vehicle, dt_s);
        let mut state = RigidBodyState::default();
        let (setpoint, landed, commands) = match config.start {
            Start::OnGround => (
                Setpoint::Rates {
                    rates_rad_s: Vector3::zeros(),
                    thrust: 0.0,
                },
                true,
                [0.0; 4],
            ),
            Start::Hovering { altitude_m } => {
                if !(altitude_m.is_finite() && altitude_m > 0.0) {
                    return Err(SimError::StartAltitude(altitude_m));
                }
                state.position_ned_m.z = -altitude_m;
                motors.settle_at(&vehicle, vehicle.hover_thrust());
                let hold = TrajectorySetpoint::hold([0.0, 0.0, -altitude_m], 0.0);
                (
                    Setpoint::Trajectory(hold),
                    false,
                    [vehicle.hover_thrust(); 4],
                )
            }
        };
        let stream = |n| {
            let mut rng = ChaCha8Rng::seed_from_u64(config.seed);
            rng.set_stream(n);
            rng
        };
        Ok(Self {
            config,
            vehicle,
            dt_s,
            tick: 0,
            state,
            motors,
            motor_commands: commands,
            autopilot: Autopilot::new(config.controllers, physics_hz, setpoint),
            wind: Wind::new(config.wind, dt_s),
            wind_ned_m_s: Vector3::from(config.wind.steady_ned_m_s),
            wind_rng: stream(1),
            sensor_rng: stream(2),
            imu: ImuSample {
                gyro_rad_s: Vector3::zeros(),
                accel_m_s2: Vector3::new(0.0, 0.0, -STANDARD_GRAVITY_M_S2),
            },
            estimate: Estimate::exact(&state),
            estimator: EstimatorState::default(),
            specific_force_body_m_s2: Vector3::new(0.0, 0.0, -STANDARD_GRAVITY_M_S2),
            landed,
            disturbance: Wrench::default(),
            fault_efficiency: [1.0; 4],
            loaded,
        })
    }

    /// Advances one physics step.
    ///
    /// # Errors
    /// [`SimError::Diverged`] if the state stopped being finite; the state is left as it was
    /// before the step, so what was recorded up to here stays valid.
    pub fn step(&mut self) -> Result<(), SimError> {
        let due = self.autopilot.due(self.tick);
        if due.rate {
            self.imu = self.config.noise.imu(
                &self.state.rates_body_rad_s,
                &self.specific_force_body_m_s2,
                &mut self.sensor_rng,
            );
            self.estimate.rates_body_rad_s = self.imu.gyro_rad_s;
        }
        if due.attitude || due.position {
            self.estimate = self.config.noise.estimate(
                &self.state,
                &self.imu,
                self.time_s(),
                &mut self.estimator,
                &mut self.sensor_rng,
            );
        }
        if due.rate || due.attitude || due.position {
            self.motor_commands =
                self.autopilot
                    .run(due, &self.vehicle, &self.estimate, self.landed);
        }

        let t = self.time_s();
        let changes = self.config.changes;
        for (i, share) in changes.motor_efficiency(t).into_iter().enumerate() {
            self.motors
                .set_efficiency(i, share * self.fault_efficiency[i]);
        }
        self.wind
            .set_steady(changes.steady_wind_ned_m_s(t, self.config.wind.steady_ned_m_s));
        let rotor_speeds = self.motors.step(&self.vehicle, &self.motor_commands);
        self.wind_ned_m_s = self.wind.step(t, &mut self.wind_rng);
        let attitude = self.state.attitude_unit();
        let airspeed_body =
            self.state.velocity_body_m_s - attitude.inverse_transform_vector(&self.wind_ned_m_s);
        let mut wrench = self.motors.wrench(&self.vehicle);
        wrench.force_body_n += drag_body_n(&self.vehicle, &airspeed_body, &rotor_speeds)
            + self.disturbance.force_body_n;
        wrench.moment_body_nm += self.disturbance.moment_body_nm;
        let (body, shift) = self.body();
        // The forces act where they did; about the moved centre of gravity they turn the
        // body by the lever arm between the two.
        wrench.moment_body_nm -= shift.cross(&wrench.force_body_n);

        let mut next = body.step(&self.state, &wrench, self.dt_s, self.config.integrator);
        self.landed = self.ground_contact(&mut next, &wrench);
        if !next.is_finite() {
            return Err(SimError::Diverged { time_s: t });
        }
        self.specific_force_body_m_s2 = if self.landed {
            next.attitude_unit().inverse_transform_vector(&Vector3::new(
                0.0,
                0.0,
                -STANDARD_GRAVITY_M_S2,
            ))
        } else {
            wrench.force_body_n / body.mass_kg()
        };
        self.state = next;
        self.tick += 1;
        Ok(())
    }

    /// The ground is the plane D = 0. Nothing passes below it. While the rotors cannot
    /// carry the weight, the vehicle rests on its landing gear: level, still, and held by
    /// friction (it does not slide once it has touched down). Returns whether it is on the
    /// ground.
    fn ground_contact(&self, next: &mut RigidBodyState, wrench: &Wrench) -> bool {
        if next.position_ned_m.z < 0.0 {
            return false;
        }
        next.position_ned_m.z = 0.0;
        let attitude = next.attitude_unit();
        let lift_n = -(attitude * wrench.force_body_n).z;
        if lift_n < self.body().0.mass_kg() * STANDARD_GRAVITY_M_S2 {
            if self.landed {
                next.position_ned_m.x = self.state.position_ned_m.x;
                next.position_ned_m.y = self.state.position_ned_m.y;
            }
            let (_, _, yaw) = attitude.euler_angles();
            next.attitude = *UnitQuaternion::from_euler_angles(0.0, 0.0, yaw).quaternion();
            next.velocity_body_m_s = Vector3::zeros();
            next.rates_body_rad_s = Vector3::zeros();
        } else {
            let mut velocity_ned = attitude * next.velocity_body_m_s;
            velocity_ned.z = velocity_ned.z.min(0.0);
            next.velocity_body_m_s = attitude.inverse_transform_vector(&velocity_ned);
        }
        true
    }

    /// Steps for `seconds` of vehicle time (rounded to whole steps).
    ///
    /// # Errors
    /// As [`Sim::step`].
    pub fn run_for(&mut self, seconds: f64) -> Result<(), SimError> {
        let steps = (seconds / self.dt_s).round() as u64;
        (0..steps).try_for_each(|_| self.step())
    }

    /// Replaces the autopilot's setpoint.
    ///
    /// # Errors
    /// [`SetpointError`] for a non-finite or out-of-range setpoint; the previous one stays.
    pub fn set_setpoint(&mut self, setpoint: Setpoint) -> Result<(), SetpointError> {
        self.autopilot.set_setpoint(setpoint)
    }

    /// An external force and moment acting on the body from now on (fault injection).
    pub fn set_disturbance(&mut self, wrench: Wrench) {
        self.disturbance = wrench;
    }

    /// Scales the thrust (and drag torque) of rotor `index` (0-based) by `efficiency`,
    /// clamped to 0..=1: a damaged propeller or failing ESC.
    pub fn set_motor_efficiency(&mut self, index: usize, efficiency: f64) {
        if let Some(e) = self.fault_efficiency.get_mut(index) {
            *e = efficiency.clamp(0.0, 1.0);
        }
    }

    /// The body as it flies now (the payload's on board once picked up) and how far its
    /// centre of gravity has moved from the airframe's, body FRD \[m].
    pub fn body(&self) -> (RigidBody, Vector3<f64>) {
        match self.loaded {
            Some(loaded) if self.config.changes.payload_on(self.time_s()) => loaded,
            _ => (self.vehicle.body, Vector3::zeros()),
        }
    }

    /// Each rotor's thrust per command now, a share of its nominal: the scripted changes'
    /// and any injected failure's together.
    pub fn motor_efficiency(&self) -> [f64; 4] {
        let scripted = self.config.changes.motor_efficiency(self.time_s());
        std::array::from_fn(|i| scripted[i] * self.fault_efficiency[i])
    }

    /// What the autopilot commands each motor, normalised thrust 0..1.
    pub fn motor_commands(&self) -> [f64; 4] {
        self.motor_commands
    }

    /// Vehicle time since the start \[s].
    pub fn time_s(&self) -> f64 {
        self.tick as f64 * self.dt_s
    }

    /// Vehicle time since the start \[us], as `time_usec` on the wire.
    pub fn time_us(&self) -> u64 {
        self.tick * 1_000_000 / u64::from(self.config.physics_hz)
    }

    pub fn dt_s(&self) -> f64 {
        self.dt_s
    }

    pub fn config(&self) -> &SimConfig {
        &self.config
    }

    pub fn vehicle(&self) -> &Vehicle {
        &self.vehicle
    }

    /// The true state (what no real autopilot knows).
    pub fn truth(&self) -> &RigidBodyState {
        &self.state
    }

    /// What the autopilot's estimator believes.
    pub fn estimate(&self) -> &Estimate {
        &self.estimate
    }

    pub fn imu(&self) -> &ImuSample {
        &self.imu
    }

    pub fn landed(&self) -> bool {
        self.landed
    }

    pub fn motor_speeds_rad_s(&self) -> [f64; 4] {
        self.motors.speeds_rad_s()
    }

    /// Wind at the vehicle, NED [m/s].
    pub fn wind_ned_m_s(&self) -> Vector3<f64> {
        self.wind_ned_m_s
    }

    pub fn autopilot(&self) -> &Autopilot {
        &self.autopilot
    }
}

#[cfg(test)]
mod tests;
