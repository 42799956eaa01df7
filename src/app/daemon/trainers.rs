//! The trainer threads of `run`: one `model::worker` per world model, each fed by the
//! recorder through a bounded channel and stopped by the command's shutdown; a tracked
//! task stops the flight once the last of them is done.

use anyhow::anyhow;
use tokio_util::sync::CancellationToken;

use super::plan::Plan;
use crate::app::Shutdown;
use crate::flight::{Gauge, ModelFeed, PolicyFeed};
use crate::model::checkpoint;
use crate::model::online::NewVehicle;
use crate::model::train::{TrainConfig, TrainError};
use crate::model::worker::{self, TrainFailure, TrainSummary, WorkerLinks, WorkerPlan};
use crate::model::{ModelConfig, ModelKind};
use crate::policy::worker::{PolicyFailure, PolicyLinks, PolicyPlan, PolicySummary};
use crate::replay::Transition;
use crate::replay::pace::{Feed, Pace};
use crate::replay::recorder::Recorder;
use crate::systemd::Liveness;
use crate::telemetry::GRID_HZ;

/// Transitions a trainer's feed holds before the recorder drops (and counts) the newest:
/// 200 s of flight, far more than an update takes.
const FEED_CAPACITY: usize = 4096;

/// Paced: transitions the flight may record past what the slowest trainer has asked for:
/// ten seconds of flight, slack that lets one trainer run ahead of the other while an
/// update or a checkpoint takes long (measured on a run of 1200 physics updates with a
/// policy training beside them: with one second of slack, 102 and 139 ms an update; with
/// ten, 76 and 114). It is also how long after its update an actor starts to fly.
const PACE_LAG: u64 = 10 * GRID_HZ as u64;

/// What a run restarted in the middle had done before.
#[derive(Debug)]
pub(super) struct Resumed {
    /// Every transition it recorded.
    pub transitions: Vec<Transition>,
    /// When it began: checkpoints saved since are its own.
    pub started: std::time::SystemTime,
}

/// The trainer threads of a run, and what the flight shows of them.
pub(super) struct Trainers {
    handles: Vec<(
        ModelKind,
        std::thread::JoinHandle<Result<TrainSummary, TrainFailure>>,
    )>,
    pub gauges: Vec<Gauge>,
    /// Cancelled once every trainer is done (or on shutdown): the flight hands back.
    pub flight_stop: CancellationToken,
    /// The physics trainer's snapshots, for the supervisor.
    pub model: Option<ModelFeed>,
    /// The policy's trainer, when `run` trains one.
    pub policy: Option<PolicyThread>,
    /// How far the trainers let a paced flight record (a lockstep built-in SITL).
    pub pace: Option<Pace>,
    /// Where the flight tells the trainers of the vehicle after a change.
    pub vehicle: std::sync::Arc<tokio::sync::watch::Sender<Option<NewVehicle>>>,
}

/// The policy's trainer thread and its actor feed.
pub(super) struct PolicyThread {
    pub handle: std::thread::JoinHandle<Result<PolicySummary, PolicyFailure>>,
    pub actor: PolicyFeed,
}

