//! What the SITL streams: the message-interval table and the messages built from the
//! simulated vehicle, on the vehicle's clock.

use crate::protocol::dialect::*;
use nalgebra::Vector3;

use super::Sitl;
use crate::protocol::Flavour;

/// Message ids the SITL can stream or send on request, from the mavlink crate's own
/// message definitions (`MessageData::ID`).
pub mod id {
    use crate::protocol::dialect::*;
    use mavlink::MessageData;

    pub const HEARTBEAT: u32 = HEARTBEAT_DATA::ID;
    pub const SYS_STATUS: u32 = SYS_STATUS_DATA::ID;
    pub const SYSTEM_TIME: u32 = SYSTEM_TIME_DATA::ID;
    pub const ATTITUDE: u32 = ATTITUDE_DATA::ID;
    pub const ATTITUDE_QUATERNION: u32 = ATTITUDE_QUATERNION_DATA::ID;
    pub const LOCAL_POSITION_NED: u32 = LOCAL_POSITION_NED_DATA::ID;
    pub const ATTITUDE_TARGET: u32 = ATTITUDE_TARGET_DATA::ID;
    pub const HIGHRES_IMU: u32 = HIGHRES_IMU_DATA::ID;
    pub const AUTOPILOT_VERSION: u32 = AUTOPILOT_VERSION_DATA::ID;
    pub const EXTENDED_SYS_STATE: u32 = EXTENDED_SYS_STATE_DATA::ID;
    pub const ODOMETRY: u32 = ODOMETRY_DATA::ID;
    pub const RC_CHANNELS: u32 = RC_CHANNELS_DATA::ID;
    pub const GPS_RAW_INT: u32 = GPS_RAW_INT_DATA::ID;
    pub const GLOBAL_POSITION_INT: u32 = GLOBAL_POSITION_INT_DATA::ID;
    pub const HOME_POSITION: u32 = HOME_POSITION_DATA::ID;
    pub const SERVO_OUTPUT_RAW: u32 = SERVO_OUTPUT_RAW_DATA::ID;
}

pub(super) const STREAMABLE: [u32; 15] = [
    id::HEARTBEAT,
    id::SYS_STATUS,
    id::SYSTEM_TIME,
    id::ATTITUDE,
    id::ATTITUDE_QUATERNION,
    id::LOCAL_POSITION_NED,
    id::ATTITUDE_TARGET,
    id::HIGHRES_IMU,
    id::EXTENDED_SYS_STATE,
    id::ODOMETRY,
    id::RC_CHANNELS,
    id::GPS_RAW_INT,
    id::GLOBAL_POSITION_INT,
    id::HOME_POSITION,
    id::SERVO_OUTPUT_RAW,
];

/// Default rates [Hz]: PX4's onboard-link set, and ArduCopter's modest SRn_ defaults
/// (messages PX4 streams and ArduCopter does not are off until requested).
fn default_rate_hz(personality: Flavour, message_id: u32) -> f64 {
    match (personality, message_id) {
        (_, id::HEARTBEAT) => 1.0,
        // Sent only while a (scripted) pilot's transmitter is linked.
        (_, id::RC_CHANNELS) => 10.0,
        (Flavour::Px4, id::SYS_STATUS | id::SYSTEM_TIME | id::EXTENDED_SYS_STATE) => 1.0,
        (
            Flavour::Px4,
            id::ATTITUDE | id::ATTITUDE_QUATERNION | id::ATTITUDE_TARGET | id::HIGHRES_IMU,
        ) => 50.0,
        (Flavour::Px4, id::LOCAL_POSITION_NED | id::ODOMETRY) => 30.0,
        (Flavour::Px4, id::GPS_RAW_INT) => 5.0,
        (Flavour::Px4, id::GLOBAL_POSITION_INT) => 10.0,
        (Flavour::Px4, id::HOME_POSITION) => 0.5,
        // SERVO_OUTPUT_RAW goes out on request: PX4's onboard set and SR0_RC_CHAN leave it
        // slow or off.
        // SR0_POSITION and SR0_EXT_STAT; HOME_POSITION goes out when home is set and on
        // request.
        (Flavour::Ardupilot, id::GLOBAL_POSITION_INT) => 4.0,
        (Flavour::Ardupilot, id::GPS_RAW_INT) => 2.0,
        (Flavour::Ardupilot, id::SYS_STATUS | id::EXTENDED_SYS_STATE) => 2.0,
        (Flavour::Ardupilot, id::ATTITUDE) => 10.0,
        (Flavour::Ardupilot, id::LOCAL_POSITION_NED) => 4.0,
        _ => 0.0,
    }
}

