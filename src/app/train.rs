//! `falcon-companion train`: a world model from recorded data, with checkpoints.

use std::path::{Path, PathBuf};

use tokio_util::sync::CancellationToken;

use super::Failure;
use super::say;
use crate::config::VehicleSection;
use crate::model::checkpoint;
use crate::model::train::{TrainConfig, TrainError, Trainer};
use crate::model::worker::{TrainFailure, TrainSummary, progress_reporter, train_loop};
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
    /// The data: a data directory (its replay), a replay file, a .tlog, a .ulg or a DataFlash .bin.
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
    /// Members of the physics model's ensemble (config run.ensemble, default 5; the rnn
    /// is one model).
    #[arg(long)]
    pub ensemble: Option<usize>,
    /// Save a checkpoint every this many updates (and at the end).
    #[arg(long, default_value_t = 500)]
    pub checkpoint_every: u64,
    /// Print the summary as one JSON object on stdout.
    #[arg(long)]
    pub json: bool,
    /// Train the policy instead: the actor-critic in the imagination of the newest physics
    /// checkpoint in --data-dir, from the states of the data; `--updates` counts policy
    /// updates, `--resume` carries on from the newest policy checkpoint, the rest of the
    /// hyperparameters are `[policy]`'s. `eval --policy` flies the result.
    #[arg(long, conflicts_with_all = ["model", "hidden", "ensemble"])]
    pub policy: bool,
}

/// Refuses `args` that train nothing and a `data_dir` that cannot take a checkpoint, before
/// any work.
fn fit_for_training(data_dir: &Path, args: &TrainArgs) -> Result<(), Failure> {
    if args.updates == 0 {
        return Err(Failure::usage(anyhow::anyhow!(
            "--updates must be at least 1"
        )));
    }
    super::writable_data_dir(data_dir)
}

/// The transitions `args` names (`--from`, else the replay in `data_dir`).
fn recorded(data_dir: &Path, args: &TrainArgs) -> Result<Vec<Transition>, Failure> {
    let source = args.from.clone().unwrap_or_else(|| data_dir.to_owned());
    crate::replay::read_recorded(&source).map_err(|e| Failure::usage(e.into()))
}

pub(super) fn run_train(
    data_dir: &Path,
    vehicle: &VehicleSection,
    ensemble: usize,
    args: &TrainArgs,
) -> Result<(), Failure> {
    fit_for_training(data_dir, args)?;
    let transitions = recorded(data_dir, args)?;
    let mut buffer = ReplayBuffer::holding(transitions);
    let mut trainer = if args.resume {
        let dir =
            checkpoint::newest(data_dir, Some(args.model)).map_err(|e| Failure::usage(e.into()))?;
        tracing::info!(checkpoint = %dir.display(), "resuming");
        checkpoint::resume(&dir, Some(args.updates)).map_err(|e| Failure::usage(e.into()))?
    } else {
        let defaults = vehicle.model(ModelConfig::new(args.model));
        let model = ModelConfig {
            seed: args.seed,
            hidden: args.hidden.unwrap_or(defaults.hidden),
            members: match args.model {
                ModelKind::Physics => args.ensemble.unwrap_or(ensemble),
                ModelKind::Rnn => args.ensemble.unwrap_or(1),
            },
            ..defaults
        };
        model
            .validate()
            .map_err(|e| Failure::usage(anyhow::anyhow!("{e}")))?;
        let train = TrainConfig {
            updates: args.updates,
            seed: args.seed,
            ..TrainConfig::default()
        };
        Trainer::new(
            model.identified(&buffer),
            train,
            Scaling::from_normaliser(buffer.normaliser()),
        )
    };
    if let Some(from) = &args.from
        && from.canonicalize().ok() != data_dir.canonicalize().ok()
    {
        trainer.trained_from = Some(from.canonicalize().unwrap_or_else(|_| from.clone()));
    }
    // Nothing stops an offline run early but the process ending.
    let stop = CancellationToken::new();
    let summary = train_loop(
        &mut trainer,
        &mut buffer,
        data_dir,
        args.checkpoint_every,
        None,
        &stop,
        {
            let mut bar = progress_reporter(args.updates, true);
            move |t: &mut Trainer, _: Option<&crate::replay::pace::Feed>| bar(t)
        },
    )
    .map_err(|e| match e {
        TrainFailure::Train(TrainError::NotEnoughData { .. }) => Failure::usage(e.into()),
        _ => Failure::runtime(e.into()),
    })?;
    super::report(&summary, args.json, print_summary)
}

