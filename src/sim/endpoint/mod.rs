//! The built-in SITL's MAVLink face: speaks to the daemon, pymavlink scripts and ground
//! stations as PX4 (or, selectable, ArduCopter) does on the wire.
//!
//! [`Sitl`] is the pure protocol core: it takes decoded frames, advances the simulated
//! vehicle on its own clock and queues the messages to send. It refuses what the real
//! autopilot refuses and streams what it streams. [`server`] puts it on a transport; it
//! must never read a clock itself, so a seeded in-process run is deterministic.

mod behaviour;
mod commands;
pub mod faults;
pub mod navigation;
pub mod params;
pub mod pilot;
pub mod server;
mod setpoints;
pub mod telemetry;

pub use crate::protocol::{Flavour, Mode};
pub use faults::Faults;
pub use navigation::Home;

use crate::protocol::dialect::{MavMessage, MavSeverity, STATUSTEXT_DATA};
use mavlink::MavHeader;
use nalgebra::Vector3;

use crate::link::Frame;
use crate::sim::changes::Changes;
use crate::sim::{Sim, SimConfig, SimError};
use params::Params;
use setpoints::ExternalStream;
use telemetry::Streams;

/// How the SITL presents itself.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SitlConfig {
    pub sim: SimConfig,
    pub personality: Flavour,
    /// Our MAVLink system id. Default 1.
    pub system_id: u8,
    pub faults: Faults,
    /// Where the local frame's origin is on the Earth, for the GPS and global position.
    pub home: Home,
    /// The mode to boot in instead of the autopilot's default (ArduCopter's INITIAL_MODE):
    /// e.g. a vehicle left in GUIDED by a companion run that crashed.
    pub initial_mode: Option<Mode>,
    /// The fastest each capped stream goes \[Hz] (`telemetry::REAL_LOG_STREAMS` records like
    /// a real log); none by default.
    pub stream_caps: &'static [(u32, f64)],
}

impl Default for SitlConfig {
    fn default() -> Self {
        Self {
            sim: SimConfig::default(),
            personality: Flavour::Px4,
            system_id: 1,
            faults: Faults::default(),
            home: Home::default(),
            initial_mode: None,
            stream_caps: &[],
        }
    }
}

/// MAV_COMP_ID_AUTOPILOT1.
pub const AUTOPILOT_COMPONENT_ID: u8 = 1;

/// What the autopilot is doing within its mode.
#[derive(Debug, Clone, Copy, PartialEq)]
enum Task {
    /// On the ground, motors idle or stopped.
    Idle,
    /// Climbing to a hold at `target_ned_m` at the takeoff speed, from `from_ned_m`.
    Climb {
        from_ned_m: Vector3<f64>,
        target_ned_m: Vector3<f64>,
        started_s: f64,
    },
    /// Holding a position and heading.
    HoldAt {
        position_ned_m: Vector3<f64>,
        yaw_rad: f64,
    },
    /// Descending at the landing speed over a horizontal position.
    Descend { north_m: f64, east_m: f64 },
    /// Following setpoints from the companion computer.
    External,
    /// Stabilized on the pilot's sticks (a tilt for each stick), the pilot holding
    /// `altitude_m` (NED down) with the throttle, the heading from `yaw_rad`.
    Stabilized { yaw_rad: f64, down_m: f64 },
}

/// The simulated autopilot.
#[derive(Debug)]
pub struct Sitl {
    config: SitlConfig,
    sim: Sim,
    params: Params,
    streams: Streams,
    mode: Mode,
    armed: bool,
    task: Task,
    external: ExternalStream,
    /// When the attitude controller last had a setpoint of its own [ms since boot]: PX4
    /// stamps ATTITUDE_TARGET with it, so the stamp stands still while rates-only Offboard
    /// flies (streams/ATTITUDE_TARGET.hpp takes time_boot_ms from vehicle_attitude_setpoint
    /// and the rates from vehicle_rates_setpoint).
    attitude_setpoint_ms: u32,
    /// Home in the local frame, once the estimator has converged.
    home_ned_m: Option<Vector3<f64>>,
    /// When the vehicle last touched down (or was armed on the ground), for auto-disarm.
    on_ground_since_s: Option<f64>,
    outbox: Vec<MavMessage>,
    decode_errors: u64,
    next_behaviour_s: f64,
    /// A reboot was asked for; it happens at the next step, after the ACK has gone out.
    reboot_pending: bool,
    /// The reboot fault fires once.
    reboot_fault_fired: bool,
    /// While booting the autopilot says nothing and hears nothing.
    booting_until_s: Option<f64>,
    pilot: pilot::PilotState,
}