/// The fastest each stream goes in a real flight log's recording (`sim --sensors
/// real-log`), as PX4's logger writes them: position 10 Hz, attitude 20 Hz; the rate
/// setpoints and the IMU stay fast.
pub const REAL_LOG_STREAMS: [(u32, f64); 4] = [
    (id::LOCAL_POSITION_NED, 10.0),
    (id::ODOMETRY, 10.0),
    (id::ATTITUDE, 20.0),
    (id::ATTITUDE_QUATERNION, 20.0),
];

#[derive(Debug, Clone, Copy, PartialEq)]
struct Stream {
    message_id: u32,
    /// 0 = off.
    interval_us: u64,
    next_us: u64,
}

/// The stream table, as SET_MESSAGE_INTERVAL changes it.
#[derive(Debug, Clone, PartialEq)]
pub struct Streams {
    personality: Flavour,
    entries: Vec<Stream>,
    /// The fastest rate \[Hz] of the streams that have one, whatever is asked for.
    caps: &'static [(u32, f64)],
}

/// The shortest interval a stream can be set to \[us].
const MIN_INTERVAL_US: u64 = 1000;

fn interval_for(rate_hz: f64) -> u64 {
    if rate_hz > 0.0 {
        (1e6 / rate_hz).round() as u64
    } else {
        0
    }
}

impl Streams {
    /// The streams of `personality`, none faster than its cap in `caps`.
    pub fn new(personality: Flavour, caps: &'static [(u32, f64)]) -> Self {
        let mut streams = Self {
            personality,
            entries: Vec::new(),
            caps,
        };
        streams.entries = STREAMABLE
            .iter()
            .map(|&message_id| Stream {
                message_id,
                interval_us: streams.capped(
                    message_id,
                    interval_for(default_rate_hz(personality, message_id)),
                ),
                next_us: 0,
            })
            .collect();
        streams
    }

    /// `interval_us` of `message_id`, no shorter than its cap allows (0, off, stays off).
    fn capped(&self, message_id: u32, interval_us: u64) -> u64 {
        match self.caps.iter().find(|(id, _)| *id == message_id) {
            Some((_, hz)) if interval_us > 0 => interval_us.max(interval_for(*hz)),
            _ => interval_us,
        }
    }

    /// Applies MAV_CMD_SET_MESSAGE_INTERVAL: `interval_us` -1 stops the stream, 0 restores the
    /// default, anything else is the new interval. Returns false for a message that cannot
    /// be streamed.
    pub fn set_interval(&mut self, message_id: u32, interval_us: f32, now_us: u64) -> bool {
        let interval_us = match interval_us {
            v if v < 0.0 => 0,
            0.0 => interval_for(default_rate_hz(self.personality, message_id)),
            // As fast as the vehicle's 1 kHz loop, no faster: 1 us would be a 1 MHz stream.
            v => (v as u64).max(MIN_INTERVAL_US),
        };
        let interval_us = self.capped(message_id, interval_us);
        let Some(stream) = self.entries.iter_mut().find(|s| s.message_id == message_id) else {
            return false;
        };
        stream.interval_us = interval_us;
        stream.next_us = now_us;
        true
    }

    /// The interval as MESSAGE_INTERVAL reports it (-1 off, 0 unsupported).
    pub fn reported_interval_us(&self, message_id: u32) -> i32 {
        match self.entries.iter().find(|s| s.message_id == message_id) {
            Some(s) if s.interval_us > 0 => s.interval_us.min(i32::MAX as u64) as i32,
            Some(_) => -1,
            None => 0,
        }
    }

    /// The streams due at `now_us`, each rescheduled.
    pub fn due(&mut self, now_us: u64) -> Vec<u32> {
        let mut due = Vec::new();
        for stream in self.entries.iter_mut().filter(|s| s.interval_us > 0) {
            if now_us >= stream.next_us {
                due.push(stream.message_id);
                // Stay on the grid; after a long stall, restart from now instead of bursting.
                stream.next_us = (stream.next_us + stream.interval_us).max(now_us);
            }
        }
        due
    }
}

/// The firmware version the SITL claims, encoded as AUTOPILOT_VERSION wants it (major,
/// minor, patch, then FIRMWARE_VERSION_TYPE_OFFICIAL = 255): the releases whose behaviour it
/// follows, PX4 v1.15.0 and ArduCopter 4.5.0. QGroundControl and MAVSDK read it to pick
/// feature paths; 0 reads as "unknown, very old".
fn software_version(personality: Flavour) -> u32 {
    let (major, minor, patch) = match personality {
        Flavour::Px4 => (1, 15, 0),
        Flavour::Ardupilot => (4, 5, 0),
    };
    (major << 24) | (minor << 16) | (patch << 8) | 255
}

