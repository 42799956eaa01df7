//! The daemon's configuration: built-in defaults, then a TOML file (`--config FILE`, or
//! `$FALCON_CONFIG`), then environment variables (`FALCON_<SECTION>_<KEY>`, e.g.
//! `FALCON_ENVELOPE_MAX_TILT_DEG=30`, or `FALCON_CONNECT` for a top-level key), then
//! command-line flags. Validated once at start: an unknown key or a value out of range
//! stops start-up with a message that names the key and the allowed range.
//!
//! Units in the file are the ones people tune in: degrees for angles, metres, seconds.
//! `deploy/config.toml` shows every key with its default; a test keeps the two equal.

mod load;
mod signing;
mod subsystems;
pub mod tunables;

pub use signing::read_signing_key;

use std::path::PathBuf;

use crate::controller::excitation::Chirp;
use crate::controller::schedule::Schedule;
use crate::model::{ModelConfig, ModelKind};
use crate::safety::Limits;

#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(default)]
pub struct Config {
    /// The vehicle (the address syntax of `--connect`).
    pub connect: String,
    /// Where the replay, the tlog, checkpoints and plots go.
    pub data_dir: PathBuf,
    pub link: LinkSection,
    pub replay: ReplaySection,
    pub chirp: ChirpSection,
    pub schedule: ScheduleSection,
    pub envelope: EnvelopeSection,
    pub run: RunSection,
    pub serve: ServeSection,
    pub flight: FlightSection,
    pub vehicle: VehicleSection,
    pub policy: crate::policy::PolicyConfig,
}

/// The vehicle's mass properties: the physics model's known part (the rest, thrust, drag
/// and the rate loop, is identified from the replay).
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(default)]
pub struct VehicleSection {
    /// Take-off mass \[kg].
    pub mass_kg: f64,
    /// Inertia about the centre of mass, body FRD, row-major [kg m^2].
    pub inertia_kg_m2: [[f64; 3]; 3],
}

impl Default for VehicleSection {
    /// The reference airframe (the built-in SITL's).
    fn default() -> Self {
        let reference = ModelConfig::new(ModelKind::Physics);
        Self {
            mass_kg: reference.mass_kg,
            inertia_kg_m2: reference.inertia_kg_m2,
        }
    }
}

impl VehicleSection {
    /// `model` for this vehicle.
    pub fn model(&self, model: ModelConfig) -> ModelConfig {
        ModelConfig {
            mass_kg: self.mass_kg,
            inertia_kg_m2: self.inertia_kg_m2,
            ..model
        }
    }

    /// The rigid body of this mass and inertia.
    ///
    /// # Errors
    /// If they are not a rigid body's (a validated config's are).
    pub fn rigid_body(&self) -> Result<crate::dynamics::RigidBody, crate::dynamics::DynamicsError> {
        self.model(ModelConfig::new(ModelKind::Physics))
            .rigid_body()
    }
}

/// Who hands the vehicle to the daemon.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Engage {
    /// The daemon takes off and takes the vehicle itself: the built-in SITL's default, so
    /// `run` on it needs nobody at a transmitter.
    Auto,
    /// The pilot (Offboard/GUIDED on the transmitter) or the ground station (`FC_ENGAGE`)
    /// hands it over; the daemon never arms or takes off. Any real link's default.
    Pilot,
}

#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(default)]
pub struct FlightSection {
    /// Left out: "auto" for the built-in SITL, "pilot" for any real link.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub engage: Option<Engage>,
    /// A roll, pitch or yaw stick this far from where it was at hand-over \[µs] gives the
    /// vehicle back to the pilot.
    pub rc_deadband_us: f64,
}

impl Default for FlightSection {
    fn default() -> Self {
        Self {
            engage: None,
            rc_deadband_us: 100.0,
        }
    }
}

#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(default)]
pub struct LinkSection {
    pub system_id: u8,
    pub component_id: u8,
    pub tlog_max_mb: u64,
    /// The tlogs in the data directory together: past this many MiB the oldest go.
    pub tlogs_max_mb: u64,
    /// MAVLink 2 signing key: 32 bytes, raw or as 64 hex digits; mode 0600 or stricter.
    /// Empty: unsigned.
    pub signing_key_file: PathBuf,
    /// Ground stations whose PARAM_SET the daemon honours (QGroundControl and MAVProxy
    /// are 255); requests from any other system are refused and counted.
    pub ground_system_ids: Vec<u8>,
}

#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(default)]
pub struct ChirpSection {
    /// Peak rate on roll, pitch, yaw [deg/s].
    pub amplitude_deg_s: [f64; 3],
    pub frequency_min_hz: f64,
    pub frequency_max_hz: f64,
    pub duration_s: f64,
}

