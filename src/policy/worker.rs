//! The policy's trainer thread in `run`: it waits for the physics model's warm-up (a
//! checkpoint of at least `warmup_updates`), then trains the actor-critic in that model's
//! imagination from the replay the recorder feeds it, reloading the newest physics
//! checkpoint as the model trains on, publishing its actor for the flight and
//! checkpointing as it goes. A plain thread, as the world models' trainers are.

use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::mpsc::Receiver;
use std::time::{Duration, Instant};

use burn::module::Module;
use tokio_util::sync::CancellationToken;

use super::PolicyConfig;
use super::nets::ActorSnapshot;
use super::task::{ActionScale, Bounds};
use super::train::{PolicyError, PolicyTrainer};
use crate::model::checkpoint::{self, CheckpointError};
use crate::model::{ModelKind, PhysicsModel, WorldModel};
use crate::replay::{ReplayBuffer, Transition};

/// Policy updates between looks for a newer physics checkpoint.
const RELOAD_EVERY: u64 = 100;
/// Policy updates between the actors published to the flight.
pub const PUBLISH_EVERY: u64 = 50;
/// How long the wait for the warm-up sleeps between looks.
const POLL: Duration = Duration::from_millis(200);

/// What the policy's training did.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct PolicySummary {
    pub from_update: u64,
    pub updates: u64,
    /// Mean imagined reward per step at the first and the last update.
    pub first_reward: Option<f64>,
    pub final_reward: Option<f64>,
    /// The physics checkpoint it last imagined in.
    pub world_model: Option<PathBuf>,
    pub wall_s: f64,
    pub ms_per_update: f64,
    pub checkpoint: Option<PathBuf>,
}