fn f32s(v: &Vector3<f64>) -> [f32; 3] {
    [v.x as f32, v.y as f32, v.z as f32]
}

impl Sitl {
    pub(super) fn time_boot_ms(&self) -> u32 {
        (self.sim.time_us() / 1000) as u32
    }

    /// Builds message `message_id` from the present state, if the SITL knows it.
    pub(super) fn telemetry(&self, message_id: u32) -> Option<MavMessage> {
        let estimate = self.sim.estimate();
        let time_boot_ms = self.time_boot_ms();
        let rates = f32s(&estimate.rates_body_rad_s);
        let q = estimate.attitude.quaternion();
        let q_wxyz = [q.w as f32, q.i as f32, q.j as f32, q.k as f32];
        Some(match message_id {
            id::HEARTBEAT => self.heartbeat(),
            id::RC_CHANNELS => return self.rc_channels(),
            id::GPS_RAW_INT => self.gps_raw_int(),
            id::GLOBAL_POSITION_INT => return self.global_position_int(),
            id::HOME_POSITION => return self.home_position(),
            id::SYS_STATUS => {
                let [present, enabled, health] = self.sensors();
                MavMessage::SYS_STATUS(SYS_STATUS_DATA {
                    onboard_control_sensors_present: present,
                    onboard_control_sensors_enabled: enabled,
                    onboard_control_sensors_health: health,
                    load: 200,
                    voltage_battery: 16_200,
                    current_battery: 1_000,
                    battery_remaining: 100,
                    errors_comm: self.decode_errors.min(u64::from(u16::MAX)) as u16,
                    ..Default::default()
                })
            }
            id::SYSTEM_TIME => MavMessage::SYSTEM_TIME(SYSTEM_TIME_DATA {
                time_unix_usec: 0,
                time_boot_ms,
            }),
            id::ATTITUDE => {
                let (roll, pitch, yaw) = estimate.attitude.euler_angles();
                MavMessage::ATTITUDE(ATTITUDE_DATA {
                    time_boot_ms,
                    roll: roll as f32,
                    pitch: pitch as f32,
                    yaw: yaw as f32,
                    rollspeed: rates[0],
                    pitchspeed: rates[1],
                    yawspeed: rates[2],
                })
            }
            id::ATTITUDE_QUATERNION => MavMessage::ATTITUDE_QUATERNION(ATTITUDE_QUATERNION_DATA {
                time_boot_ms,
                q1: q_wxyz[0],
                q2: q_wxyz[1],
                q3: q_wxyz[2],
                q4: q_wxyz[3],
                rollspeed: rates[0],
                pitchspeed: rates[1],
                yawspeed: rates[2],
            }),
            id::LOCAL_POSITION_NED => {
                let [x, y, z] = f32s(&estimate.position_ned_m);
                let [vx, vy, vz] = f32s(&estimate.velocity_ned_m_s);
                MavMessage::LOCAL_POSITION_NED(LOCAL_POSITION_NED_DATA {
                    time_boot_ms,
                    x,
                    y,
                    z,
                    vx,
                    vy,
                    vz,
                })
            }
            id::ATTITUDE_TARGET => {
                let (rates_sp, thrust) = self.sim.autopilot().rate_target();
                let [p, q_rate, r] = f32s(&rates_sp);
                let target = *self.sim.autopilot().attitude_target().quaternion();
                MavMessage::ATTITUDE_TARGET(ATTITUDE_TARGET_DATA {
                    time_boot_ms: match self.config.personality {
                        Flavour::Px4 => self.attitude_setpoint_ms,
                        Flavour::Ardupilot => time_boot_ms,
                    },
                    q: [
                        target.w as f32,
                        target.i as f32,
                        target.j as f32,
                        target.k as f32,
                    ],
                    body_roll_rate: p,
                    body_pitch_rate: q_rate,
                    body_yaw_rate: r,
                    thrust: thrust as f32,
                    type_mask: AttitudeTargetTypemask::empty(),
                })
            }
            id::SERVO_OUTPUT_RAW => {
                // The mixer's motor commands as PWM on the 1000-2000 us range.
                let [m1, m2, m3, m4] = self
                    .sim
                    .motor_commands()
                    .map(|command| (1000.0 + 1000.0 * command.clamp(0.0, 1.0)).round() as u16);
                MavMessage::SERVO_OUTPUT_RAW(SERVO_OUTPUT_RAW_DATA {
                    time_usec: self.sim.time_us() as u32,
                    servo1_raw: m1,
                    servo2_raw: m2,
                    servo3_raw: m3,
                    servo4_raw: m4,
                    ..Default::default()
                })
            }
            id::HIGHRES_IMU => {
                let imu = self.sim.imu();
                let [xacc, yacc, zacc] = f32s(&imu.accel_m_s2);
                let [xgyro, ygyro, zgyro] = f32s(&imu.gyro_rad_s);
                MavMessage::HIGHRES_IMU(HIGHRES_IMU_DATA {
                    time_usec: self.sim.time_us(),
                    xacc,
                    yacc,
                    zacc,
                    xgyro,
                    ygyro,
                    zgyro,
                    abs_pressure: 1013.25,
                    temperature: 25.0,
                    fields_updated: HighresImuUpdatedFlags::from_bits_truncate(0x3F),
                    ..Default::default()
                })
            }
            id::EXTENDED_SYS_STATE => MavMessage::EXTENDED_SYS_STATE(EXTENDED_SYS_STATE_DATA {
                vtol_state: MavVtolState::MAV_VTOL_STATE_UNDEFINED,
                landed_state: self.landed_state(),
            }),
            id::ODOMETRY => {
                let [x, y, z] = f32s(&estimate.position_ned_m);
                let velocity_body = estimate
                    .attitude
                    .inverse_transform_vector(&estimate.velocity_ned_m_s);
                let [vx, vy, vz] = f32s(&velocity_body);
                let mut unknown = [0.0f32; 21];
                unknown[0] = f32::NAN;
                MavMessage::ODOMETRY(ODOMETRY_DATA {
                    time_usec: self.sim.time_us(),
                    x,
                    y,
                    z,
                    q: q_wxyz,
                    vx,
                    vy,
                    vz,
                    rollspeed: rates[0],
                    pitchspeed: rates[1],
                    yawspeed: rates[2],
                    pose_covariance: unknown,
                    velocity_covariance: unknown,
                    frame_id: MavFrame::MAV_FRAME_LOCAL_NED,
                    child_frame_id: MavFrame::MAV_FRAME_BODY_FRD,
                })
            }
            id::AUTOPILOT_VERSION => {
                let encoding = match self.config.personality {
                    Flavour::Px4 => {
                        MavProtocolCapability::MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE
                    }
                    Flavour::Ardupilot => {
                        MavProtocolCapability::MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_C_CAST
                    }
                };
                MavMessage::AUTOPILOT_VERSION(AUTOPILOT_VERSION_DATA {
                    capabilities: encoding
                        | MavProtocolCapability::MAV_PROTOCOL_CAPABILITY_MAVLINK2
                        | MavProtocolCapability::MAV_PROTOCOL_CAPABILITY_COMMAND_INT
                        | MavProtocolCapability::MAV_PROTOCOL_CAPABILITY_SET_ATTITUDE_TARGET
                        | MavProtocolCapability::MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED,
                    uid: 0xFA1C_0000 + u64::from(self.config.system_id),
                    flight_sw_version: software_version(self.config.personality),
                    middleware_sw_version: software_version(self.config.personality),
                    vendor_id: 0xFA1C,
                    product_id: 1,
                    flight_custom_version: *b"falcon\0\0",
                    ..Default::default()
                })
            }
            _ => return None,
        })
    }

