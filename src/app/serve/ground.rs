//! The ground trainer of `serve`: a plain thread (burn is synchronous and CPU-bound) that
//! reads the replay as the flight writes it, keeps the books (`service.json`), and trains
//! a generation of each world model once enough new sorties are in. Each generation
//! carries on from the one flying, trains on all but the held-out share, and is judged
//! against it on that share; `models/promoted.json` names what flies.

use std::collections::VecDeque;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::Duration;

use anyhow::Context;
use tokio_util::sync::CancellationToken;

use crate::config::Config;
use crate::eval::{evaluate, id_windows};
use crate::model::checkpoint;
use crate::model::online::NewVehicle;
use crate::model::train::{TrainConfig, Trainer};
use crate::model::worker::train_loop;
use crate::model::{ModelConfig, ModelKind, Scaling, WorldModel};
use crate::replay::store;
use crate::service::gather::{Gathered, gather};
use crate::service::{Generation, Ledger, groups, judge};
use books::{Books, from_replay};
pub(in crate::app) use gauges::Gauges;
use live::predict_newest;

/// The service's books, in the data directory.
pub const LEDGER_FILE: &str = "service.json";
/// What flies, per model kind (for people and scripts; the ledger is the record).
const PROMOTED_FILE: &str = "models/promoted.json";
/// How often the replay is read for new sorties (wall time: it is the file that grows).
const POLL: Duration = Duration::from_secs(2);
/// The judgement's rollouts: the paper's short horizon, over this many held-out windows.
const JUDGED_STEPS: usize = 15;
const JUDGED_WINDOWS: usize = 64;
/// The newest flight the flying model is judged on while a sortie goes on \[s].
const PREDICTED_S: f64 = 30.0;
/// The newest flight held for that [s]: a generation that comes late (a slow machine,
/// a long training) still predicts the sorties it did not see (2 MB).
const HELD_S: f64 = 600.0;

/// The ledger in `data_dir` (empty where the service has not run).
///
/// # Errors
/// A ledger that cannot be read or is not one, named with what to do.
pub fn read_ledger(data_dir: &Path) -> anyhow::Result<Ledger> {
    let path = data_dir.join(LEDGER_FILE);
    match std::fs::read(&path) {
        Ok(bytes) => serde_json::from_slice(&bytes)
            .map(count_anew_if_older)
            .with_context(|| {
                format!(
                    "{} is not the service's ledger; move it aside to start the books anew (the \
                 replay and the checkpoints are kept)",
                    path.display()
                )
            }),
        Err(error) if error.kind() == std::io::ErrorKind::NotFound => Ok(Ledger::default()),
        Err(error) => Err(error).with_context(|| format!("cannot read {}", path.display())),
    }
}

/// Books written before they knew where their count stood counted every sortie from the
/// whole replay each time: they count them anew.
fn count_anew_if_older(mut ledger: Ledger) -> Ledger {
    if ledger.counted.is_none() {
        ledger.sorties.clear();
    }
    ledger
}

/// Writes `value` as JSON to `path` all or nothing ([`crate::durable::replace`]).
pub(super) fn write_json(path: &Path, value: &impl serde::Serialize) -> anyhow::Result<()> {
    let bytes = serde_json::to_vec_pretty(value).expect("the books serialise");
    crate::durable::replace(path, &bytes)
        .with_context(|| format!("cannot write {}", path.display()))
}

/// Starts the ground trainer; it returns once `stop` is cancelled. It counts its turns on
/// `turns` (every pause, every update), for the watchdog.
pub(super) fn spawn(
    data_dir: PathBuf,
    settings: Config,
    stop: CancellationToken,
    turns: Arc<AtomicU64>,
    gauges: Arc<Gauges>,
) -> std::io::Result<std::thread::JoinHandle<anyhow::Result<()>>> {
    std::thread::Builder::new()
        .name("ground-trainer".to_owned())
        .spawn(move || {
            super::lower_priority();
            let watch = Watch {
                stop: &stop,
                turns: &turns,
                gauges: &gauges,
            };
            run(&data_dir, &settings, &watch)
        })
}

/// The ground trainer's stop, the turns it counts for the watchdog, and the figures it
/// shows the ground station.
struct Watch<'a> {
    stop: &'a CancellationToken,
    turns: &'a AtomicU64,
    gauges: &'a Gauges,
}

impl Watch<'_> {
    fn turn(&self) {
        self.turns.fetch_add(1, Ordering::Relaxed);
    }

    fn stopped(&self) -> bool {
        self.stop.is_cancelled()
    }

    /// Waits [`POLL`], or until stopped, turning as it waits.
    fn pause(&self) {
        let deadline = std::time::Instant::now() + POLL;
        while std::time::Instant::now() < deadline && !self.stopped() {
            self.turn();
            std::thread::sleep(Duration::from_millis(100));
        }
    }
}

