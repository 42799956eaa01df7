//! Training as a worker: the loop that trains a model to its updates with checkpoints
//! (offline in `train`, beside the flight in `run`), and the trainer thread of `run`, which
//! waits for the replay to fill from the recorder's feed and then trains while the vehicle
//! flies on. Burn is synchronous and CPU-bound, so a trainer is a plain thread, never a
//! task on the runtime that flies the vehicle.

use std::io::{IsTerminal, Write};
use std::path::{Path, PathBuf};
use std::time::Instant;

use burn::module::Module;
use tokio_util::sync::CancellationToken;

use super::checkpoint::{self, CheckpointError};
use super::train::{TrainConfig, TrainError, Trainer};
use super::{ModelConfig, ModelKind, PhysicsModel, Scaling, WorldModel};
use crate::replay::pace::{self, Feed, Releases};
use crate::replay::{ReplayBuffer, Transition};

/// What a training run did.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct TrainSummary {
    pub model: ModelKind,
    /// The update count training began at: above 0 when it carried on from a checkpoint.
    pub from_update: u64,
    pub updates: u64,
    pub first_loss: Option<f64>,
    pub final_loss: Option<f64>,
    pub transitions: usize,
    /// Where in the replay those transitions lie (what `run`'s evaluation scores the
    /// model on in distribution).
    pub trained_on: Option<crate::replay::Stretch>,
    pub wall_s: f64,
    pub ms_per_update: f64,
    /// The share of its bound the physics model's residual flies at (none for the LSTM).
    pub residual_scale: Option<f64>,
    /// The vehicles it adopted after a change while it trained.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub adopted: Vec<super::train::Adoption>,
    pub checkpoint: Option<PathBuf>,
}