    pub(super) fn heartbeat(&self) -> MavMessage {
        let mut base_mode = MavModeFlag::MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
            | MavModeFlag::MAV_MODE_FLAG_STABILIZE_ENABLED;
        if self.armed {
            base_mode |= MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED;
        }
        if self.mode.follows_external_setpoints()
            || matches!(
                self.mode,
                super::Mode::Hold
                    | super::Mode::Takeoff
                    | super::Mode::Land
                    | super::Mode::ReturnToLaunch
            )
        {
            base_mode |= MavModeFlag::MAV_MODE_FLAG_GUIDED_ENABLED;
        }
        MavMessage::HEARTBEAT(HEARTBEAT_DATA {
            custom_mode: self.config.personality.custom_mode(self.mode).unwrap_or(0),
            mavtype: MavType::MAV_TYPE_QUADROTOR,
            autopilot: match self.config.personality {
                Flavour::Px4 => MavAutopilot::MAV_AUTOPILOT_PX4,
                Flavour::Ardupilot => MavAutopilot::MAV_AUTOPILOT_ARDUPILOTMEGA,
            },
            base_mode,
            system_status: if self.armed {
                MavState::MAV_STATE_ACTIVE
            } else {
                MavState::MAV_STATE_STANDBY
            },
            mavlink_version: 3,
        })
    }
}

#[cfg(test)]
mod tests;