#[derive(Debug, thiserror::Error)]
pub enum PolicyFailure {
    #[error(transparent)]
    Train(#[from] PolicyError),
    #[error(transparent)]
    Checkpoint(#[from] CheckpointError),
    #[error("the physics model's checkpoint {0} holds no physics model")]
    NotPhysics(PathBuf),
    #[error("the policy's training thread panicked")]
    Panicked,
}

/// What the thread is told.
#[derive(Debug, Clone)]
pub struct PolicyPlan {
    pub config: PolicyConfig,
    /// The envelope's rate and thrust limits (the hover thrust is the world model's).
    pub scale: ActionScale,
    /// The envelope's limits on the state.
    pub bounds: Bounds,
    pub data_dir: PathBuf,
    pub checkpoint_every: u64,
    /// Transitions recorded before a restart.
    pub earlier: Vec<Transition>,
    /// A policy checkpoint to carry on from.
    pub resume_from: Option<PathBuf>,
    /// Physics checkpoints older than this are an earlier run's.
    pub since: std::time::SystemTime,
}

/// The thread's ends of its channels.
#[derive(Debug)]
pub struct PolicyLinks {
    pub incoming: Receiver<Transition>,
    pub stop: CancellationToken,
    pub done: tokio::sync::mpsc::Sender<()>,
    pub turns: Arc<std::sync::atomic::AtomicU64>,
    /// The newest actor, for the flight.
    pub actor: tokio::sync::watch::Sender<Option<Arc<ActorSnapshot>>>,
    /// The newest mean imagined reward, for the ground station's graphs.
    pub reward: tokio::sync::watch::Sender<f64>,
}

/// Starts the thread.
///
/// # Errors
/// The OS's error if the thread cannot be started.
pub fn spawn(
    plan: PolicyPlan,
    links: PolicyLinks,
) -> std::io::Result<std::thread::JoinHandle<Result<PolicySummary, PolicyFailure>>> {
    std::thread::Builder::new()
        .name("train-policy".to_owned())
        .spawn(move || train(plan, &links))
}

/// The newest physics checkpoint of this run with at least `updates`, if there is one.
fn warmed_up(data_dir: &Path, updates: u64, since: std::time::SystemTime) -> Option<PathBuf> {
    let dir = checkpoint::newest_since(data_dir, ModelKind::Physics, since)?;
    let meta = checkpoint::read_meta(&dir).ok()?;
    (meta.updates >= updates).then_some(dir)
}

fn load_world(dir: &Path) -> Result<PhysicsModel, PolicyFailure> {
    match checkpoint::load(dir, &crate::model::training_device())?.0 {
        // The world model is fixed in imagination: no gradient for its weights.
        WorldModel::Physics(model) => Ok(model.no_grad()),
        WorldModel::Rnn(_) => Err(PolicyFailure::NotPhysics(dir.to_owned())),
    }
}

fn train(plan: PolicyPlan, links: &PolicyLinks) -> Result<PolicySummary, PolicyFailure> {
    let turn = || {
        links
            .turns
            .fetch_add(1, std::sync::atomic::Ordering::Relaxed)
    };
    let mut buffer = ReplayBuffer::new(1 << 16);
    let take = |buffer: &mut ReplayBuffer, t: Transition| {
        if let Err(error) = buffer.push(t) {
            tracing::warn!(%error, "a transition the policy's trainer could not take");
        }
    };
    for t in plan.earlier.iter().copied() {
        take(&mut buffer, t);
    }
    let mut world_dir = loop {
        turn();
        for t in links.incoming.try_iter() {
            take(&mut buffer, t);
        }
        if links.stop.is_cancelled() {
            return Ok(PolicySummary {
                from_update: 0,
                updates: 0,
                first_reward: None,
                final_reward: None,
                world_model: None,
                wall_s: 0.0,
                ms_per_update: 0.0,
                checkpoint: plan.resume_from,
            });
        }
        if let Some(dir) = warmed_up(&plan.data_dir, plan.config.warmup_updates, plan.since) {
            break dir;
        }
        std::thread::sleep(POLL);
    };
    let mut world = load_world(&world_dir)?;
    let mut trainer = match &plan.resume_from {
        Some(dir) => super::checkpoint::load(dir)?,
        None => PolicyTrainer::new(
            plan.config.clone(),
            ActionScale {
                hover_thrust: world.nominal().hover_thrust,
                ..plan.scale
            },
            plan.bounds,
        ),
    };
    tracing::info!(world_model = %world_dir.display(), updates = trainer.updates(), "the policy trains in the world model");
    let start = Instant::now();
    let from_update = trainer.updates();
    let mut first_reward = None;
    let mut saved = None;
    // An actor that has not trained stays off the vehicle: the first one flies after half
    // of the updates (measured on the main job: published at once, the untrained actor
    // drifted 25 m from the origin within 7 s; after 150 of 500, it sank 3.5 m in 6 s).
    let fly_from = plan.config.updates / 2;
    while trainer.updates() < plan.config.updates && !links.stop.is_cancelled() {
        turn();
        for t in links.incoming.try_iter() {
            take(&mut buffer, t);
        }
        if trainer.updates().is_multiple_of(RELOAD_EVERY)
            && let Some(newer) =
                checkpoint::newest_since(&plan.data_dir, ModelKind::Physics, plan.since)
            && newer != world_dir
        {
            world = load_world(&newer)?;
            world_dir = newer;
        }
        let starts = trainer.starts(&buffer, world.action_memory())?;
        let stats = trainer.update(&world, &starts)?;
        first_reward.get_or_insert(stats.reward);
        links.reward.send_replace(stats.reward);
        let updates = trainer.updates();
        if updates >= fly_from && updates.is_multiple_of(PUBLISH_EVERY) {
            links.actor.send_replace(Some(Arc::new(trainer.snapshot())));
        }
        if updates.is_multiple_of(plan.config.updates.div_ceil(10).max(1)) {
            tracing::info!(
                updates,
                reward = stats.reward,
                disagreement = stats.disagreement,
                "policy"
            );
        }
        if plan.checkpoint_every > 0 && updates.is_multiple_of(plan.checkpoint_every) {
            saved = Some(super::checkpoint::save(&plan.data_dir, &trainer)?);
        }
    }
    if trainer.updates() > from_update {
        saved = Some(super::checkpoint::save(&plan.data_dir, &trainer)?);
        links.actor.send_replace(Some(Arc::new(trainer.snapshot())));
    }
    let done = trainer.updates() - from_update;
    let wall_s = start.elapsed().as_secs_f64();
    Ok(PolicySummary {
        from_update,
        updates: trainer.updates(),
        first_reward,
        final_reward: trainer.last().map(|s| s.reward),
        world_model: Some(world_dir),
        wall_s,
        ms_per_update: if done > 0 {
            wall_s * 1e3 / done as f64
        } else {
            0.0
        },
        checkpoint: saved.or(plan.resume_from),
    })
}