impl Trainers {
    /// One thread per model, fed by `recorder`, stopped by `shutdown`, watched by `liveness`;
    /// a `resumed` run's trainers start from what it had recorded and its checkpoints.
    pub fn start(
        plan: &Plan,
        data_dir: &std::path::Path,
        recorder: &mut Recorder,
        shutdown: &Shutdown,
        liveness: &Liveness,
        resumed: Option<&Resumed>,
    ) -> anyhow::Result<Self> {
        let fill_transitions = (plan.fill * GRID_HZ * 0.95) as usize;
        let earlier = resumed.map_or(0, |r| r.transitions.len());
        let flight_stop = shutdown.token.child_token();
        let pace = plan.pace.map(|_| Pace::new(PACE_LAG));
        let feed = |incoming, turns: &std::sync::Arc<_>, first_need, updates_per_s: f64| {
            match &pace {
                Some(pace) => {
                    Feed::paced(incoming, pace.trainer(first_need), GRID_HZ / updates_per_s)
                }
                None => Feed::unpaced(incoming),
            }
            .with_turns(std::sync::Arc::clone(turns))
        };
        let rates = plan.pace.unwrap_or_default();
        let policy = plan.policy.updates > 0 && plan.models.contains(&ModelKind::Physics);
        let (world, worlds) = std::sync::mpsc::channel();
        let mut world = policy.then_some(world);
        // Every trainer holds a sender; the last one dropped says they are all done.
        let (done, mut all_done) = tokio::sync::mpsc::channel::<()>(1);
        let mut trainers = Self {
            handles: Vec::new(),
            gauges: Vec::new(),
            flight_stop: flight_stop.clone(),
            model: None,
            policy: None,
            pace: pace.clone(),
            vehicle: std::sync::Arc::new(tokio::sync::watch::channel(None).0),
        };
        for &kind in &plan.models {
            let (tap, incoming) = std::sync::mpsc::sync_channel(FEED_CAPACITY);
            recorder.tap(tap);
            let (loss, value) = tokio::sync::watch::channel(f64::NAN);
            trainers.gauges.push(Gauge {
                name: loss_gauge(kind),
                value,
            });
            let worker_plan = WorkerPlan {
                model: plan.vehicle.model(ModelConfig {
                    seed: plan.seed,
                    members: match kind {
                        ModelKind::Physics => plan.ensemble,
                        ModelKind::Rnn => 1,
                    },
                    ..ModelConfig::new(kind)
                }),
                train: TrainConfig {
                    updates: plan.updates,
                    seed: plan.seed,
                    ..TrainConfig::default()
                },
                data_dir: data_dir.to_owned(),
                checkpoint_every: plan.checkpoint_every,
                fill_transitions,
                earlier: resumed.map(|r| r.transitions.clone()).unwrap_or_default(),
                resume_from: resumed
                    .and_then(|r| checkpoint::newest_since(data_dir, kind, r.started)),
            };
            let turns = std::sync::Arc::default();
            liveness.watch(format!("train-{kind}"), &turns);
            let first_need = fill_transitions.saturating_sub(earlier) as u64;
            let links = WorkerLinks {
                feed: feed(incoming, &turns, Some(first_need), rates.model(kind)),
                loss,
                stop: shutdown.token.clone(),
                done: done.clone(),
                turns,
                model: (kind == ModelKind::Physics).then(|| {
                    let (publish, feed) = tokio::sync::watch::channel(Default::default());
                    trainers.model = Some(feed);
                    publish
                }),
                world: if kind == ModelKind::Physics {
                    world.take()
                } else {
                    None
                },
                vehicle: Some(trainers.vehicle.subscribe()),
            };
            let handle = worker::spawn(worker_plan, links)
                .map_err(|e| anyhow!("cannot start the {kind} trainer's thread: {e}"))?;
            trainers.handles.push((kind, handle));
        }
        if policy {
            let (tap, incoming) = std::sync::mpsc::sync_channel(FEED_CAPACITY);
            recorder.tap(tap);
            let (reward, value) = tokio::sync::watch::channel(f64::NAN);
            trainers.gauges.push(Gauge {
                name: "reward_pol",
                value,
            });
            let (publish, actor) = tokio::sync::watch::channel(Default::default());
            let turns = std::sync::Arc::default();
            liveness.watch("train-policy", &turns);
            let policy_plan = PolicyPlan {
                config: crate::policy::PolicyConfig {
                    seed: plan.seed,
                    // A run of fewer world-model updates warms up on what it has.
                    warmup_updates: plan.policy.warmup_updates.min(plan.updates),
                    ..plan.policy.clone()
                },
                scale: plan.action_scale,
                bounds: plan.bounds,
                data_dir: data_dir.to_owned(),
                checkpoint_every: plan.checkpoint_every,
                earlier: resumed.map(|r| r.transitions.clone()).unwrap_or_default(),
                resume_from: resumed.and_then(|_| crate::policy::checkpoint::newest(data_dir).ok()),
                since: resumed.map_or(plan.began, |r| r.started),
                // Past one release interval of the physics trainer, so that the release due
                // never waits on transitions the policy's own hold keeps from the flight.
                world_delay: (worker::PUBLISH_EVERY as f64 * GRID_HZ / rates.physics).ceil() as u64
                    + 2,
            };
            let links = PolicyLinks {
                feed: feed(incoming, &turns, None, rates.policy),
                worlds: Some(worlds),
                stop: shutdown.token.clone(),
                done: done.clone(),
                turns,
                actor: publish,
                reward,
            };
            let handle = crate::policy::worker::spawn(policy_plan, links)
                .map_err(|e| anyhow!("cannot start the policy trainer's thread: {e}"))?;
            trainers.policy = Some(PolicyThread { handle, actor });
        }
        drop(done);
        // A paced flight ends where the trainers' pace says, which is the same from run
        // to run; a stop at whatever moment they end would not be.
        let paced = pace.is_some();
        shutdown.tasks.spawn(async move {
            if all_done.recv().await.is_none() && !flight_stop.is_cancelled() {
                tracing::info!("every model has trained; handing the vehicle back");
            }
            if !paced {
                flight_stop.cancel();
            }
        });
        Ok(trainers)
    }

    /// Waits for every trainer: their summaries, or each failure.
    pub fn join(self) -> Result<Vec<TrainSummary>, Vec<(ModelKind, TrainFailure)>> {
        let mut training = Vec::new();
        let mut failures = Vec::new();
        for (kind, handle) in self.handles {
            match handle.join() {
                Ok(Ok(summary)) => training.push(summary),
                Ok(Err(error)) => failures.push((kind, error)),
                Err(_panic) => failures.push((kind, TrainFailure::Panicked)),
            }
        }
        if failures.is_empty() {
            Ok(training)
        } else {
            Err(failures)
        }
    }
}

/// The one-line account of failed trainers, with what to do when the replay was too short.
pub(super) fn training_failed(failures: &[(ModelKind, TrainFailure)]) -> String {
    let listed: Vec<String> = failures
        .iter()
        .map(|(kind, error)| format!("{kind}: {error}"))
        .collect();
    let short = failures
        .iter()
        .any(|(_, error)| matches!(error, TrainFailure::Train(TrainError::NotEnoughData { .. })));
    let hint = if short {
        " (interrupts cut the replay short: see `replay info`)"
    } else {
        ""
    };
    format!("training failed: {}{hint}", listed.join("; "))
}

/// The NAMED_VALUE_FLOAT name of a model's training loss (10 characters at most).
fn loss_gauge(kind: ModelKind) -> &'static str {
    match kind {
        ModelKind::Physics => "loss_phys",
        ModelKind::Rnn => "loss_rnn",
    }
}
