//! The intake: the one owner of decode -> resample -> grid, for a live link and for the
//! importers of other people's logs alike. It keeps the newest grid sample, the vehicle's
//! clock (the newest time any telemetry carried) and the count of autopilot reboots, and,
//! when asked, every sample for the recorder.

use crate::protocol::dialect::MavMessage;

use super::GRID_HZ;
use nalgebra::{UnitQuaternion, Vector3};

use super::grid::{GridPoint, Resampler, Sample};
use super::observe::Action;
use super::observe::{Observation, observe};
use crate::dynamics::{EulerState, RigidBodyState, YawUnwrapper};

/// Telemetry in, grid samples out.
#[derive(Debug, Clone)]
pub struct Intake {
    resampler: Resampler,
    latest: Option<Sample>,
    /// The newest of each quantity as it arrived, and the state they make, uninterpolated:
    /// what safety checks and control act on, a grid period sooner than the grid.
    newest: Newest,
    /// Every sample since [`Intake::keep_samples`], until taken.
    kept: Option<Vec<Sample>>,
    /// The newest motor outputs, and the vehicle time they came at \[ms] (the message's
    /// own stamp wraps in 71 minutes).
    motors: Option<(u32, [f64; 4])>,
    vehicle_time_ms: u32,
    reboots: u64,
}

/// Motor outputs older than this are no longer the vehicle's \[ms] (their stream stopped).
const MOTORS_FRESH_MS: u32 = 1000;

impl Default for Intake {
    fn default() -> Self {
        Self::new()
    }
}

impl Intake {
    /// An intake on the model grid ([`GRID_HZ`]).
    pub fn new() -> Self {
        Self {
            resampler: Resampler::new(GRID_HZ),
            latest: None,
            newest: Newest::default(),
            kept: None,
            motors: None,
            vehicle_time_ms: 0,
            reboots: 0,
        }
    }

    /// Takes a message from the autopilot; returns the grid points it completed (a
    /// [`GridPoint::ClockReset`] among them when the autopilot rebooted).
    pub fn message(&mut self, message: &MavMessage) -> Vec<GridPoint> {
        let mut points = Vec::new();
        for observation in observe(message) {
            points.extend(self.observation(observation));
        }
        if let Some(ms) = message_time_ms(message) {
            self.vehicle_time_ms = self.vehicle_time_ms.max(ms);
        }
        points
    }

    /// Takes one observation (from a message, or a row of a log); returns the grid points
    /// it completed.
    pub fn observation(&mut self, observation: Observation) -> Vec<GridPoint> {
        if let Observation::Motors { outputs, .. } = observation {
            self.motors = Some((self.vehicle_time_ms, outputs));
        }
        self.newest.take(observation);
        let points = self.resampler.push(observation);
        for point in &points {
            match *point {
                GridPoint::Sample(sample) => {
                    self.vehicle_time_ms =
                        self.vehicle_time_ms.max((sample.time_s * 1000.0) as u32);
                    self.latest = Some(sample);
                    if let Some(kept) = &mut self.kept {
                        kept.push(sample);
                    }
                }
                GridPoint::ClockReset { time_s } => {
                    self.reboots += 1;
                    self.vehicle_time_ms = (time_s * 1000.0) as u32;
                }
                GridPoint::Gap { .. } => {}
            }
        }
        points
    }

    pub fn resampler(&self) -> &Resampler {
        &self.resampler
    }

    /// The newest grid sample.
    pub fn latest(&self) -> Option<&Sample> {
        self.latest.as_ref()
    }

    /// The vehicle as the newest telemetry shows it, uninterpolated, at the time of the
    /// newest attitude: the grid lags it by up to a grid period (the grid point waits for
    /// the telemetry after it).
    pub fn freshest(&self) -> Option<&Sample> {
        self.newest.sample.as_ref()
    }

    /// The newest motor outputs, while their stream goes on (none where the autopilot
    /// does not send them).
    pub fn motor_outputs(&self) -> Option<[f64; 4]> {
        self.motors
            .filter(|(at_ms, _)| self.vehicle_time_ms.saturating_sub(*at_ms) <= MOTORS_FRESH_MS)
            .map(|(_, outputs)| outputs)
    }

    /// Keep every grid sample from now on (for recording and tests), or stop.
    pub fn keep_samples(&mut self, keep: bool) {
        match (keep, &self.kept) {
            (true, None) => self.kept = Some(Vec::new()),
            (false, _) => self.kept = None,
            (true, Some(_)) => {}
        }
    }

    /// The samples kept since the last call.
    pub fn take_samples(&mut self) -> Vec<Sample> {
        self.kept.as_mut().map(std::mem::take).unwrap_or_default()
    }

    /// Vehicle time of the newest telemetry \[ms].
    pub fn vehicle_time_ms(&self) -> u32 {
        self.vehicle_time_ms
    }

    pub fn reboots(&self) -> u64 {
        self.reboots
    }
}

/// The newest observation of each quantity.
#[derive(Debug, Clone, Default)]
struct Newest {
    attitude: Option<(f64, UnitQuaternion<f64>)>,
    rates: Option<Vector3<f64>>,
    position: Option<(Vector3<f64>, Vector3<f64>)>,
    action: Option<Action>,
    unwrap: YawUnwrapper,
    sample: Option<Sample>,
}

impl Newest {
    fn take(&mut self, observation: Observation) {
        match observation {
            Observation::Attitude {
                time_s,
                attitude,
                rates_rad_s,
                ..
            } => {
                self.attitude = Some((time_s, attitude));
                self.rates = Some(rates_rad_s);
            }
            Observation::Orientation {
                time_s, attitude, ..
            } => self.attitude = Some((time_s, attitude)),
            Observation::Rates { rates_rad_s, .. } => self.rates = Some(rates_rad_s),
            Observation::Position {
                position_ned_m,
                velocity_ned_m_s,
                ..
            } => self.position = Some((position_ned_m, velocity_ned_m_s)),
            Observation::Applied { action, .. } => self.action = Some(action),
            Observation::Clock { .. } | Observation::Motors { .. } => {}
        }
        if let (Some((time_s, q)), Some(rates), Some((position, velocity)), Some(action)) =
            (self.attitude, self.rates, self.position, self.action)
        {
            let rigid = RigidBodyState {
                position_ned_m: position,
                velocity_body_m_s: q.inverse_transform_vector(&velocity),
                attitude: *q.quaternion(),
                rates_body_rad_s: rates,
            };
            self.sample = Some(Sample::held(
                time_s,
                EulerState::from_rigid_body(&rigid, &mut self.unwrap),
                action,
            ));
        }
    }
}

/// The vehicle time a message carries, for messages that carry one but no observation.
fn message_time_ms(message: &MavMessage) -> Option<u32> {
    match message {
        MavMessage::ATTITUDE(m) => Some(m.time_boot_ms),
        MavMessage::ATTITUDE_QUATERNION(m) => Some(m.time_boot_ms),
        MavMessage::LOCAL_POSITION_NED(m) => Some(m.time_boot_ms),
        MavMessage::ATTITUDE_TARGET(m) => Some(m.time_boot_ms),
        MavMessage::SYSTEM_TIME(m) => Some(m.time_boot_ms),
        _ => None,
    }
}