/// How often the autopilot's mode logic runs \[s] (PX4's commander and navigator).
const BEHAVIOUR_PERIOD_S: f64 = 0.02;
/// PX4 needs its estimator to converge before it arms.
const ESTIMATOR_INIT_S: f64 = 2.0;
/// How long a rebooting autopilot is silent \[s].
const BOOT_S: f64 = 1.0;

/// The mode the autopilot boots in: PX4 in Hold (AUTO.LOITER, as its SITL starts without
/// RC), ArduCopter in STABILIZE (mode 0, its default unless configured otherwise). The SITL
/// refuses to *enter* a manual mode without RC, but it can arm in STABILIZE on the ground
/// as ArduCopter does, and MAVSDK's ArduPilot takeoff switches to GUIDED itself.
fn boot_mode(config: &SitlConfig) -> Mode {
    config.initial_mode.unwrap_or(match config.personality {
        Flavour::Px4 => Mode::Hold,
        Flavour::Ardupilot => Mode::STABILIZE,
    })
}

impl Sitl {
    /// # Errors
    /// [`SimError`] for a bad vehicle configuration.
    pub fn new(mut config: SitlConfig) -> Result<Self, SimError> {
        // A faults file's vehicle changes are the simulation's.
        let scripted = config.faults.changes();
        if scripted != Changes::default() {
            config.sim.changes = scripted;
        }
        let sim = Sim::new(config.sim)?;
        Ok(Self {
            params: Params::new(config.personality),
            streams: Streams::new(config.personality, config.stream_caps),
            mode: boot_mode(&config),
            armed: false,
            task: Task::Idle,
            external: ExternalStream::default(),
            attitude_setpoint_ms: 0,
            home_ned_m: None,
            on_ground_since_s: None,
            outbox: Vec::new(),
            decode_errors: 0,
            next_behaviour_s: 0.0,
            reboot_pending: false,
            reboot_fault_fired: false,
            booting_until_s: None,
            pilot: pilot::PilotState::default(),
            sim,
            config,
        })
    }

    pub fn config(&self) -> &SitlConfig {
        &self.config
    }

    pub fn sim(&self) -> &Sim {
        &self.sim
    }

    pub fn mode(&self) -> Mode {
        self.mode
    }

    pub fn armed(&self) -> bool {
        self.armed
    }

    pub fn time_s(&self) -> f64 {
        self.sim.time_s()
    }

    /// Counts frames the link could not decode, for SYS_STATUS.errors_comm.
    pub fn count_decode_errors(&mut self, errors: u64) {
        self.decode_errors += errors;
    }

    /// The messages queued since the last call.
    pub fn take_outbox(&mut self) -> Vec<MavMessage> {
        std::mem::take(&mut self.outbox)
    }

