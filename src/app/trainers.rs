//! The trainer threads of `run`: one `model::worker` per world model, each fed by the
//! recorder through a bounded channel and stopped by the command's shutdown; a tracked
//! task stops the flight once the last of them is done.

use anyhow::anyhow;
use tokio_util::sync::CancellationToken;

use super::Shutdown;
use super::daemon::{Plan, loss_gauge};
use super::notify::Liveness;
use crate::flight::{Gauge, ModelFeed, PolicyFeed};
use crate::model::checkpoint;
use crate::model::train::{TrainConfig, TrainError};
use crate::model::worker::{self, TrainFailure, TrainSummary, WorkerLinks, WorkerPlan};
use crate::model::{ModelConfig, ModelKind};
use crate::policy::worker::{PolicyFailure, PolicyLinks, PolicyPlan, PolicySummary};
use crate::replay::Transition;
use crate::replay::recorder::Recorder;
use crate::telemetry::GRID_HZ;

/// Transitions a trainer's feed holds before the recorder drops (and counts) the newest:
/// 200 s of flight, far more than an update takes.
const FEED_CAPACITY: usize = 4096;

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
        let flight_stop = shutdown.token.child_token();
        // Every trainer holds a sender; the last one dropped says they are all done.
        let (done, mut all_done) = tokio::sync::mpsc::channel::<()>(1);
        let mut trainers = Self {
            handles: Vec::new(),
            gauges: Vec::new(),
            flight_stop: flight_stop.clone(),
            model: None,
            policy: None,
        };
        for &kind in &plan.models {
            let (feed, incoming) = std::sync::mpsc::sync_channel(FEED_CAPACITY);
            recorder.tap(feed);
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
            let links = WorkerLinks {
                incoming,
                loss,
                stop: shutdown.token.clone(),
                done: done.clone(),
                turns,
                model: (kind == ModelKind::Physics).then(|| {
                    let (publish, feed) = tokio::sync::watch::channel(None);
                    trainers.model = Some(feed);
                    publish
                }),
            };
            let handle = worker::spawn(worker_plan, links)
                .map_err(|e| anyhow!("cannot start the {kind} trainer's thread: {e}"))?;
            trainers.handles.push((kind, handle));
        }
        if plan.policy.updates > 0 && plan.models.contains(&ModelKind::Physics) {
            let (feed, incoming) = std::sync::mpsc::sync_channel(FEED_CAPACITY);
            recorder.tap(feed);
            let (reward, value) = tokio::sync::watch::channel(f64::NAN);
            trainers.gauges.push(Gauge {
                name: "reward_pol",
                value,
            });
            let (publish, actor) = tokio::sync::watch::channel(None);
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
            };
            let links = PolicyLinks {
                incoming,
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
        shutdown.tasks.spawn(async move {
            if all_done.recv().await.is_none() && !flight_stop.is_cancelled() {
                tracing::info!("every model has trained; handing the vehicle back");
            }
            flight_stop.cancel();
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
