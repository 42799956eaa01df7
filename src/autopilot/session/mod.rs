//! A session with one autopilot over a [`Link`]: identify it, configure its streams, and
//! run the flavour's procedures (arm, take off, enter and leave offboard) with ACKs,
//! retries, timeouts and confirmation from the heartbeat, while telemetry keeps flowing
//! into the model grid and an approved setpoint stream keeps going out.

use std::collections::HashMap;
use std::time::Duration;

use crate::protocol::dialect::{
    MavMessage, MavSeverity, NAMED_VALUE_FLOAT_DATA, PARAM_VALUE_DATA, STATUSTEXT_DATA,
};
use tokio::time::Instant;

mod inbound;
mod procedures;
mod requests;

use super::command::{CommandError, CommandTracker};
use super::{IdentifyError, Mode, VehicleStatus};

use crate::link::{Link, LinkError};
use crate::protocol::{AUTOPILOT_COMPONENT_ID, ComponentId, SystemId};
use crate::safety::Approved;
use crate::telemetry::{Intake, Resampler, Sample};

/// How long a wait for the vehicle may take, on the wall clock.
const CONFIRM_TIMEOUT: Duration = Duration::from_secs(5);
const PUMP_WAIT: Duration = Duration::from_millis(20);
/// No heartbeat from the autopilot for this long means the link is down.
pub const HEARTBEAT_LOSS: Duration = Duration::from_secs(3);
/// Setpoint stream rate on the vehicle clock \[Hz].
pub const STREAM_HZ: f64 = 50.0;
/// Rate at which the streams behind the model grid are requested \[Hz].
pub const TELEMETRY_HZ: f64 = 50.0;
const ATTITUDE_QUATERNION: u32 =
    <crate::protocol::dialect::ATTITUDE_QUATERNION_DATA as mavlink::MessageData>::ID;
const LOCAL_POSITION_NED: u32 =
    <crate::protocol::dialect::LOCAL_POSITION_NED_DATA as mavlink::MessageData>::ID;
const ATTITUDE_TARGET: u32 =
    <crate::protocol::dialect::ATTITUDE_TARGET_DATA as mavlink::MessageData>::ID;

/// What the daemon tells a ground station as itself, besides STATUSTEXT
/// ([`Session::announce`]): a closed set, so that nothing else reaches the link through
/// the session. Setpoints go through [`Session::stream`] (approved ones only), requests to
/// the autopilot through the session's procedures.
#[derive(Debug, Clone, PartialEq)]
pub enum Report {
    /// A parameter's value: the answer to PARAM_REQUEST_LIST/READ or the echo of PARAM_SET.
    ParamValue(PARAM_VALUE_DATA),
    /// A figure for the ground station's graphs.
    NamedValue(NAMED_VALUE_FLOAT_DATA),
}

/// Frames the link's signing refused while waiting for an autopilot: a vehicle that was
/// heard, but not believed.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Refused {
    pub unsigned: u64,
    pub bad_signature: u64,
    /// The system and component the newest came from.
    pub from: (u32, u32),
}

impl Refused {
    /// What `stats` counts, if anything was refused.
    pub fn of(stats: &crate::link::LinkStats) -> Option<Self> {
        Some(Self {
            unsigned: stats.unsigned_dropped,
            bad_signature: stats.bad_signature_dropped,
            from: stats.dropped_from?,
        })
    }
}

impl std::fmt::Display for Refused {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let (system, component) = self.from;
        write!(
            f,
            "signing (link.signing_key_file) refused every frame heard, the newest from \
             system {system} component {component}: {} unsigned, {} signed with another key \
             or a stale timestamp; give the autopilot the same key (a ground station sends \
             it with SETUP_SIGNING: MAVProxy's `signing setup`), or leave signing_key_file \
             empty",
            self.unsigned, self.bad_signature
        )
    }
}