#[derive(Debug, thiserror::Error)]
pub enum TrainFailure {
    #[error(transparent)]
    Train(#[from] TrainError),
    #[error(transparent)]
    Checkpoint(#[from] CheckpointError),
    #[error("the training thread panicked")]
    Panicked,
}

/// Trains `trainer` to its configured updates on `buffer`, taking from `feed` what each
/// update is due (the daemon's recorder feeds it while flying), checkpointing every
/// `every` updates and at the end; stops early, with a checkpoint, when `stop` is
/// cancelled. `progress` sees every update, and the feed (and may tell the trainer what
/// changed meanwhile).
///
/// # Errors
/// [`TrainFailure`]; the checkpoints already written are kept, and none is written from
/// weights that are not finite.
pub fn train_loop(
    trainer: &mut Trainer,
    buffer: &mut ReplayBuffer,
    data_dir: &Path,
    every: u64,
    mut feed: Option<&mut Feed>,
    stop: &CancellationToken,
    mut progress: impl FnMut(&mut Trainer, Option<&Feed>),
) -> Result<TrainSummary, TrainFailure> {
    let start = Instant::now();
    let first_update = trainer.updates();
    let mut first_loss = None;
    let mut checkpoint = None;
    let _span = tracing::info_span!("train", model = %trainer.model_config.kind).entered();
    while !trainer.done() && !stop.is_cancelled() {
        if let Some(feed) = feed.as_deref_mut() {
            feed.next_update(buffer, stop);
        }
        let loss = trainer.step(buffer)?;
        first_loss.get_or_insert(loss);
        progress(trainer, feed.as_deref());
        if every > 0 && trainer.updates().is_multiple_of(every) && !trainer.done() {
            checkpoint = Some(checkpoint::save(data_dir, trainer)?);
        }
    }
    if trainer.updates() > first_update {
        // Stopped early or not, the checkpoint's residual is judged and its spread
        // calibrated to its weights.
        if let Some(judged) = trainer.judge_residual(buffer) {
            let scores: Vec<String> = judged
                .scores
                .iter()
                .map(|(share, score)| format!("{share}: {score:.3}"))
                .collect();
            tracing::info!(
                share = judged.share,
                scores = %scores.join(", "),
                "judged the residual on the replay's 128-step rollouts (score: error over the whole residual's)"
            );
        }
        if let Some(scale) = trainer.calibrate(buffer) {
            tracing::info!(scale, "calibrated the ensemble's spread on the replay");
        }
        checkpoint = Some(checkpoint::save(data_dir, trainer)?);
    }
    let done = trainer.updates() - first_update;
    let wall_s = start.elapsed().as_secs_f64();
    Ok(TrainSummary {
        model: trainer.model_config.kind,
        from_update: first_update,
        updates: trainer.updates(),
        first_loss,
        final_loss: trainer.last_loss(),
        transitions: buffer.len(),
        trained_on: buffer.stretch(),
        wall_s,
        ms_per_update: if done > 0 {
            wall_s * 1e3 / done as f64
        } else {
            0.0
        },
        residual_scale: (trainer.model_config.kind == ModelKind::Physics)
            .then_some(trainer.model_config.residual_scale),
        adopted: trainer.adopted.clone(),
        checkpoint,
    })
}

/// A progress bar on a terminal, a log line every tenth otherwise.
pub fn progress_reporter(total: u64, bar: bool) -> impl FnMut(&Trainer) {
    let terminal = bar && std::io::stderr().is_terminal();
    let started = Instant::now();
    move |trainer: &Trainer| {
        let done = trainer.updates();
        let loss = trainer.last_loss().unwrap_or(f64::NAN);
        if terminal {
            let width = 30;
            let filled = (done * width / total.max(1)) as usize;
            let rate = done as f64 / started.elapsed().as_secs_f64().max(1e-9);
            eprint!(
                "\r{} [{}{}] {done}/{total} loss {loss:.4} ({rate:.0} updates/s)",
                trainer.model_config.kind,
                "#".repeat(filled),
                ".".repeat(width as usize - filled)
            );
            if done >= total {
                eprintln!();
            }
            // A progress bar that cannot be drawn is no reason to stop training.
            std::io::stderr().flush().ok();
        } else if done.is_multiple_of((total / 10).max(1)) || done == total {
            tracing::info!(model = %trainer.model_config.kind, update = done, total, loss, "training");
        }
    }
}

/// What a trainer thread of `run` is told.
#[derive(Debug, Clone)]
pub struct WorkerPlan {
    pub model: ModelConfig,
    pub train: TrainConfig,
    /// Where checkpoints go.
    pub data_dir: PathBuf,
    /// Checkpoint every this many updates (and at the end).
    pub checkpoint_every: u64,
    /// Train once this many transitions have arrived.
    pub fill_transitions: usize,
    /// What this run recorded before a restart: trained on as if it had just arrived.
    pub earlier: Vec<Transition>,
    /// The checkpoint this run's trainer had reached before a restart: training carries
    /// on from it (its normalisation, optimizer state and update count) instead of
    /// starting over.
    pub resume_from: Option<PathBuf>,
}

/// A trainer thread's ends of its channels.
#[derive(Debug)]
pub struct WorkerLinks {
    /// The recorder's feed.
    pub feed: Feed,
    /// The newest training loss, for the ground station's graphs.
    pub loss: tokio::sync::watch::Sender<f64>,
    /// Cancelled: checkpoint and stop.
    pub stop: CancellationToken,
    /// Dropped when the worker ends, however it ends: once every worker's is, the owner's
    /// receiver says they are all done.
    pub done: tokio::sync::mpsc::Sender<()>,
    /// Counts the worker's turns (each look for data while filling, each update), for a
    /// watchdog; dropped when it ends.
    pub turns: std::sync::Arc<std::sync::atomic::AtomicU64>,
    /// Where the worker releases a snapshot of its model to query state by state (the
    /// supervisor's "model uncertain"), every [`PUBLISH_EVERY`] updates, each due from the
    /// feed's release point.
    pub model: Option<tokio::sync::watch::Sender<Releases<super::query::Query>>>,
    /// Where the physics worker releases its model to the policy's trainer, every
    /// [`PUBLISH_EVERY`] updates and at the end.
    pub world: Option<std::sync::mpsc::Sender<WorldRelease>>,
    /// The vehicle after each change the flight tells ([`Trainer::adopt`]).
    pub vehicle: Option<tokio::sync::watch::Receiver<Option<super::online::NewVehicle>>>,
}

/// The physics model as the policy's trainer imagines in it: the weights after `updates`,
/// trained on the first `taken` transitions of the recorder's feed (the count a paced
/// policy chooses its world model by).
#[derive(Debug)]
pub struct WorldRelease {
    pub updates: u64,
    pub taken: u64,
    pub model: PhysicsModel,
}

impl WorldRelease {
    fn of(trainer: &Trainer, taken: u64) -> Option<Self> {
        match trainer.model() {
            WorldModel::Physics(model) => Some(Self {
                updates: trainer.updates(),
                taken,
                // Fixed in imagination: no gradient for its weights.
                model: model.clone().no_grad(),
            }),
            WorldModel::Rnn(_) => None,
        }
    }
}

/// Updates between the snapshots a worker publishes (at 20 to 70 ms an update, a few
/// seconds; a snapshot costs a copy of the weights).
pub const PUBLISH_EVERY: u64 = 100;

/// Starts a trainer thread: it waits for `plan.fill_transitions`, then trains to the end.
///
/// # Errors
/// The OS's error if the thread cannot be started.
pub fn spawn(
    plan: WorkerPlan,
    links: WorkerLinks,
) -> std::io::Result<std::thread::JoinHandle<Result<TrainSummary, TrainFailure>>> {
    std::thread::Builder::new()
        .name(format!("train-{}", plan.model.kind))
        .spawn(move || train_after_fill(plan, links))
}

/// How long the stalled trainer of the watchdog's test sleeps between looks at its stop.
#[cfg(debug_assertions)]
const FILL_POLL: std::time::Duration = std::time::Duration::from_millis(100);

fn train_after_fill(
    plan: WorkerPlan,
    mut links: WorkerLinks,
) -> Result<TrainSummary, TrainFailure> {
    let kind = plan.model.kind;
    let mut buffer = ReplayBuffer::new(1 << 16);
    for transition in plan.earlier {
        pace::push(&mut buffer, transition);
    }
    let turn = || {
        links
            .turns
            .fetch_add(1, std::sync::atomic::Ordering::Relaxed)
    };
    // Until the replay is full, or the flight ends first.
    let missing = plan.fill_transitions.saturating_sub(buffer.len()) as u64;
    let filled = links.feed.taken() + missing;
    links.feed.take_to(&mut buffer, filled, &links.stop);
    tracing::info!(model = %kind, transitions = buffer.len(), "replay filled, training");
    // Fault injection for the watchdog's test, in debug builds only: this trainer stops
    // turning (as one caught in a deadlock or a stuck device would) until told to stop.
    #[cfg(debug_assertions)]
    if std::env::var("FALCON_DEBUG_STALL_TRAINER").is_ok_and(|name| name == kind.name()) {
        tracing::warn!(model = %kind, "FALCON_DEBUG_STALL_TRAINER: this trainer stalls");
        while !links.stop.is_cancelled() {
            std::thread::sleep(FILL_POLL);
        }
    }
    let mut trainer = match &plan.resume_from {
        Some(dir) => {
            let trainer = checkpoint::resume(dir, Some(plan.train.updates))?;
            tracing::info!(model = %kind, updates = trainer.updates(), checkpoint = %dir.display(), "resuming training");
            trainer
        }
        None => Trainer::new(
            plan.model.identified(&buffer),
            plan.train,
            Scaling::from_normaliser(buffer.normaliser()),
        ),
    };
    // Two trainers share the terminal: log lines, not bars.
    let mut progress = progress_reporter(trainer.config.updates, false);
    let release = |world: Option<&std::sync::mpsc::Sender<WorldRelease>>, t: &Trainer, taken| {
        if let Some(world) = world
            && let Some(release) = WorldRelease::of(t, taken)
        {
            // A policy's trainer that has ended takes no more; no reason to stop training.
            world.send(release).ok();
        }
    };
    let (feed, world) = (&mut links.feed, links.world.as_ref());
    let mut summary = train_loop(
        &mut trainer,
        &mut buffer,
        &plan.data_dir,
        plan.checkpoint_every,
        Some(feed),
        &links.stop,
        |t: &mut Trainer, fed: Option<&Feed>| {
            turn();
            if let Some(vehicle) = &mut links.vehicle
                && vehicle.has_changed().unwrap_or(false)
                && let Some(new) = vehicle.borrow_and_update().clone()
            {
                tracing::info!(model = %kind, since_s = new.since_s, update = t.updates(), "the vehicle changed: training on what was recorded since");
                t.adopt(&new);
            }
            // The flight loop shows it to the ground station.
            links.loss.send_replace(t.last_loss().unwrap_or(f64::NAN));
            if t.updates().is_multiple_of(PUBLISH_EVERY) {
                let (taken, due_from) = fed.map_or((0, 0), |f| (f.taken(), f.release_point()));
                if let Some(model) = &links.model
                    && let Some(query) = t.model().query()
                {
                    let query = std::sync::Arc::new(query);
                    model.send_modify(|releases| releases.push(due_from, query));
                }
                release(world, t, taken);
            }
            progress(t);
        },
    )?;
    // The finished model, its spread calibrated.
    release(links.world.as_ref(), &trainer, links.feed.taken());
    // A trainer that had already finished before the restart ends with that checkpoint.
    if summary.checkpoint.is_none() {
        summary.checkpoint = plan.resume_from;
    }
    Ok(summary)
}