/// `train --policy`: the policy's trainer thread, as `run` starts it, on recorded data and a
/// finished world model (the thread itself, so that offline training is the same training).
pub(super) fn run_train_policy(
    data_dir: &Path,
    config: &crate::config::Config,
    args: &TrainArgs,
) -> Result<(), Failure> {
    use crate::policy::worker::{PolicyLinks, PolicyPlan, spawn};
    fit_for_training(data_dir, args)?;
    checkpoint::newest(data_dir, Some(ModelKind::Physics)).map_err(|e| {
        Failure::usage(anyhow::anyhow!(
            "{e}: the policy trains in a physics model's imagination; train one first \
             (`falcon-companion train --model physics`)"
        ))
    })?;
    let resume_from = if args.resume {
        let dir =
            crate::policy::checkpoint::newest(data_dir).map_err(|e| Failure::usage(e.into()))?;
        tracing::info!(checkpoint = %dir.display(), "resuming");
        Some(dir)
    } else {
        None
    };
    let transitions = recorded(data_dir, args)?;
    let plan = PolicyPlan {
        config: crate::policy::PolicyConfig {
            updates: args.updates,
            seed: args.seed,
            // The world model is finished: any physics checkpoint will do.
            warmup_updates: 0,
            ..config.policy.clone()
        },
        scale: crate::policy::task::ActionScale::spanning(&config.limits().envelope),
        bounds: crate::policy::task::Bounds::of(&config.limits()),
        data_dir: data_dir.to_owned(),
        checkpoint_every: args.checkpoint_every,
        earlier: transitions,
        resume_from,
        since: std::time::SystemTime::UNIX_EPOCH,
        world_delay: 0,
    };
    // Nothing is recorded while it trains and nothing stops it but the process ending.
    let (_feed, incoming) = std::sync::mpsc::sync_channel(1);
    let (done, _all_done) = tokio::sync::mpsc::channel(1);
    let links = PolicyLinks {
        feed: crate::replay::pace::Feed::unpaced(incoming),
        worlds: None,
        stop: CancellationToken::new(),
        done,
        turns: std::sync::Arc::default(),
        actor: tokio::sync::watch::channel(Default::default()).0,
        reward: tokio::sync::watch::channel(f64::NAN).0,
    };
    let summary = spawn(plan, links)
        .map_err(|e| Failure::runtime(anyhow::anyhow!("cannot start the policy's trainer: {e}")))?
        .join()
        .map_err(|_| Failure::runtime(anyhow::anyhow!("the policy's trainer panicked")))?
        .map_err(|e| match e {
            crate::policy::worker::PolicyFailure::Train(
                crate::policy::train::PolicyError::NotEnoughData(_),
            ) => Failure::usage(e.into()),
            _ => Failure::runtime(e.into()),
        })?;
    super::report(&summary, args.json, print_policy_summary)
}

/// " (on from N)" for a resumed training, nothing for a fresh one.
fn on_from(from_update: u64) -> String {
    if from_update > 0 {
        format!(" (on from {from_update})")
    } else {
        String::new()
    }
}

/// ", checkpoint DIR" when one was saved.
fn saved_in(checkpoint: Option<&Path>) -> String {
    checkpoint
        .map(|p| format!(", checkpoint {}", p.display()))
        .unwrap_or_default()
}

fn print_policy_summary(summary: &crate::policy::worker::PolicySummary, out: &mut String) {
    say!(
        out,
        "trained the policy to {} updates{} in {:.1} s ({:.1} ms/update) in {}, imagined reward per step {:.3} -> {:.3}{}",
        summary.updates,
        on_from(summary.from_update),
        summary.wall_s,
        summary.ms_per_update,
        summary
            .world_model
            .as_ref()
            .map_or_else(|| "no world model".to_owned(), |p| p.display().to_string()),
        summary.first_reward.unwrap_or(f64::NAN),
        summary.final_reward.unwrap_or(f64::NAN),
        saved_in(summary.checkpoint.as_deref())
    );
}

pub(super) fn print_summary(summary: &TrainSummary, out: &mut String) {
    say!(
        out,
        "trained the {} model to {} updates{} on {} transitions in {:.1} s ({:.1} ms/update), loss {:.4} -> {:.4}{}{}",
        summary.model,
        summary.updates,
        on_from(summary.from_update),
        summary.transitions,
        summary.wall_s,
        summary.ms_per_update,
        summary.first_loss.unwrap_or(f64::NAN),
        summary.final_loss.unwrap_or(f64::NAN),
        residual(summary.residual_scale),
        saved_in(summary.checkpoint.as_deref())
    );
    for adopted in &summary.adopted {
        let thrust = adopted
            .thrust_n
            .map_or_else(String::new, |n| format!(" (thrust per command {n:.1} N)"));
        say!(
            out,
            "  the vehicle changed at {:.1} s: from update {} it flew the new vehicle{thrust} and trained on what came after",
            adopted.since_s,
            adopted.update
        );
    }
}

/// Where the residual flies at less than its whole bound, how much of it.
fn residual(scale: Option<f64>) -> String {
    match scale {
        Some(share) if share < 1.0 => format!(
            ", residual flown at {share} of its bound (the replay's 128-step rollouts were \
             better with less)"
        ),
        _ => String::new(),
    }
}