    /// Handles one frame from the link. Frames addressed to another system are ignored.
    pub fn handle(&mut self, frame: &Frame) {
        use mavlink::Message;
        if self.booting() {
            return;
        }
        if frame
            .message
            .target_system_id()
            .is_some_and(|target| target != 0 && target != self.config.system_id)
        {
            return;
        }
        match &frame.message {
            MavMessage::COMMAND_LONG(c) => {
                let params = [
                    c.param1, c.param2, c.param3, c.param4, c.param5, c.param6, c.param7,
                ];
                self.command(c.command, params);
            }
            MavMessage::COMMAND_INT(c) => {
                let params = [
                    c.param1, c.param2, c.param3, c.param4, c.x as f32, c.y as f32, c.z,
                ];
                self.command(c.command, params);
            }
            // Deprecated, but pymavlink's set_mode() and many scripts still send it, and both
            // autopilots still honour it.
            #[allow(deprecated)]
            MavMessage::SET_MODE(m) => self.set_mode_message(m.custom_mode),
            MavMessage::SET_ATTITUDE_TARGET(sp) => self.attitude_target(sp),
            MavMessage::SET_POSITION_TARGET_LOCAL_NED(sp) => self.position_target(sp),
            MavMessage::PARAM_REQUEST_LIST(_) => {
                for index in 0..self.params.count() {
                    self.outbox.extend(self.params.value_message(index));
                }
            }
            MavMessage::PARAM_REQUEST_READ(r) => {
                let name = r.param_id.to_str().unwrap_or("").to_owned();
                let index = if r.param_index >= 0 {
                    Some(r.param_index as usize)
                } else {
                    self.params.index_of(&name)
                };
                match index.and_then(|i| self.params.value_message(i)) {
                    Some(message) => self.outbox.push(message),
                    None => self.status(
                        MavSeverity::MAV_SEVERITY_WARNING,
                        &format!("unknown parameter {name}"),
                    ),
                }
            }
            MavMessage::PARAM_SET(p) => {
                let name = p.param_id.to_str().unwrap_or("").to_owned();
                match self.params.set(&name, p.param_value) {
                    Ok(index) => self.outbox.extend(self.params.value_message(index)),
                    Err(error) => {
                        self.status(MavSeverity::MAV_SEVERITY_WARNING, &error.to_string())
                    }
                }
            }
            _ => {}
        }
    }

    /// Advances the vehicle by `seconds` (whole physics steps), running the mode logic and
    /// queueing the streams that fall due.
    ///
    /// # Errors
    /// [`SimError::Diverged`] if the simulation blew up.
    pub fn advance(&mut self, seconds: f64) -> Result<(), SimError> {
        let steps = (seconds / self.sim.dt_s()).round() as u64;
        for _ in 0..steps {
            if std::mem::take(&mut self.reboot_pending) {
                self.reboot();
            }
            if self.sim.time_s() >= self.next_behaviour_s {
                self.next_behaviour_s += BEHAVIOUR_PERIOD_S;
                self.apply_faults();
                self.behaviour();
            }
            self.sim.step()?;
            if self.booting() {
                continue;
            }
            for message_id in self.streams.due(self.sim.time_us()) {
                self.outbox.extend(self.telemetry(message_id));
            }
        }
        Ok(())
    }

    fn booting(&self) -> bool {
        self.booting_until_s
            .is_some_and(|until| self.sim.time_s() < until)
    }

    /// The autopilot restarts: its clock from zero, disarmed in its boot mode, streams at
    /// their defaults, parameters kept (they live in flash). The vehicle restarts on the
    /// ground: a reboot in the air is a crash, and the simulation does not model one.
    fn reboot(&mut self) {
        tracing::warn!(target: "sitl", at_s = self.sim.time_s(), "autopilot rebooting");
        self.sim = Sim::new(self.config.sim)
            .expect("the configuration was validated when the SITL started");
        self.mode = boot_mode(&self.config);
        self.armed = false;
        self.task = Task::Idle;
        self.external = ExternalStream::default();
        self.streams = Streams::new(self.config.personality, self.config.stream_caps);
        self.home_ned_m = None;
        self.attitude_setpoint_ms = 0;
        self.on_ground_since_s = None;
        self.next_behaviour_s = 0.0;
        self.outbox.clear();
        self.booting_until_s = Some(BOOT_S);
    }

    fn status(&mut self, severity: MavSeverity, text: &str) {
        tracing::info!(target: "sitl", "{text}");
        self.outbox.push(MavMessage::STATUSTEXT(STATUSTEXT_DATA {
            severity,
            text: text.into(),
        }));
    }
}

#[cfg(test)]
mod tests;

/// The header our frames carry.
pub fn header(system_id: u8, sequence: u8) -> MavHeader {
    MavHeader {
        system_id: u32::from(system_id),
        component_id: AUTOPILOT_COMPONENT_ID,
        sequence,
    }
}
