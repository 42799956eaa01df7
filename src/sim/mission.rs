//! The scripted demo flight: take off, hover, fly forward at cruise speed, hover, land,
//! with the tracking error of each phase measured against the true state.

use nalgebra::Vector3;

use super::control::{Setpoint, TrajectorySetpoint};
use super::{Sim, SimError};

/// A straight move with a trapezoidal speed profile (accelerate, cruise, decelerate), the
/// shape PX4's trajectory generator gives a position step.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Move {
    pub from_ned_m: Vector3<f64>,
    pub to_ned_m: Vector3<f64>,
    pub max_speed_m_s: f64,
    pub max_accel_m_s2: f64,
}

/// Position, velocity and acceleration on a reference trajectory.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Reference {
    pub position_ned_m: Vector3<f64>,
    pub velocity_ned_m_s: Vector3<f64>,
    pub acceleration_ned_m_s2: Vector3<f64>,
}

impl Move {
    /// (cruise speed actually reached, time spent accelerating, time cruising).
    fn profile(&self) -> (f64, f64, f64) {
        let distance = (self.to_ned_m - self.from_ned_m).norm();
        let speed = self
            .max_speed_m_s
            .min((distance * self.max_accel_m_s2).sqrt());
        let accel_time = speed / self.max_accel_m_s2;
        let cruise_time = (distance - speed * accel_time) / speed.max(f64::MIN_POSITIVE);
        (speed, accel_time, cruise_time.max(0.0))
    }

    pub fn duration_s(&self) -> f64 {
        let (_, accel_time, cruise_time) = self.profile();
        2.0 * accel_time + cruise_time
    }

    /// The reference `t_s` seconds after the move began (held at the end afterwards).
    pub fn sample(&self, t_s: f64) -> Reference {
        let delta = self.to_ned_m - self.from_ned_m;
        let distance = delta.norm();
        if distance == 0.0 {
            return Reference {
                position_ned_m: self.to_ned_m,
                velocity_ned_m_s: Vector3::zeros(),
                acceleration_ned_m_s2: Vector3::zeros(),
            };
        }
        let direction = delta / distance;
        let (speed, ta, tc) = self.profile();
        let a = self.max_accel_m_s2;
        let t = t_s.clamp(0.0, 2.0 * ta + tc);
        let (s, v, acc) = if t < ta {
            (0.5 * a * t * t, a * t, a)
        } else if t < ta + tc {
            (0.5 * speed * ta + speed * (t - ta), speed, 0.0)
        } else {
            let td = t - ta - tc;
            (
                0.5 * speed * ta + speed * tc + speed * td - 0.5 * a * td * td,
                speed - a * td,
                -a,
            )
        };
        let acc = if t_s >= 2.0 * ta + tc { 0.0 } else { acc };
        Reference {
            position_ned_m: self.from_ned_m + direction * s.min(distance),
            velocity_ned_m_s: direction * v.max(0.0),
            acceleration_ned_m_s2: direction * acc,
        }
    }
}

/// The demo flight's plan. Defaults: 5 m up at 1.5 m/s, 8 s hovers, 60 m forward at
/// 5 m/s, down at 0.7 m/s (PX4's `MPC_TKO_SPEED`, `MPC_LAND_SPEED`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DemoPlan {
    pub altitude_m: f64,
    pub climb_speed_m_s: f64,
    pub hover_s: f64,
    pub cruise_speed_m_s: f64,
    pub cruise_distance_m: f64,
    pub max_accel_m_s2: f64,
    pub land_speed_m_s: f64,
}

impl Default for DemoPlan {
    fn default() -> Self {
        Self {
            altitude_m: 5.0,
            climb_speed_m_s: 1.5,
            hover_s: 8.0,
            cruise_speed_m_s: 5.0,
            cruise_distance_m: 60.0,
            max_accel_m_s2: 2.0,
            land_speed_m_s: 0.7,
        }
    }
}

/// Tracking figures of one phase, against the true state.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct PhaseReport {
    pub name: &'static str,
    pub duration_s: f64,
    pub position_rms_m: f64,
    pub velocity_rms_m_s: f64,
    pub max_position_error_m: f64,
    pub peak_speed_m_s: f64,
}