/// Why a procedure failed.
#[derive(Debug, thiserror::Error)]
pub enum SessionError {
    #[error(transparent)]
    Link(#[from] LinkError),
    #[error(transparent)]
    Command(#[from] CommandError),
    #[error(
        "no heartbeat from an autopilot within {waited:?}{}{}",
        heard.as_ref().map(|h| format!(" (heard only {h})")).unwrap_or_default(),
        match refused {
            Some(refused) => format!(": {refused}"),
            None => ": check the address, the baud rate and that the autopilot streams on this port".to_owned(),
        }
    )]
    NoAutopilot {
        waited: Duration,
        /// The last heartbeat heard that was not one we fly, if any.
        heard: Option<IdentifyError>,
        /// What signing refused meanwhile, and what to do ([`Refused`]).
        refused: Option<Refused>,
    },
    #[error(transparent)]
    Identify(#[from] IdentifyError),
    #[error(
        "the autopilot acknowledged {wanted} but its heartbeat still says {actual} after {timeout:?}"
    )]
    NotConfirmed {
        wanted: &'static str,
        actual: &'static str,
        timeout: Duration,
    },
    #[error("{0} has no number in this autopilot's mode table")]
    NoSuchMode(Mode),
    #[error(
        "parameter {0} did not come back from the autopilot; is the name right for this firmware?"
    )]
    ParamUnavailable(String),
    #[error(
        "ArduCopter reads SET_ATTITUDE_TARGET thrust as a climb rate unless GUID_OPTIONS has bit 3 (8) set; it is {0}. Set GUID_OPTIONS to include 8 (e.g. `param set GUID_OPTIONS 8`) and try again"
    )]
    GuidedThrustIsClimbRate(u32),
    #[error("offboard control needs a setpoint stream: start one before entering {0}")]
    NoStream(Mode),
    #[error("did not reach {wanted_m:.1} m within {timeout_s:.0} s (at {actual_m:.1} m)")]
    ClimbTimeout {
        wanted_m: f64,
        actual_m: f64,
        timeout_s: f64,
    },
}

/// The autopilot as this session sees it.
#[derive(Debug)]
pub struct Session {
    link: Link,
    status: Option<VehicleStatus>,
    last_heartbeat: Option<Instant>,
    /// The last heartbeat heard from something we do not fly (a GCS, another autopilot
    /// type), so that "no autopilot" can say what was there instead.
    heard_other: Option<IdentifyError>,
    /// The system id configured for the vehicle (`link.system_id`: a companion shares its
    /// autopilot's), which [`Session::identify`] looks for first.
    configured_system: SystemId,
    /// Every autopilot heard, by system id.
    autopilots: std::collections::BTreeMap<SystemId, VehicleStatus>,
    tracker: CommandTracker,
    intake: Intake,
    params: HashMap<String, f32>,
    intervals: Vec<(u32, f64)>,
    stream: Option<Approved>,
    last_setpoint_ms: Option<u32>,
    statustexts: Vec<String>,
    /// The result of the pending command, once its ACK has come.
    command_result: Option<Result<(), CommandError>>,
    /// Origin of the vehicle-clock instants used in lockstep.
    epoch: Instant,
    /// Record how long each telemetry batch took to turn into a setpoint on the wire.
    measure_turnaround: bool,
    turnarounds: Vec<Duration>,
    /// A ground station's parameter requests to us, waiting for the app.
    ground_requests: Vec<(SystemId, ComponentId, MavMessage)>,
    /// Roll, pitch, throttle, yaw of the newest RC_CHANNELS \[µs], where the autopilot sends it.
    rc_sticks: Option<[u16; 4]>,
    /// Counts pumps: what a watchdog reads to know the loop is turning.
    pumps: std::sync::Arc<std::sync::atomic::AtomicU64>,
}