#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(default)]
pub struct ScheduleSection {
    /// Largest velocity trim north, east, down [m/s].
    pub trim_m_s: [f64; 3],
    pub settle_s: f64,
    pub max_return_s: f64,
    /// Chirps in a sortie, each on its own trim.
    pub legs: u32,
}

#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(default)]
pub struct EnvelopeSection {
    pub max_tilt_deg: f64,
    /// Largest commanded body rate [deg/s].
    pub max_rate_command_deg_s: f64,
    /// Largest measured body rate [deg/s].
    pub max_rate_deg_s: f64,
    pub min_height_m: f64,
    pub max_height_m: f64,
    pub max_distance_m: f64,
    pub max_speed_m_s: f64,
    pub max_telemetry_age_s: f64,
    pub recover_after_s: f64,
    pub hysteresis: f64,
    pub max_model_disagreement: f64,
}

#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(default)]
pub struct RunSection {
    pub fill_s: f64,
    pub updates: u64,
    pub models: Vec<ModelKind>,
    pub checkpoint_every: u64,
    pub ensemble: usize,
    /// With the built-in SITL in lockstep, each trainer's updates per second of vehicle
    /// time: the flight waits for them, so that a seed gives the same run on any machine
    /// (`replay::pace`). The defaults are about what each trains at wall-clock pace on two
    /// cores shared by all three, so a paced run takes about as long as a real one.
    pub physics_updates_per_s: f64,
    pub rnn_updates_per_s: f64,
    pub policy_updates_per_s: f64,
    /// With the built-in SITL, the seeds `run` flies each scripted change of the vehicle
    /// with at the end (`eval --adapt`'s report; 0 leaves it out).
    pub adapt_seeds: u64,
}

/// The replay on disk.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(default)]
pub struct ReplaySection {
    /// Past this size the replay is compacted, keeping coverage and the held-out share.
    pub max_bytes: u64,
}

impl Default for ReplaySection {
    fn default() -> Self {
        Self { max_bytes: 1 << 30 }
    }
}

/// `serve`: the service that learns from every sortie.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(default)]
pub struct ServeSection {
    /// Seconds of new sorties before the next generation trains.
    pub generation_every_s: f64,
    /// Gradient updates a generation adds to the one flying.
    pub updates: u64,
    /// The world models the service trains.
    pub models: Vec<ModelKind>,
    /// Threads the service's training computes on, at a lower priority than the flight.
    pub train_threads: usize,
    /// What a sortie flies (`FC_TASK` in flight).
    pub task: crate::service::task::Task,
    /// With `task = "auto"` and a policy promoted: the share of sorties that chirp.
    pub excite_fraction: f64,
    /// Policy updates a policy generation adds to the one flying, in the flying world
    /// model's imagination.
    pub policy_updates: u64,
}

impl Default for ServeSection {
    fn default() -> Self {
        Self {
            generation_every_s: 60.0,
            updates: 1000,
            models: vec![ModelKind::Physics],
            train_threads: 1,
            task: crate::service::task::Task::Auto,
            excite_fraction: 0.25,
            policy_updates: 500,
        }
    }
}

impl Default for Config {
    fn default() -> Self {
        Self {
            connect: "sim".to_owned(),
            data_dir: PathBuf::from("falcon-data"),
            link: LinkSection::default(),
            replay: ReplaySection::default(),
            chirp: ChirpSection::default(),
            schedule: ScheduleSection::default(),
            envelope: EnvelopeSection::default(),
            run: RunSection::default(),
            serve: ServeSection::default(),
            flight: FlightSection::default(),
            vehicle: VehicleSection::default(),
            policy: crate::policy::PolicyConfig::default(),
        }
    }
}

impl LinkSection {
    /// [`Self::tlog_max_mb`] and [`Self::tlogs_max_mb`] in bytes.
    pub fn tlog_bytes(&self) -> (u64, u64) {
        (self.tlog_max_mb << 20, self.tlogs_max_mb << 20)
    }
}

impl Default for LinkSection {
    fn default() -> Self {
        Self {
            system_id: 1,
            component_id: crate::protocol::COMPANION_COMPONENT_ID,
            tlog_max_mb: 64,
            tlogs_max_mb: 4096,
            signing_key_file: PathBuf::new(),
            ground_system_ids: vec![255],
        }
    }
}

impl Default for ChirpSection {
    fn default() -> Self {
        let chirp = Chirp::default();
        Self {
            amplitude_deg_s: chirp.amplitude_rad_s.map(|v| round6(v.to_degrees())),
            frequency_min_hz: chirp.frequency_min_hz,
            frequency_max_hz: chirp.frequency_max_hz,
            duration_s: chirp.duration_s,
        }
    }
}