#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct FlightReport {
    pub phases: Vec<PhaseReport>,
    pub flight_time_s: f64,
    pub landed: bool,
    pub landing_position_ned_m: [f64; 3],
}

#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum MissionError {
    #[error(transparent)]
    Sim(#[from] SimError),
    #[error("the vehicle did not touch down within {0:.0} s of starting to land")]
    DidNotLand(f64),
}

/// Accumulates squared errors over a phase.
#[derive(Default)]
struct Tracker {
    samples: usize,
    position_sq: f64,
    velocity_sq: f64,
    max_position: f64,
    peak_speed: f64,
}

impl Tracker {
    fn record(&mut self, position_error: Vector3<f64>, velocity_error: Vector3<f64>, speed: f64) {
        self.samples += 1;
        self.position_sq += position_error.norm_squared();
        self.velocity_sq += velocity_error.norm_squared();
        self.max_position = self.max_position.max(position_error.norm());
        self.peak_speed = self.peak_speed.max(speed);
    }

    fn report(&self, name: &'static str, duration_s: f64) -> PhaseReport {
        let n = self.samples.max(1) as f64;
        PhaseReport {
            name,
            duration_s,
            position_rms_m: (self.position_sq / n).sqrt(),
            velocity_rms_m_s: (self.velocity_sq / n).sqrt(),
            max_position_error_m: self.max_position,
            peak_speed_m_s: self.peak_speed,
        }
    }
}