impl Session {
    /// A session on `link`, its telemetry resampled onto the model grid.
    pub fn new(link: Link) -> Self {
        let configured_system = link.own_ids().0;
        Self {
            link,
            status: None,
            last_heartbeat: None,
            heard_other: None,
            configured_system,
            autopilots: std::collections::BTreeMap::new(),
            tracker: CommandTracker::default(),
            intake: Intake::new(),
            params: HashMap::new(),
            intervals: Vec::new(),
            stream: None,
            last_setpoint_ms: None,
            statustexts: Vec::new(),
            command_result: None,
            epoch: Instant::now(),
            measure_turnaround: false,
            turnarounds: Vec::new(),
            pumps: std::sync::Arc::default(),
            ground_requests: Vec::new(),
            rc_sticks: None,
        }
    }

    /// Parameter requests from a ground station to this daemon since the last call, with
    /// who sent them.
    pub fn take_ground_requests(&mut self) -> Vec<(SystemId, ComponentId, MavMessage)> {
        std::mem::take(&mut self.ground_requests)
    }

    /// Sends `report` as this daemon's component.
    ///
    /// # Errors
    /// [`SessionError::Link`] if the link refuses it.
    pub fn report(&mut self, report: Report) -> Result<(), SessionError> {
        self.link.send(&match report {
            Report::ParamValue(value) => MavMessage::PARAM_VALUE(value),
            Report::NamedValue(value) => MavMessage::NAMED_VALUE_FLOAT(value),
        })?;
        Ok(())
    }

    /// A counter that goes up with every pump of this session (for a watchdog).
    pub fn liveness(&self) -> std::sync::Arc<std::sync::atomic::AtomicU64> {
        self.pumps.clone()
    }

    pub fn status(&self) -> Option<&VehicleStatus> {
        self.status.as_ref()
    }

    pub fn link(&self) -> &Link {
        &self.link
    }

    pub fn resampler(&self) -> &Resampler {
        self.intake.resampler()
    }

    /// The newest grid sample.
    pub fn latest(&self) -> Option<&Sample> {
        self.intake.latest()
    }

    /// The vehicle as the newest telemetry shows it, uninterpolated (what safety and control
    /// act on; the grid sample lags it).
    pub fn freshest(&self) -> Option<&Sample> {
        self.intake.freshest()
    }

    /// The newest motor outputs (SERVO_OUTPUT_RAW), while the autopilot sends them.
    pub fn motor_outputs(&self) -> Option<[f64; 4]> {
        self.intake.motor_outputs()
    }

    /// Keep every grid sample from now on (for recording and tests).
    pub fn keep_samples(&mut self, keep: bool) {
        self.intake.keep_samples(keep);
    }

    pub fn take_samples(&mut self) -> Vec<Sample> {
        self.intake.take_samples()
    }

    /// Keeps reading a socket or serial link until `work` (running elsewhere) is finished,
    /// then gives its result. After the hand-back nothing else reads the link, and an
    /// unread link fills its queue and stalls its reader while the vehicle's state goes
    /// stale. Telemetry is not kept and requests to this daemon go unanswered meanwhile;
    /// a link that fails is left alone. An in-process peer has no reader to stall, and in
    /// lockstep every pump would step it as fast as the CPU allows: it is left to wait.
    ///
    /// # Errors
    /// The [`tokio::task::JoinError`] of a `work` that panicked.
    pub async fn idle_until<T>(
        &mut self,
        work: tokio::task::JoinHandle<T>,
    ) -> Result<T, tokio::task::JoinError> {
        if self.link.reader_turns().is_some() {
            self.keep_samples(false);
            while !work.is_finished() {
                if let Err(error) = self.pump().await {
                    tracing::warn!(%error, "the link failed after the hand-back; no longer reading it");
                    break;
                }
                self.ground_requests.clear();
            }
        }
        work.await
    }

    fn vehicle_time_ms(&self) -> u32 {
        self.intake.vehicle_time_ms()
    }

    /// Vehicle time of the newest telemetry \[s].
    pub fn vehicle_time_s(&self) -> f64 {
        f64::from(self.vehicle_time_ms()) / 1000.0
    }

    pub fn reboots(&self) -> u64 {
        self.intake.reboots()
    }