impl Default for ScheduleSection {
    fn default() -> Self {
        let s = Schedule::default();
        Self {
            trim_m_s: [s.trims.north_m_s, s.trims.east_m_s, s.trims.down_m_s],
            settle_s: s.settle_s,
            max_return_s: s.max_return_s,
            legs: s.legs,
        }
    }
}

impl Default for EnvelopeSection {
    fn default() -> Self {
        let l = Limits::default();
        Self {
            max_tilt_deg: round6(l.max_tilt_rad.to_degrees()),
            max_rate_command_deg_s: round6(l.envelope.max_rate_rad_s.to_degrees()),
            max_rate_deg_s: round6(l.max_measured_rate_rad_s.to_degrees()),
            min_height_m: l.min_height_m,
            max_height_m: l.max_height_m,
            max_distance_m: l.max_distance_m,
            max_speed_m_s: l.max_speed_m_s,
            max_telemetry_age_s: l.max_telemetry_age_s,
            recover_after_s: l.recover_after_s,
            hysteresis: l.hysteresis,
            max_model_disagreement: l.max_model_disagreement,
        }
    }
}

impl Default for RunSection {
    fn default() -> Self {
        Self {
            fill_s: 100.0,
            updates: 5000,
            models: ModelKind::ALL.to_vec(),
            checkpoint_every: 500,
            ensemble: ModelConfig::new(ModelKind::Physics).members,
            physics_updates_per_s: 47.0,
            rnn_updates_per_s: 210.0,
            policy_updates_per_s: 34.0,
            adapt_seeds: 3,
        }
    }
}

/// Degrees shown in the file without float noise (34.377468 rather than 34.37746770784939).
fn round6(v: f64) -> f64 {
    (v * 1e6).round() / 1e6
}

#[derive(Debug, thiserror::Error)]
pub enum ConfigError {
    #[error("cannot read the config file {path}: {source}")]
    Read {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("{origin}: {message}")]
    Parse { origin: String, message: String },
    #[error(
        "{origin}: {key} is not a configuration key; `falcon-companion config --print` lists them"
    )]
    UnknownKey { origin: String, key: String },
    #[error(transparent)]
    Range(#[from] tunables::OutOfRange),
    #[error("{0}.models is empty: name at least one of \"physics\", \"rnn\"")]
    NoModels(&'static str),
    #[error("link.signing_key_file {path}: {why}")]
    SigningKey { path: PathBuf, why: String },
    #[error("[vehicle]: {0}")]
    Vehicle(String),
}

impl Config {
    /// Every tunable in its range ([`tunables::TUNABLES`]), the address parseable, the
    /// models named and the signing key readable.
    ///
    /// # Errors
    /// [`ConfigError::Range`] for the first value out of range, or what else is wrong.
    pub fn validate(&self) -> Result<(), ConfigError> {
        tunables::check(self)?;
        for (section, models) in [("run", &self.run.models), ("serve", &self.serve.models)] {
            if models.is_empty() {
                return Err(ConfigError::NoModels(section));
            }
        }
        self.connect
            .parse::<crate::link::Address>()
            .map_err(|e| ConfigError::Parse {
                origin: "connect".to_owned(),
                message: e.to_string(),
            })?;
        self.signing_key()?;
        let inertia = nalgebra::Matrix3::from_fn(|r, c| self.vehicle.inertia_kg_m2[r][c]);
        crate::dynamics::RigidBody::new(self.vehicle.mass_kg, inertia)
            .map_err(|e| ConfigError::Vehicle(e.to_string()))?;
        Ok(())
    }

    /// Who engages the daemon on `address`: the configured choice, else "auto" for the
    /// built-in SITL and "pilot" for anything real.
    pub fn engage(&self, address: &crate::link::Address) -> Engage {
        self.flight
            .engage
            .unwrap_or(if *address == crate::link::Address::Sim {
                Engage::Auto
            } else {
                Engage::Pilot
            })
    }

    /// The signing key, read from `link.signing_key_file` (none when it is empty).
    ///
    /// # Errors
    /// [`ConfigError::SigningKey`] when the file cannot be read, is readable by others than
    /// its owner, or is not 32 bytes (raw or 64 hex digits).
    pub fn signing_key(&self) -> Result<Option<[u8; 32]>, ConfigError> {
        let path = &self.link.signing_key_file;
        if path.as_os_str().is_empty() {
            return Ok(None);
        }
        read_signing_key(path).map(Some)
    }

    /// The effective config as TOML.
    pub fn to_toml(&self) -> String {
        toml::to_string(self).expect("the config serialises")
    }
}

#[cfg(test)]
mod tests;
