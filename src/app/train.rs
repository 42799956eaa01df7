//! `falcon-companion train`: a world model from recorded data, with checkpoints, and the
//! training loop that `run` drives on its own thread while the vehicle flies.

use std::io::{IsTerminal, Write};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc::Receiver;
use std::time::Instant;

use anyhow::Context;

use super::Failure;
use crate::model::checkpoint::{self, CheckpointError};
use crate::model::train::{TrainConfig, TrainError, Trainer};
use crate::model::{ModelConfig, ModelKind, Scaling};
use crate::replay::{ReplayBuffer, Transition};

/// Where the transitions to train on come from.
#[derive(Debug, Clone, clap::Args)]
pub struct TrainArgs {
    /// Which world model.
    #[arg(long, value_enum, default_value_t = ModelKind::Physics)]
    pub model: ModelKind,
    /// Gradient updates in all (a resumed run counts the ones already done).
    #[arg(long, default_value_t = 5000)]
    pub updates: u64,
    /// The data: a data directory (its replay), a replay file, a .tlog or a .ulg.
    /// Default: the replay in --data-dir.
    #[arg(long, value_name = "DIR|FILE")]
    pub from: Option<PathBuf>,
    /// Carry on from the newest checkpoint of this model in --data-dir.
    #[arg(long)]
    pub resume: bool,
    /// Seed of the initial weights and of the sampling.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Width of the hidden layers (and of the LSTM's state). Default 64.
    #[arg(long)]
    pub hidden: Option<usize>,
    /// Save a checkpoint every this many updates (and at the end).
    #[arg(long, default_value_t = 500)]
    pub checkpoint_every: u64,
    /// Print the summary as one JSON object on stdout.
    #[arg(long)]
    pub json: bool,
}

/// What a training run did.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct TrainSummary {
    pub model: ModelKind,
    pub updates: u64,
    pub first_loss: Option<f64>,
    pub final_loss: Option<f64>,
    pub transitions: usize,
    pub wall_s: f64,
    pub ms_per_update: f64,
    pub checkpoint: Option<PathBuf>,
}

#[derive(Debug, thiserror::Error)]
pub enum TrainFailure {
    #[error(transparent)]
    Train(#[from] TrainError),
    #[error(transparent)]
    Checkpoint(#[from] CheckpointError),
}

/// Trains `trainer` to its configured updates on `buffer`, taking in what arrives on
/// `incoming` before every update (the daemon's recorder feeds it while flying),
/// checkpointing every `every` updates and at the end; stops early, with a checkpoint,
/// when `stop` is raised. `progress` sees every update.
///
/// # Errors
/// [`TrainFailure`]; the checkpoints already written are kept, and none is written from
/// weights that are not finite.
pub fn train_loop(
    trainer: &mut Trainer,
    buffer: &mut ReplayBuffer,
    data_dir: &Path,
    every: u64,
    incoming: Option<&Receiver<Transition>>,
    stop: &AtomicBool,
    mut progress: impl FnMut(&Trainer),
) -> Result<TrainSummary, TrainFailure> {
    let start = Instant::now();
    let first_update = trainer.updates();
    let mut first_loss = None;
    let mut checkpoint = None;
    let _span = tracing::info_span!("train", model = %trainer.model_config.kind).entered();
    while !trainer.done() && !stop.load(Ordering::Relaxed) {
        if let Some(incoming) = incoming {
            for transition in incoming.try_iter() {
                // Only finite transitions are ever sent; a refusal here is impossible.
                let _ = buffer.push(transition);
            }
        }
        let loss = trainer.step(buffer)?;
        first_loss.get_or_insert(loss);
        progress(trainer);
        if every > 0 && trainer.updates().is_multiple_of(every) && !trainer.done() {
            checkpoint = Some(checkpoint::save(data_dir, trainer)?);
        }
    }
    if trainer.updates() > first_update {
        checkpoint = Some(checkpoint::save(data_dir, trainer)?);
    }
    let done = trainer.updates() - first_update;
    let wall_s = start.elapsed().as_secs_f64();
    Ok(TrainSummary {
        model: trainer.model_config.kind,
        updates: trainer.updates(),
        first_loss,
        final_loss: trainer.last_loss(),
        transitions: buffer.len(),
        wall_s,
        ms_per_update: if done > 0 {
            wall_s * 1e3 / done as f64
        } else {
            0.0
        },
        checkpoint,
    })
}

/// A progress bar on a terminal, a log line every tenth otherwise.
pub(super) fn progress_reporter(total: u64, bar: bool) -> impl FnMut(&Trainer) {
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
            let _ = std::io::stderr().flush();
        } else if done.is_multiple_of((total / 10).max(1)) || done == total {
            tracing::info!(model = %trainer.model_config.kind, update = done, total, loss, "training");
        }
    }
}

pub(super) fn run_train(data_dir: &Path, args: &TrainArgs) -> Result<(), Failure> {
    if args.updates == 0 {
        return Err(Failure::usage(anyhow::anyhow!(
            "--updates must be at least 1"
        )));
    }
    let source = args.from.clone().unwrap_or_else(|| data_dir.to_owned());
    let transitions = crate::replay::read_recorded(&source).map_err(Failure::usage)?;
    let mut buffer = ReplayBuffer::holding(transitions);
    let mut trainer = if args.resume {
        let dir =
            checkpoint::newest(data_dir, Some(args.model)).map_err(|e| Failure::usage(e.into()))?;
        tracing::info!(checkpoint = %dir.display(), "resuming");
        checkpoint::resume(&dir, Some(args.updates)).map_err(|e| Failure::usage(e.into()))?
    } else {
        let defaults = ModelConfig::new(args.model);
        let model = ModelConfig {
            seed: args.seed,
            hidden: args.hidden.unwrap_or(defaults.hidden),
            ..defaults
        };
        model
            .validate()
            .map_err(|e| Failure::usage(anyhow::anyhow!("--hidden: {e}")))?;
        let train = TrainConfig {
            updates: args.updates,
            seed: args.seed,
            ..TrainConfig::default()
        };
        Trainer::new(model, train, Scaling::from_normaliser(buffer.normaliser()))
    };
    std::fs::create_dir_all(data_dir)
        .with_context(|| format!("cannot create the data directory {}", data_dir.display()))
        .map_err(Failure::usage)?;
    let stop = AtomicBool::new(false);
    let summary = train_loop(
        &mut trainer,
        &mut buffer,
        data_dir,
        args.checkpoint_every,
        None,
        &stop,
        progress_reporter(args.updates, true),
    )
    .map_err(|e| match e {
        TrainFailure::Train(TrainError::NotEnoughData { .. }) => Failure::usage(e.into()),
        _ => Failure::runtime(e.into()),
    })?;
    super::report(&summary, args.json, print_summary);
    Ok(())
}

pub(super) fn print_summary(summary: &TrainSummary) {
    println!(
        "trained the {} model to {} updates on {} transitions in {:.1} s ({:.1} ms/update), loss {:.4} -> {:.4}{}",
        summary.model,
        summary.updates,
        summary.transitions,
        summary.wall_s,
        summary.ms_per_update,
        summary.first_loss.unwrap_or(f64::NAN),
        summary.final_loss.unwrap_or(f64::NAN),
        summary
            .checkpoint
            .as_ref()
            .map(|p| format!(", checkpoint {}", p.display()))
            .unwrap_or_default()
    );
}