fn run(data_dir: &Path, settings: &Config, watch: &Watch) -> anyhow::Result<()> {
    let mut books = Books {
        ledger: read_ledger(data_dir)?,
        read_to: None,
        newest: VecDeque::new(),
        grown: false,
    };
    let replay = data_dir.join(store::REPLAY_FILE);
    // Seconds of sorties at which a kind's generation last failed: it waits for as many
    // new ones as a success would before trying again.
    let mut failed_at: std::collections::BTreeMap<ModelKind, f64> = Default::default();
    let mut policy_failed_at = None;
    // The change each kind's flying generation has adopted (its vehicle time).
    let mut adopted: std::collections::BTreeMap<ModelKind, f64> = Default::default();
    let mut flying = None;
    // The books changed but could not be written: they are written again next time.
    let mut unsaved = false;
    policy::offer(&books.ledger, watch.gauges);
    // Nothing here stops the service: what fails is said, and tried again.
    while !watch.stopped() {
        if let Err(error) = books.read_on(&replay) {
            tracing::warn!("the ground trainer cannot read the replay: {error}");
            watch.pause();
            continue;
        }
        let grown = std::mem::take(&mut books.grown);
        let mut changed = grown || unsaved;
        if grown && let Err(error) = predict_newest(&mut books, &mut flying, watch) {
            tracing::warn!("cannot judge the flying model on the newest sortie: {error:#}");
        }
        let ledger = &mut books.ledger;
        let flown_s: f64 = ledger.sorties.iter().map(|s| s.seconds).sum();
        for &kind in &settings.serve.models {
            let since = ledger
                .trained_through_s(kind)
                .max(failed_at.get(&kind).copied().unwrap_or(0.0));
            if flown_s - since < settings.serve.generation_every_s || watch.stopped() {
                continue;
            }
            let vehicle = watch
                .gauges
                .vehicle
                .borrow()
                .clone()
                .filter(|new| adopted.get(&kind) != Some(&new.since_s));
            let trained = gather(|each| from_replay(&replay, each)).and_then(|flight| {
                let plan = Plan {
                    kind,
                    flown_s,
                    vehicle: vehicle.as_ref(),
                };
                generation(data_dir, settings, ledger, plan, flight, watch)
            });
            match trained {
                Ok(Some(generation)) => {
                    if let Some(since_s) = generation.adopted_since_s
                        && generation.verdict.promoted()
                    {
                        adopted.insert(kind, since_s);
                    }
                    announce(&generation, watch.gauges);
                    ledger.record(generation);
                    changed = true;
                    if let Err(error) = write_promoted(data_dir, ledger) {
                        tracing::warn!("{error:#}");
                    }
                    prune_generations(data_dir, ledger);
                }
                Ok(None) => {}
                Err(error) => {
                    tracing::warn!(model = %kind, "the generation failed: {error:#}");
                    failed_at.insert(kind, flown_s);
                }
            }
        }
        changed |= policy::turn(
            data_dir,
            settings,
            ledger,
            flown_s,
            &mut policy_failed_at,
            watch,
        );
        if changed {
            let written = write_json(&data_dir.join(LEDGER_FILE), ledger);
            if let Err(error) = &written {
                tracing::warn!("{error:#}; the books are kept in memory and written again");
            }
            unsaved = written.is_err();
        }
        watch.pause();
    }
    Ok(())
}

/// Checkpoints kept besides the flying ones: the newest generations, for a look back.
const KEPT_GENERATIONS: u32 = 5;

/// Deletes the checkpoints of generations that neither fly nor are among the newest
/// [`KEPT_GENERATIONS`]: months of generations would otherwise fill the disk. The books
/// keep what each one scored.
pub(super) fn prune_generations(data_dir: &Path, ledger: &Ledger) {
    let newest = ledger.next_number();
    let mut flying: Vec<u32> = ledger.promoted.values().copied().collect();
    // A policy's forebear stays too: a rollback goes back to it.
    let policy = ledger.flying_policy();
    flying.extend(
        policy
            .map(|p| p.number)
            .into_iter()
            .chain(policy.and_then(|p| p.replaced)),
    );
    let numbers = ledger.generations.iter().map(|g| g.number);
    for number in numbers.chain(ledger.policies.iter().map(|p| p.number)) {
        let dir = super::generation_dir(data_dir, number);
        if number + KEPT_GENERATIONS < newest && !flying.contains(&number) && dir.exists() {
            match std::fs::remove_dir_all(&dir) {
                Ok(()) => tracing::debug!(generation = number, "checkpoint deleted"),
                Err(error) => {
                    tracing::warn!(%error, dir = %dir.display(), "cannot delete an old generation's checkpoint")
                }
            }
        }
    }
}