    /// Roll, pitch, throttle and yaw of the transmitter as the autopilot last reported them
    /// (RC_CHANNELS channels 1 to 4 \[µs]); `None` before any report.
    pub fn rc_sticks(&self) -> Option<[u16; 4]> {
        self.rc_sticks
    }

    pub fn statustexts(&self) -> &[String] {
        &self.statustexts
    }

    /// The session's clock for timeouts and retries: the wall clock on a real link, the
    /// vehicle clock against the lockstep SITL (where wall time says nothing about how
    /// long the vehicle has waited).
    fn now(&self) -> Instant {
        if self.link.lockstep() {
            self.epoch + Duration::from_millis(u64::from(self.vehicle_time_ms()))
        } else {
            Instant::now()
        }
    }

    /// Measure, from now on, the time from a telemetry batch arriving to the setpoint it
    /// led to being handed to the transport.
    pub fn measure_turnaround(&mut self, on: bool) {
        self.measure_turnaround = on;
    }

    pub fn take_turnarounds(&mut self) -> Vec<Duration> {
        std::mem::take(&mut self.turnarounds)
    }

    /// Whether the autopilot's heartbeat is fresh, by the session's clock: against the
    /// lockstep SITL the vehicle's, so that a daemon that waits (for its trainers, or on a
    /// loaded machine) does not find a link lost that the vehicle never lost.
    pub fn link_alive(&self) -> bool {
        self.last_heartbeat
            .is_some_and(|t| self.now().saturating_duration_since(t) < HEARTBEAT_LOSS)
    }

    /// Tells the ground station: a STATUSTEXT from our component (shown by QGroundControl
    /// and MAVProxy), cut to the 50 characters MAVLink carries.
    ///
    /// # Errors
    /// [`SessionError::Link`] if it cannot be recorded.
    pub fn announce(&mut self, severity: MavSeverity, text: &str) -> Result<(), SessionError> {
        let text: String = format!("falcon: {text}").chars().take(50).collect();
        self.link.send(&MavMessage::STATUSTEXT(STATUSTEXT_DATA {
            severity,
            text: text.as_str().into(),
        }))?;
        Ok(())
    }

    /// Starts (or replaces) the setpoint stream, sent at [`STREAM_HZ`] on the vehicle clock.
    pub fn stream(&mut self, setpoint: Approved) {
        self.stream = Some(setpoint);
    }

    /// Stops the setpoint stream.
    pub fn stop_stream(&mut self) {
        self.stream = None;
    }

    pub fn streaming(&self) -> bool {
        self.stream.is_some()
    }

    fn target(&self) -> (SystemId, ComponentId) {
        self.status
            .map_or((SystemId(1), ComponentId(AUTOPILOT_COMPONENT_ID)), |s| {
                (s.system_id, s.component_id)
            })
    }

    /// One turn: receive, handle, keep the stream going, and let a lockstep SITL go on.
    ///
    /// # Errors
    /// [`SessionError::Link`] if the link failed.
    pub async fn pump(&mut self) -> Result<(), SessionError> {
        self.pumps
            .fetch_add(1, std::sync::atomic::Ordering::Relaxed);
        let frames = self.link.recv(PUMP_WAIT, self.now()).await?;
        let received_at = std::time::Instant::now();
        for frame in &frames {
            self.handle(
                SystemId(frame.header.system_id as u8),
                ComponentId(frame.header.component_id),
                &frame.message,
            );
        }
        if let Some(setpoint) = self.stream {
            let period_ms = (1000.0 / STREAM_HZ) as u32;
            let now_ms = self.vehicle_time_ms();
            if self
                .last_setpoint_ms
                .is_none_or(|last| now_ms.wrapping_sub(last) >= period_ms || now_ms < last)
            {
                let target = self.target();
                self.link.send_setpoint(&setpoint, target, now_ms);
                self.last_setpoint_ms = Some(now_ms);
                if self.measure_turnaround && !frames.is_empty() {
                    self.turnarounds.push(received_at.elapsed());
                }
            }
        }
        self.link.handled().await?;
        Ok(())
    }
}
