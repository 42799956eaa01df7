//! The policy's trainer thread in `run`: it waits for the physics model's warm-up (a model
//! of at least `warmup_updates`), then trains the actor-critic in that model's imagination
//! from the replay the recorder feeds it, moving to newer physics models as the model
//! trains on, releasing its actor to the flight and checkpointing as it goes. In `run` the
//! physics trainer hands it its models ([`WorldRelease`]); offline (`train --policy`) it
//! reads the newest physics checkpoint. A plain thread, as the world models' trainers are.

use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::mpsc::{Receiver, RecvTimeoutError, TryRecvError};
use std::time::{Duration, Instant};

use burn::module::Module;
use tokio_util::sync::CancellationToken;

use super::PolicyConfig;
use super::nets::ActorSnapshot;
use super::task::{ActionScale, Bounds};
use super::train::{PolicyError, PolicyTrainer};
use crate::model::checkpoint::{self, CheckpointError};
use crate::model::worker::WorldRelease;
use crate::model::{ModelKind, PhysicsModel, WorldModel};
use crate::replay::pace::{self, Feed, Releases};
use crate::replay::{ReplayBuffer, Transition};

/// Policy updates between looks for a newer physics model.
const RELOAD_EVERY: u64 = 100;
/// Policy updates between the actors released to the flight.
pub const PUBLISH_EVERY: u64 = 50;
/// How long a wait for a world model sleeps between looks.
const POLL: Duration = Duration::from_millis(200);

/// What the policy's training did.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct PolicySummary {
    pub from_update: u64,
    pub updates: u64,
    /// Mean imagined reward per step at the first and the last update.
    pub first_reward: Option<f64>,
    pub final_reward: Option<f64>,
    /// The physics checkpoint it last imagined in (offline).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub world_model: Option<PathBuf>,
    /// The updates of the physics model it last imagined in.
    #[serde(default)]
    pub world_model_updates: Option<u64>,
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

/// A summary of no training (stopped before the warm-up ended).
fn untrained(checkpoint: Option<PathBuf>) -> PolicySummary {
    PolicySummary {
        from_update: 0,
        updates: 0,
        first_reward: None,
        final_reward: None,
        world_model: None,
        world_model_updates: None,
        wall_s: 0.0,
        ms_per_update: 0.0,
        checkpoint,
    }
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
    /// Physics checkpoints older than this are an earlier run's (offline).
    pub since: std::time::SystemTime,
    /// Paced: the policy imagines in the newest physics model trained on at least this
    /// many fewer transitions than its own update (more than the physics trainer takes
    /// between two releases, so that the one due has always been released by then).
    pub world_delay: u64,
}

/// The thread's ends of its channels.
#[derive(Debug)]
pub struct PolicyLinks {
    /// The recorder's feed.
    pub feed: Feed,
    /// What the physics trainer releases (`run`); `None`: the newest physics checkpoint.
    pub worlds: Option<Receiver<WorldRelease>>,
    pub stop: CancellationToken,
    pub done: tokio::sync::mpsc::Sender<()>,
    pub turns: Arc<std::sync::atomic::AtomicU64>,
    /// The actors released to the flight.
    pub actor: tokio::sync::watch::Sender<Releases<ActorSnapshot>>,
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
        .spawn(move || train(plan, links))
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

/// The world model the policy imagines in, and where the next one comes from.
struct World {
    model: PhysicsModel,
    updates: u64,
    /// Released: the feed's transitions it had trained on (0 from disk).
    taken: u64,
    source: Source,
}

enum Source {
    /// This run's physics checkpoints on disk: the newest, and which it is.
    Saved { dir: PathBuf },
    /// The physics trainer's releases; the first not yet due, and whether it has ended.
    Live {
        releases: Receiver<WorldRelease>,
        next: Option<Box<WorldRelease>>,
        ended: bool,
    },
}

impl World {
    /// Waits (taking in what the feed brings meanwhile) for the first physics model of
    /// at least `warmup` updates; `None` when stopped first. Paced, the policy's replay
    /// then begins where that model's ended.
    fn warm_up(
        plan: &PolicyPlan,
        links: &mut PolicyLinks,
        buffer: &mut ReplayBuffer,
    ) -> Result<Option<Self>, PolicyFailure> {
        let warmup = plan.config.warmup_updates;
        let turn = || {
            links
                .turns
                .fetch_add(1, std::sync::atomic::Ordering::Relaxed)
        };
        loop {
            turn();
            links.feed.drain();
            if links.stop.is_cancelled() {
                return Ok(None);
            }
            match &links.worlds {
                None => {
                    if let Some(dir) = warmed_up(&plan.data_dir, warmup, plan.since) {
                        let model = load_world(&dir)?;
                        let updates = checkpoint::read_meta(&dir).map_or(0, |m| m.updates);
                        let source = Source::Saved { dir };
                        return Ok(Some(Self {
                            model,
                            updates,
                            taken: 0,
                            source,
                        }));
                    }
                    std::thread::sleep(POLL);
                }
                Some(releases) => match releases.recv_timeout(POLL) {
                    Ok(release) if release.updates >= warmup => {
                        let taken = links.feed.taken();
                        links
                            .feed
                            .take_to(buffer, taken.max(release.taken), &links.stop);
                        let releases = links.worlds.take().expect("a live source");
                        return Ok(Some(Self {
                            model: release.model,
                            updates: release.updates,
                            taken: release.taken,
                            source: Source::Live {
                                releases,
                                next: None,
                                ended: false,
                            },
                        }));
                    }
                    Ok(_) | Err(RecvTimeoutError::Timeout) => {}
                    Err(RecvTimeoutError::Disconnected) => return Ok(None),
                },
            }
        }
    }

