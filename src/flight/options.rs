//! What a flight is asked to do, and what it reports.

use crate::autopilot::session::SessionError;
use crate::config::{Config, Engage};
use crate::model::online::NewVehicle;
use crate::model::query::Query;
use crate::policy::nets::ActorSnapshot;
use crate::policy::report::{Tick, Tracking};
use crate::policy::targets::Targets;
use crate::replay::pace::{Pace, Releases};
use crate::replay::recorder::Recorded;
use crate::replay::store::StoreError;
use crate::safety::supervisor::Interrupt;

/// The snapshots of the world model the trainer has released, each due from a count of
/// recorded transitions.
pub type ModelFeed = tokio::sync::watch::Receiver<Releases<Query>>;

/// The actors the policy's trainer has released, each due from a count of recorded
/// transitions.
pub type PolicyFeed = tokio::sync::watch::Receiver<Releases<ActorSnapshot>>;

/// The policy's command schedule, and who flies it.
#[derive(Debug, Clone)]
pub struct TrackPlan {
    pub targets: Targets,
    pub pilot: PilotFeed,
    /// A comparison's pass: the pilot takes the schedule only once the vehicle has settled
    /// at the origin (the excitation's return, home and slow), and the flight's
    /// [`FlightOptions::duration_s`] runs from that moment. Each pilot then starts its pass
    /// from the same state, whatever the flight before left (a comparison whose autopilot
    /// started straight after a test flight read 0.42 m of hover error, one after a settle
    /// 0.02 m).
    pub settled_start: bool,
}

#[derive(Debug, Clone)]
pub enum PilotFeed {
    /// The policy, once its trainer has published an actor: it takes over from the
    /// excitation between sorties, and newer actors are swapped in as they come.
    Policy(PolicyFeed),
    /// The autopilot's velocity controller, from the first tick (or once settled).
    Autopilot,
}

/// What a flight does.
#[derive(Debug, Clone)]
pub struct FlightOptions {
    /// Vehicle seconds of flight from the first hand-over (a run that is never handed the
    /// vehicle waits this long). Default 100 (the paper's collection).
    pub duration_s: f64,
    /// The chirp, the schedule and the envelope (which a ground station may retune), and
    /// the ground stations allowed to (`link.ground_system_ids`).
    pub settings: Config,
    /// Seeds the trims.
    pub seed: u64,
    /// Takeoff height when starting on the ground \[m]. Default 5.
    pub takeoff_m: f64,
    /// Seconds that fill the replay before training (`run`): announced to the ground
    /// station when reached.
    pub fill_s: Option<f64>,
    /// With a lockstep SITL in `run`: how far the trainers let the flight record (the
    /// flight waits for them, and ends where they let it once all are done).
    pub pace: Option<Pace>,
    /// Who hands the vehicle over: the daemon itself (`Auto`), or the pilot or ground
    /// station (`Pilot`: it never arms or takes off, and waits to be handed the vehicle).
    pub engage: Engage,
    /// The world model the supervisor may consult (`envelope.max_model_disagreement`).
    pub model: Option<ModelFeed>,
    /// Seconds the replay already holds in each speed bin: the schedule's trims go where
    /// they are fewest.
    pub flown_s: [f64; crate::replay::SPEED_BINS_M_S.len()],
    /// The policy's schedule in place of the excitation (`None`: excitation only).
    pub track: Option<TrackPlan>,
    /// What work beside the flight has to say to the ground station (the service's
    /// verdicts on its generations), sent as STATUSTEXT as it changes.
    pub notices: Option<tokio::sync::watch::Receiver<String>>,
    /// The service's sorties: each hand-over chooses what it flies (`serve.task`).
    pub sorties: Option<SortiePlan>,
    /// Where the vehicle as the online identification has it is published after each
    /// change it tells, once the estimate has settled: the trainers adopt it.
    pub vehicle: Option<std::sync::Arc<tokio::sync::watch::Sender<Option<NewVehicle>>>>,
}

/// The policy the service offers the sorties: the generation that flies, and its actor.
#[derive(Debug, Clone)]
pub struct OfferedPolicy {
    pub generation: u32,
    pub actor: std::sync::Arc<ActorSnapshot>,
}

/// What each of the service's sorties may fly, chosen at its hand-over
/// ([`crate::service::task::choose`] with `serve.task` as the ground station has set it).
#[derive(Debug, Clone)]
pub struct SortiePlan {
    /// The promoted policy, as the ground trainer promotes and rolls back.
    pub policy: tokio::sync::watch::Receiver<Option<OfferedPolicy>>,
    /// Sorties flown so far, over the service's life (restarts included).
    pub flown: std::sync::Arc<std::sync::atomic::AtomicU32>,
}

impl Default for FlightOptions {
    fn default() -> Self {
        Self {
            duration_s: 100.0,
            settings: Config::default(),
            seed: 0,
            takeoff_m: 5.0,
            fill_s: None,
            pace: None,
            engage: Engage::Auto,
            model: None,
            flown_s: [0.0; crate::replay::SPEED_BINS_M_S.len()],
            track: None,
            notices: None,
            sorties: None,
            vehicle: None,
        }
    }
}

/// A figure shown in the ground station's graphs once a second as NAMED_VALUE_FLOAT
/// (name at most 10 characters; NaN is not sent).
#[derive(Debug, Clone)]
pub struct Gauge {
    pub name: &'static str,
    pub value: tokio::sync::watch::Receiver<f64>,
}

#[derive(Debug, thiserror::Error)]
pub enum FlightError {
    #[error(transparent)]
    Session(#[from] SessionError),
    #[error(transparent)]
    Store(#[from] StoreError),
    #[error(
        "no telemetry from the vehicle after it took off; check that it streams attitude and position"
    )]
    NoTelemetry,
}

/// What a flight did.
#[derive(Debug, Clone, Default, PartialEq, serde::Serialize)]
pub struct FlightSummary {
    #[serde(flatten)]
    pub recorded: Recorded,
    pub chirps: u32,
    pub interrupts: Vec<Interrupt>,
    pub vehicle_time_s: f64,
    pub replay: std::path::PathBuf,
    /// How the schedule was followed, when it was.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub tracking: Option<Tracking>,
    /// The ticks it was followed on (for the plot).
    #[serde(skip)]
    pub ticks: Vec<Tick>,
    /// The longest a control tick took to decide [ms of wall time]: from the newest sample
    /// to the approved setpoint, taking up the newest world model and actor, the
    /// controller (the actor's inference) and the supervisor. The setpoint stream's period
    /// (20 ms at 50 Hz) is the budget.
    pub worst_step_ms: f64,
    /// The changes of the vehicle the online identification found in flight, oldest
    /// first.
    pub vehicle_changes: Vec<crate::model::online::Change>,
}
