//! What a message says about the vehicle: the decode step before the grid. A MAVLink
//! message (or a row of someone else's log) becomes [`Observation`]s in the paper's frames;
//! the resampler takes nothing else, so an importer never has to invent a message.

use crate::protocol::dialect::MavMessage;
use nalgebra::{Quaternion, UnitQuaternion, Vector3};

/// The action of the paper: body-rate setpoint [rad/s] and collective thrust (0..1).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Action {
    pub rates_rad_s: Vector3<f64>,
    pub thrust: f64,
}

/// Which carrier of a quantity the grid prefers when the autopilot streams several:
/// ATTITUDE_QUATERNION over ODOMETRY over ATTITUDE for attitude, LOCAL_POSITION_NED over
/// ODOMETRY for position. Mixing them would interleave two sample grids of one quantity.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Default)]
pub enum Rank {
    /// ATTITUDE (Euler angles).
    #[default]
    Fallback,
    /// ODOMETRY.
    Second,
    /// ATTITUDE_QUATERNION, LOCAL_POSITION_NED, or a log's own estimate.
    Best,
}

/// One reading of the vehicle at a time of its clock.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Observation {
    /// Attitude (body to NED) and body rates [rad/s].
    Attitude {
        time_s: f64,
        attitude: UnitQuaternion<f64>,
        rates_rad_s: Vector3<f64>,
        rank: Rank,
    },
    /// Attitude alone (a log whose attitude and rates are separate topics at their own
    /// rates, as PX4's vehicle_attitude and ArduPilot's ATT are).
    Orientation {
        time_s: f64,
        attitude: UnitQuaternion<f64>,
        rank: Rank,
    },
    /// Body rates alone [rad/s] (PX4's vehicle_angular_velocity, ArduPilot's RATE).
    Rates {
        time_s: f64,
        rates_rad_s: Vector3<f64>,
        rank: Rank,
    },
    /// Position \[m] and velocity [m/s], both NED.
    Position {
        time_s: f64,
        position_ned_m: Vector3<f64>,
        velocity_ned_m_s: Vector3<f64>,
        rank: Rank,
    },
    /// The body rates and thrust the autopilot applied (ATTITUDE_TARGET).
    Applied { time_s: f64, action: Action },
    /// The autopilot's own report of its clock (SYSTEM_TIME): nothing for the grid, but it
    /// goes back when the autopilot reboots.
    Clock { time_s: f64 },
    /// The first four actuator outputs (SERVO_OUTPUT_RAW: a quadrotor's motors), each as
    /// its share of the 1000-2000 us PWM range: nothing for the grid; the online
    /// identification tells a motor that works harder than the others from them.
    Motors { time_s: f64, outputs: [f64; 4] },
}

impl Observation {
    pub fn time_s(&self) -> f64 {
        match self {
            Self::Attitude { time_s, .. }
            | Self::Orientation { time_s, .. }
            | Self::Rates { time_s, .. }
            | Self::Position { time_s, .. }
            | Self::Applied { time_s, .. }
            | Self::Motors { time_s, .. }
            | Self::Clock { time_s } => *time_s,
        }
    }
}

fn ms(time_boot_ms: u32) -> f64 {
    f64::from(time_boot_ms) * 1e-3
}

/// The observations `message` carries (none for messages the grid does not use).
pub fn observe(message: &MavMessage) -> impl Iterator<Item = Observation> {
    let observations: [Option<Observation>; 2] = match message {
        MavMessage::ATTITUDE_QUATERNION(a) => [
            Some(Observation::Attitude {
                time_s: ms(a.time_boot_ms),
                attitude: UnitQuaternion::from_quaternion(Quaternion::new(
                    f64::from(a.q1),
                    f64::from(a.q2),
                    f64::from(a.q3),
                    f64::from(a.q4),
                )),
                rates_rad_s: Vector3::new(a.rollspeed, a.pitchspeed, a.yawspeed).cast(),
                rank: Rank::Best,
            }),
            None,
        ],
        MavMessage::ATTITUDE(a) => [
            Some(Observation::Attitude {
                time_s: ms(a.time_boot_ms),
                attitude: UnitQuaternion::from_euler_angles(
                    f64::from(a.roll),
                    f64::from(a.pitch),
                    f64::from(a.yaw),
                ),
                rates_rad_s: Vector3::new(a.rollspeed, a.pitchspeed, a.yawspeed).cast(),
                rank: Rank::Fallback,
            }),
            None,
        ],
        MavMessage::LOCAL_POSITION_NED(p) => [
            Some(Observation::Position {
                time_s: ms(p.time_boot_ms),
                position_ned_m: Vector3::new(p.x, p.y, p.z).cast(),
                velocity_ned_m_s: Vector3::new(p.vx, p.vy, p.vz).cast(),
                rank: Rank::Best,
            }),
            None,
        ],
        MavMessage::ODOMETRY(o) => {
            let time_s = o.time_usec as f64 * 1e-6;
            let [w, x, y, z] = o.q.map(f64::from);
            let attitude = UnitQuaternion::from_quaternion(Quaternion::new(w, x, y, z));
            [
                Some(Observation::Attitude {
                    time_s,
                    attitude,
                    rates_rad_s: Vector3::new(o.rollspeed, o.pitchspeed, o.yawspeed).cast(),
                    rank: Rank::Second,
                }),
                Some(Observation::Position {
                    time_s,
                    position_ned_m: Vector3::new(o.x, o.y, o.z).cast(),
                    // PX4 sends ODOMETRY velocity in the child (body) frame.
                    velocity_ned_m_s: attitude * Vector3::new(o.vx, o.vy, o.vz).cast(),
                    rank: Rank::Second,
                }),
            ]
        }
        MavMessage::ATTITUDE_TARGET(a) => [
            Some(Observation::Applied {
                time_s: ms(a.time_boot_ms),
                action: Action {
                    rates_rad_s: Vector3::new(a.body_roll_rate, a.body_pitch_rate, a.body_yaw_rate)
                        .cast(),
                    thrust: f64::from(a.thrust),
                },
            }),
            None,
        ],
        MavMessage::SYSTEM_TIME(t) => [
            Some(Observation::Clock {
                time_s: ms(t.time_boot_ms),
            }),
            None,
        ],
        // Port 0 carries outputs 1-8; an unused output reads 0 (or 65535 on ArduPilot).
        MavMessage::SERVO_OUTPUT_RAW(o) if o.port == 0 => {
            let pwm = [o.servo1_raw, o.servo2_raw, o.servo3_raw, o.servo4_raw];
            let outputs = pwm.map(|us| (f64::from(us) - 1000.0) / 1000.0);
            [
                outputs
                    .iter()
                    .all(|share| (0.0..=1.0).contains(share))
                    .then_some(Observation::Motors {
                        time_s: o.time_usec as f64 * 1e-6,
                        outputs,
                    }),
                None,
            ]
        }
        _ => [None, None],
    };
    observations.into_iter().flatten()
}