    /// Moves to a newer model if there is one: the newest checkpoint on disk; of the
    /// physics trainer's releases, paced, the newest trained on no more than `due`
    /// transitions (waiting until one past it has come, the one in use included, or the
    /// trainer has ended), unpaced the newest released.
    fn refresh(
        &mut self,
        plan: &PolicyPlan,
        due: Option<u64>,
        stop: &tokio_util::sync::CancellationToken,
    ) -> Result<(), PolicyFailure> {
        match &mut self.source {
            Source::Saved { dir } => {
                if let Some(newer) =
                    checkpoint::newest_since(&plan.data_dir, ModelKind::Physics, plan.since)
                    && newer != *dir
                {
                    self.model = load_world(&newer)?;
                    self.updates =
                        checkpoint::read_meta(&newer).map_or(self.updates, |m| m.updates);
                    *dir = newer;
                }
            }
            Source::Live {
                releases,
                next,
                ended,
            } => loop {
                let release = match next.take() {
                    Some(release) => *release,
                    None if due.is_some_and(|due| self.taken > due) => return Ok(()),
                    None if *ended || stop.is_cancelled() => return Ok(()),
                    None => match due {
                        Some(_) => match releases.recv_timeout(POLL) {
                            Ok(release) => release,
                            Err(RecvTimeoutError::Timeout) => continue,
                            Err(RecvTimeoutError::Disconnected) => {
                                *ended = true;
                                continue;
                            }
                        },
                        None => match releases.try_recv() {
                            Ok(release) => release,
                            Err(TryRecvError::Empty) => return Ok(()),
                            Err(TryRecvError::Disconnected) => {
                                *ended = true;
                                continue;
                            }
                        },
                    },
                };
                if due.is_some_and(|due| release.taken > due) {
                    *next = Some(Box::new(release));
                    return Ok(());
                }
                self.model = release.model;
                self.updates = release.updates;
                self.taken = release.taken;
            },
        }
        Ok(())
    }

    fn saved(&self) -> Option<PathBuf> {
        match &self.source {
            Source::Saved { dir } => Some(dir.clone()),
            Source::Live { .. } => None,
        }
    }
}

fn train(plan: PolicyPlan, mut links: PolicyLinks) -> Result<PolicySummary, PolicyFailure> {
    let mut buffer = ReplayBuffer::new(1 << 16);
    for t in plan.earlier.iter().copied() {
        pace::push(&mut buffer, t);
    }
    let Some(mut world) = World::warm_up(&plan, &mut links, &mut buffer)? else {
        return Ok(untrained(plan.resume_from));
    };
    let mut trainer = match &plan.resume_from {
        Some(dir) => super::checkpoint::load(dir)?,
        None => PolicyTrainer::new(
            plan.config.clone(),
            ActionScale {
                hover_thrust: world.model.nominal().hover_thrust,
                ..plan.scale
            },
            plan.bounds,
        ),
    };
    tracing::info!(
        world_model_updates = world.updates,
        updates = trainer.updates(),
        "the policy trains in the world model"
    );
    let start = Instant::now();
    let from_update = trainer.updates();
    let mut first_reward = None;
    let mut saved = None;
    let paced = links.feed.pacer().is_some();
    // An actor that has not trained stays off the vehicle: the first one flies after half
    // of the updates (one published at once drifts away from the origin within seconds).
    let fly_from = plan.config.updates / 2;
    while trainer.updates() < plan.config.updates && !links.stop.is_cancelled() {
        links
            .turns
            .fetch_add(1, std::sync::atomic::Ordering::Relaxed);
        links.feed.next_update(&mut buffer, &links.stop);
        if trainer.updates().is_multiple_of(RELOAD_EVERY) {
            let due = paced.then(|| links.feed.taken().saturating_sub(plan.world_delay));
            world.refresh(&plan, due, &links.stop)?;
        }
        let starts = trainer.starts(&buffer, world.model.action_memory())?;
        let stats = trainer.update(&world.model, &starts)?;
        first_reward.get_or_insert(stats.reward);
        links.reward.send_replace(stats.reward);
        let updates = trainer.updates();
        if updates >= fly_from && updates.is_multiple_of(PUBLISH_EVERY) {
            release(&links, &trainer);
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
        release(&links, &trainer);
    }
    let done = trainer.updates() - from_update;
    let wall_s = start.elapsed().as_secs_f64();
    Ok(PolicySummary {
        from_update,
        updates: trainer.updates(),
        first_reward,
        final_reward: trainer.last().map(|s| s.reward),
        world_model: world.saved(),
        world_model_updates: Some(world.updates),
        wall_s,
        ms_per_update: if done > 0 {
            wall_s * 1e3 / done as f64
        } else {
            0.0
        },
        checkpoint: saved.or(plan.resume_from),
    })
}

/// Releases the trainer's actor to the flight: paced, due from the count the flight
/// cannot reach before this update is done; unpaced, at once.
fn release(links: &PolicyLinks, trainer: &PolicyTrainer) {
    let from = links.feed.release_point();
    let actor = Arc::new(trainer.snapshot());
    links
        .actor
        .send_modify(|releases| releases.push(from, actor));
}

#[cfg(test)]
mod tests;