/// Flies `plan` from the ground and reports each phase. The vehicle must start landed.
///
/// # Errors
/// [`MissionError`] if the simulation diverges or the vehicle does not land.
pub fn fly_demo(sim: &mut Sim, plan: &DemoPlan) -> Result<FlightReport, MissionError> {
    let rates = sim.config().controllers.loop_rates;
    let steps_per_update = u64::from(sim.config().physics_hz / rates.position_hz);
    let update_dt = steps_per_update as f64 * sim.dt_s();
    let up = Vector3::new(0.0, 0.0, -plan.altitude_m);
    let forward = up + Vector3::new(plan.cruise_distance_m, 0.0, 0.0);
    let legs = [
        (
            "takeoff",
            Move {
                from_ned_m: Vector3::zeros(),
                to_ned_m: up,
                max_speed_m_s: plan.climb_speed_m_s,
                max_accel_m_s2: plan.max_accel_m_s2,
            },
            1.0,
        ),
        (
            "hover",
            Move {
                from_ned_m: up,
                to_ned_m: up,
                max_speed_m_s: 1.0,
                max_accel_m_s2: 1.0,
            },
            plan.hover_s,
        ),
        (
            "forward",
            Move {
                from_ned_m: up,
                to_ned_m: forward,
                max_speed_m_s: plan.cruise_speed_m_s,
                max_accel_m_s2: plan.max_accel_m_s2,
            },
            0.0,
        ),
        (
            "hover",
            Move {
                from_ned_m: forward,
                to_ned_m: forward,
                max_speed_m_s: 1.0,
                max_accel_m_s2: 1.0,
            },
            plan.hover_s,
        ),
    ];
    let start = sim.time_s();
    let mut phases = Vec::new();
    let step_and_measure = |sim: &mut Sim,
                            tracker: &mut Tracker,
                            position_error: &dyn Fn(&Sim) -> Vector3<f64>,
                            velocity_sp: Vector3<f64>|
     -> Result<(), SimError> {
        for _ in 0..steps_per_update {
            sim.step()?;
        }
        let velocity = sim.truth().velocity_ned_m_s();
        tracker.record(position_error(sim), velocity - velocity_sp, velocity.norm());
        Ok(())
    };

    for (name, leg, extra_s) in legs {
        let duration = leg.duration_s() + extra_s;
        let mut tracker = Tracker::default();
        let updates = (duration / update_dt).ceil() as u64;
        for k in 0..updates {
            let reference = leg.sample(k as f64 * update_dt);
            sim.set_setpoint(Setpoint::Trajectory(TrajectorySetpoint {
                position_ned_m: reference.position_ned_m.map(Some).into(),
                velocity_ned_m_s: reference.velocity_ned_m_s.map(Some).into(),
                acceleration_ned_m_s2: reference.acceleration_ned_m_s2.into(),
                yaw_rad: 0.0,
            }))
            .expect("references of a validated plan are finite");
            let target = leg.sample((k + 1) as f64 * update_dt);
            step_and_measure(
                sim,
                &mut tracker,
                &|s: &Sim| s.truth().position_ned_m - target.position_ned_m,
                target.velocity_ned_m_s,
            )?;
        }
        phases.push(tracker.report(name, updates as f64 * update_dt));
    }

    // Land: hold the horizontal position, descend at the landing speed, and stop the
    // motors once the vehicle has been on the ground for a second (PX4 disarms after its
    // land detector has seen the ground for COM_DISARM_LAND).
    let land_sp = TrajectorySetpoint {
        position_ned_m: [Some(forward.x), Some(forward.y), None],
        velocity_ned_m_s: [None, None, Some(plan.land_speed_m_s)],
        acceleration_ned_m_s2: [0.0; 3],
        yaw_rad: 0.0,
    };
    sim.set_setpoint(Setpoint::Trajectory(land_sp))
        .expect("a finite landing setpoint");
    let timeout_s = plan.altitude_m / plan.land_speed_m_s + 15.0;
    let land_start = sim.time_s();
    let mut tracker = Tracker::default();
    let mut on_ground_s = 0.0;
    while on_ground_s < 1.0 {
        if sim.time_s() - land_start > timeout_s {
            return Err(MissionError::DidNotLand(timeout_s));
        }
        let descending = Vector3::new(
            0.0,
            0.0,
            if sim.landed() {
                0.0
            } else {
                plan.land_speed_m_s
            },
        );
        step_and_measure(
            sim,
            &mut tracker,
            &|s: &Sim| {
                let p = s.truth().position_ned_m;
                Vector3::new(p.x - forward.x, p.y - forward.y, 0.0)
            },
            descending,
        )?;
        on_ground_s = if sim.landed() {
            on_ground_s + update_dt
        } else {
            0.0
        };
    }
    sim.set_setpoint(Setpoint::Rates {
        rates_rad_s: Vector3::zeros(),
        thrust: 0.0,
    })
    .expect("zero thrust is valid");
    phases.push(tracker.report("land", sim.time_s() - land_start));
    sim.run_for(1.0)?;

    Ok(FlightReport {
        phases,
        flight_time_s: sim.time_s() - start,
        landed: sim.landed(),
        landing_position_ned_m: sim.truth().position_ned_m.into(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn move_profile_starts_and_ends_at_rest_and_covers_the_distance() {
        let m = Move {
            from_ned_m: Vector3::zeros(),
            to_ned_m: Vector3::new(60.0, 0.0, 0.0),
            max_speed_m_s: 5.0,
            max_accel_m_s2: 2.0,
        };
        assert!(
            (m.duration_s() - (12.0 + 2.5)).abs() < 1e-12,
            "{}",
            m.duration_s()
        );
        assert_eq!(m.sample(0.0).velocity_ned_m_s.norm(), 0.0);
        assert!((m.sample(7.0).velocity_ned_m_s.x - 5.0).abs() < 1e-12);
        let end = m.sample(m.duration_s());
        assert!((end.position_ned_m.x - 60.0).abs() < 1e-9 && end.velocity_ned_m_s.norm() < 1e-9);
    }

    #[test]
    fn short_move_never_reaches_cruise_speed() {
        let m = Move {
            from_ned_m: Vector3::zeros(),
            to_ned_m: Vector3::new(0.0, 0.0, -1.0),
            max_speed_m_s: 5.0,
            max_accel_m_s2: 1.0,
        };
        let peak = (0..100)
            .map(|i| m.sample(i as f64 * 0.05).velocity_ned_m_s.norm())
            .fold(0.0, f64::max);
        assert!(peak <= 1.0 + 1e-9, "{peak}");
    }
}