/// A generation's verdict to the log, and in a line to the ground station.
fn announce(generation: &Generation, gauges: &Gauges) {
    let (word, verdict) = match &generation.verdict {
        crate::service::Verdict::Promoted { why } => ("flies", format!("promoted: {why}")),
        crate::service::Verdict::Refused { why } => ("refused", format!("refused: {why}")),
    };
    gauges.notice.send_replace(format!(
        "gen {} {} {word}",
        generation.number, generation.model
    ));
    tracing::info!(
        generation = generation.number,
        model = %generation.model,
        updates = generation.updates,
        "generation {} of the {} model {verdict}",
        generation.number,
        generation.model
    );
}

/// What flies: each world model's generation by its name, and the policy's.
pub(super) fn write_promoted(data_dir: &Path, ledger: &Ledger) -> anyhow::Result<()> {
    let mut flying = serde_json::Map::new();
    for &kind in ledger.promoted.keys() {
        if let Some(generation) = ledger.flying(kind) {
            flying.insert(kind.to_string(), serde_json::to_value(generation)?);
        }
    }
    if let Some(policy) = ledger.flying_policy() {
        flying.insert("policy".to_owned(), serde_json::to_value(policy)?);
    }
    write_json(&data_dir.join(PROMOTED_FILE), &flying)
}

/// Trains and judges the next generation of `kind` on `flight` (`None` when the service
/// stopped meanwhile: a half-trained model is not judged).
/// What a generation is to be: of which model, at how many seconds of sorties, and the
/// changed vehicle it adopts, if any.
#[derive(Debug, Clone, Copy)]
struct Plan<'a> {
    kind: ModelKind,
    flown_s: f64,
    vehicle: Option<&'a NewVehicle>,
}

fn generation(
    data_dir: &Path,
    settings: &Config,
    ledger: &Ledger,
    plan: Plan<'_>,
    flight: Gathered,
    watch: &Watch,
) -> anyhow::Result<Option<Generation>> {
    let Plan {
        kind,
        flown_s,
        vehicle,
    } = plan;
    let Gathered {
        seen: mut buffer,
        held_out: judged,
    } = flight;
    let number = ledger.next_number();
    let incumbent = ledger.flying(kind);
    let trained_through = buffer
        .iter()
        .map(|t| (t.segment, t.time_s))
        .max_by(|a, b| a.0.cmp(&b.0).then(a.1.total_cmp(&b.1)));
    let mut trainer = match incumbent {
        Some(flying) => {
            let meta = checkpoint::read_meta(&flying.checkpoint)?;
            checkpoint::resume(
                &flying.checkpoint,
                Some(meta.updates + settings.serve.updates),
            )?
        }
        None => {
            let defaults = settings.vehicle.model(ModelConfig::new(kind));
            let model = ModelConfig {
                seed: u64::from(number),
                members: match kind {
                    ModelKind::Physics => settings.run.ensemble,
                    ModelKind::Rnn => 1,
                },
                ..defaults
            };
            let train = TrainConfig {
                updates: settings.serve.updates,
                seed: u64::from(number),
                ..TrainConfig::default()
            };
            Trainer::new(
                model.identified(&buffer),
                train,
                Scaling::from_normaliser(buffer.normaliser()),
            )
        }
    };
    trainer.generation = Some(number);
    if let Some(vehicle) = vehicle {
        tracing::info!(generation = number, model = %kind, since_s = vehicle.since_s, "the vehicle changed: this generation adopts it");
        trainer.adopt(vehicle);
    }
    let from_update = trainer.updates();
    tracing::info!(
        generation = number,
        model = %kind,
        from_update,
        transitions = buffer.len(),
        "training the next generation"
    );
    let dir = super::generation_dir(data_dir, number);
    let summary = train_loop(
        &mut trainer,
        &mut buffer,
        &dir,
        0,
        None,
        watch.stop,
        |_, _| watch.turn(),
    )?;
    if watch.stopped() {
        return Ok(None);
    }
    let checkpoint = summary
        .checkpoint
        .context("the generation's training saved no checkpoint")?;
    let history = trainer.model_config.history;
    let windows = id_windows(
        &judged,
        history,
        JUDGED_STEPS,
        JUDGED_WINDOWS,
        u64::from(number),
    )
    .context("too little held-out flight to judge it on")?;
    let device = crate::model::device();
    let score = |model: &WorldModel| evaluate(model, &windows, history).table;
    let candidate = score(trainer.model());
    let flying = match incumbent {
        Some(flying) => Some(score(&checkpoint::load(&flying.checkpoint, &device)?.0)),
        None => None,
    };
    let verdict = judge(&candidate, flying.as_ref());
    Ok(Some(Generation {
        number,
        model: kind,
        checkpoint,
        from_update,
        updates: trainer.updates(),
        trained_on: buffer.len(),
        sortie_seconds: flown_s,
        trained_through,
        held_out: groups(&candidate),
        incumbent: flying.as_ref().map(groups),
        adopted_since_s: vehicle.map(|v| v.since_s),
        verdict,
    }))
}

mod books;
mod gauges;
mod live;
mod policy;
#[cfg(test)]
mod tests;
