//! `falcon-companion run`, the daemon: connect, fill the replay with chirps, then keep
//! flying chirps while the world models train on their own threads from what the recorder
//! feeds them, hand the vehicle back, and report both models' rollout RMSE (the paper's
//! pipeline, Figure 3).
//!
//! Tasks and channels as ARCHITECTURE.md draws them: the flight loop (link -> telemetry
//! -> supervisor -> link) runs on the async runtime and is the only sender of setpoints;
//! every transition it records is also sent down one `mpsc` channel per trainer; each
//! trainer is a plain thread (burn is synchronous and CPU-bound, and must never stall the
//! control loop) that drains its channel before every update. A `watch` channel tells
//! the flight to hand back once every trainer is done, or on SIGINT/SIGTERM; an atomic
//! flag tells the trainers to checkpoint and stop on a signal.

use std::path::PathBuf;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU64, AtomicUsize, Ordering};
use std::sync::mpsc;
use std::time::Instant;

use super::collect::{CollectOptions, CollectSummary, Shared, collect};
use super::evaluate::{EvalReport, TestFlight, evaluate_checkpoint, print_report};
use super::train::{TrainFailure, TrainSummary, print_summary, progress_reporter, train_loop};
use super::{Failure, GRID_HZ};
use crate::autopilot::session::Session;
use crate::config::Config;
use crate::link::Address;
use crate::model::train::{TrainConfig, Trainer};
use crate::model::{ModelConfig, ModelKind, Scaling};
use crate::replay::store::ReplayWriter;
use crate::replay::{ReplayBuffer, Transition};
use mavlink::dialects::common::MavSeverity;

#[derive(Debug, Clone, clap::Args)]
pub struct RunArgs {
    /// Seconds of chirps that fill the replay before training starts (config run.fill_s,
    /// default 100, the paper's).
    #[arg(long)]
    pub fill: Option<f64>,
    /// Gradient updates per model (config run.updates, default 5000, what the paper
    /// reports after).
    #[arg(long)]
    pub updates: Option<u64>,
    /// The world models to train, comma-separated (config run.models, default both).
    #[arg(long, value_enum, value_delimiter = ',')]
    pub models: Vec<ModelKind>,
    /// Seed for the trims, the models and (with the built-in SITL) its wind and sensors.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// With the built-in SITL: vehicle seconds per wall second while filling (default:
    /// lockstep, as fast as the CPU allows; the flight then goes on at real time while the
    /// models train).
    #[arg(long)]
    pub speed: Option<f64>,
    /// The out-of-distribution test flight (.tlog, .ulg or replay file). Default with the
    /// built-in SITL: flown there; with a real vehicle: skipped unless given.
    #[arg(long, value_name = "FILE")]
    pub ood: Option<PathBuf>,
    /// Save a checkpoint every this many updates, and at the end (config
    /// run.checkpoint_every, default 500).
    #[arg(long)]
    pub checkpoint_every: Option<u64>,
    /// Print one JSON object on stdout instead of the tables.
    #[arg(long)]
    pub json: bool,
}

impl RunArgs {
    /// The defaults, as `falcon-companion run` with no flags.
    pub fn parse_default() -> Self {
        #[derive(clap::Parser)]
        struct Defaults {
            #[command(flatten)]
            args: RunArgs,
        }
        <Defaults as clap::Parser>::parse_from(["run"]).args
    }
}

/// What `run` did.
#[derive(Debug, serde::Serialize)]
pub struct RunReport {
    pub collect: CollectSummary,
    pub training: Vec<TrainSummary>,
    pub eval: Vec<EvalReport>,
    pub wall_s: f64,
}

/// `run`'s settings once flags and the config are merged (flags win).
#[derive(Debug, Clone)]
struct Plan {
    fill: f64,
    updates: u64,
    models: Vec<ModelKind>,
    checkpoint_every: u64,
    seed: u64,
    speed: Option<f64>,
    ood: Option<PathBuf>,
    json: bool,
}

impl Plan {
    fn new(args: &RunArgs, config: &Config) -> Self {
        Self {
            fill: args.fill.unwrap_or(config.run.fill_s),
            updates: args.updates.unwrap_or(config.run.updates),
            models: if args.models.is_empty() {
                config.run.models.clone()
            } else {
                args.models.clone()
            },
            checkpoint_every: args.checkpoint_every.unwrap_or(config.run.checkpoint_every),
            seed: args.seed,
            speed: args.speed,
            ood: args.ood.clone(),
            json: args.json,
        }
    }
}

fn check_args(address: &Address, args: &Plan) -> Result<(), Failure> {
    let usage = |m: &str| Err(Failure::usage(anyhow::anyhow!("{m}")));
    if !(args.fill.is_finite() && args.fill > 0.0) {
        return usage("--fill must be above zero seconds");
    }
    if args.updates == 0 {
        return usage("--updates must be at least 1");
    }
    if args.models.is_empty() {
        return usage("--models needs at least one of physics, rnn");
    }
    if args.speed.is_some_and(|s| !(s.is_finite() && s > 0.0)) {
        return usage("--speed must be above zero (1 = real time)");
    }
    if args.speed.is_some() && *address != Address::Sim {
        return Err(Failure::usage(anyhow::anyhow!(
            "--speed paces the built-in SITL; a real vehicle ({address}) flies in real time"
        )));
    }
    Ok(())
}

/// A trainer thread's ends of the channels: transitions in, its loss out (for the ground
/// station), and the flag that stops it.
struct TrainerLink {
    incoming: mpsc::Receiver<Transition>,
    loss: Arc<AtomicU64>,
    abort: Arc<AtomicBool>,
}

/// One trainer thread: waits for `fill_transitions`, then trains to the end.
fn spawn_trainer(
    kind: ModelKind,
    args: &Plan,
    data_dir: PathBuf,
    fill_transitions: usize,
    link: TrainerLink,
    on_done: impl FnOnce() + Send + 'static,
) -> std::thread::JoinHandle<Result<TrainSummary, TrainFailure>> {
    let model = ModelConfig {
        seed: args.seed,
        ..ModelConfig::new(kind)
    };
    let train = TrainConfig {
        updates: args.updates,
        seed: args.seed,
        ..TrainConfig::default()
    };
    let every = args.checkpoint_every;
    std::thread::Builder::new()
        .name(format!("train-{kind}"))
        .spawn(move || {
            let result = train_after_fill(model, train, &data_dir, every, fill_transitions, &link);
            on_done();
            result
        })
        .expect("the OS starts a thread")
}

/// Waits until `fill_transitions` have arrived on `incoming`, then trains to the end.
fn train_after_fill(
    model: ModelConfig,
    train: TrainConfig,
    data_dir: &std::path::Path,
    every: u64,
    fill_transitions: usize,
    link: &TrainerLink,
) -> Result<TrainSummary, TrainFailure> {
    let TrainerLink {
        incoming,
        loss,
        abort,
    } = link;
    let kind = model.kind;
    let mut buffer = ReplayBuffer::new(1 << 16);
    while buffer.len() < fill_transitions && !abort.load(Ordering::Relaxed) {
        match incoming.recv() {
            Ok(t) => {
                let _ = buffer.push(t);
            }
            // The flight ended before the replay was full.
            Err(mpsc::RecvError) => break,
        }
    }
    tracing::info!(model = %kind, transitions = buffer.len(), "replay filled, training");
    let scaling = Scaling::from_normaliser(buffer.normaliser());
    let mut trainer = Trainer::new(model, train, scaling);
    // Two trainers share the terminal: log lines, not bars.
    let mut progress = progress_reporter(trainer.config.updates, false);
    train_loop(
        &mut trainer,
        &mut buffer,
        data_dir,
        every,
        Some(incoming),
        abort,
        |t: &Trainer| {
            // The flight loop shows it to the ground station.
            loss.store(
                t.last_loss().unwrap_or(f64::NAN).to_bits(),
                Ordering::Relaxed,
            );
            progress(t);
        },
    )
}

pub(super) fn run_daemon(
    address: Address,
    settings: &Config,
    args: &RunArgs,
) -> Result<(), Failure> {
    let data_dir = settings.data_dir.clone();
    let plan = Plan::new(args, settings);
    let args = &plan;
    check_args(&address, args)?;
    let notice = if address == Address::Sim {
        format!(
            "falcon-companion: no vehicle given, flying the built-in SITL (PX4, quad-X, seed {}): {} s of chirps, then {} updates of {} while it flies on",
            args.seed,
            args.fill,
            args.updates,
            names(&args.models)
        )
    } else {
        format!("falcon-companion: flying {address}")
    };
    if args.json {
        tracing::info!("{notice}");
    } else {
        println!("{notice}");
    }
    let wall = Instant::now();
    let mut config = super::link_config(address.clone(), Some(data_dir.clone()), settings)?;
    config.sim_speed = args.speed;
    config.sim.sim.seed = args.seed;
    let replay = data_dir.join(super::replay::REPLAY_FILE);
    let (mut writer, loaded) = ReplayWriter::open(&replay).map_err(|e| Failure::usage(e.into()))?;
    let first_segment = loaded.next_segment();
    let options = CollectOptions {
        duration_s: f64::INFINITY,
        schedule: settings.schedule(args.seed),
        limits: settings.limits(),
        fill_s: Some(args.fill),
        realtime_after_fill: address == Address::Sim && args.speed.is_none(),
        ..CollectOptions::default()
    };
    let fill_transitions = (args.fill * GRID_HZ * 0.95) as usize;
    let abort = Arc::new(AtomicBool::new(false));
    let (stop_tx, stop) = tokio::sync::watch::channel(false);
    let stop_tx = Arc::new(stop_tx);
    let remaining = Arc::new(AtomicUsize::new(args.models.len()));
    let mut shared = Shared {
        ground_systems: Some(settings.link.ground_system_ids.clone()),
        ..Shared::default()
    };
    let mut trainers = Vec::new();
    for &kind in &args.models {
        let (tx, rx) = mpsc::channel();
        shared.taps.push(tx);
        let loss = Arc::new(AtomicU64::new(f64::NAN.to_bits()));
        shared.gauges.push((loss_gauge(kind), loss.clone()));
        let (stop_tx, remaining) = (stop_tx.clone(), remaining.clone());
        trainers.push((
            kind,
            spawn_trainer(
                kind,
                args,
                data_dir.clone(),
                fill_transitions,
                TrainerLink {
                    incoming: rx,
                    loss,
                    abort: abort.clone(),
                },
                move || {
                    if remaining.fetch_sub(1, Ordering::SeqCst) == 1 {
                        tracing::info!("every model has trained; handing the vehicle back");
                        stop_tx.send_replace(true);
                    }
                },
            ),
        ));
    }
    let notifier = super::notify::Notifier::from_env();
    let flight = super::runtime()?.block_on(async {
        let (signal_stop, signal_abort) = (stop_tx.clone(), abort.clone());
        tokio::spawn(async move {
            super::sim::shutdown_signal().await;
            tracing::warn!("signal: checkpointing the models and handing the vehicle back");
            signal_abort.store(true, Ordering::Relaxed);
            signal_stop.send_replace(true);
        });
        let link = crate::link::Link::open(config)
            .await
            .map_err(|e| Failure::runtime(e.into()))?;
        let mut session = Session::new(link, GRID_HZ);
        notifier.watch(session.liveness());
        notifier.ready(&format!("flying {address}: filling the replay"));
        let flown = collect(
            &mut session,
            &mut writer,
            first_segment,
            &replay,
            &options,
            shared,
            &stop,
        )
        .await;
        notifier.status("vehicle handed back; finishing training and evaluating");
        // Whatever the flight did, the trainers stop and keep their checkpoints.
        if flown.is_err() {
            abort.store(true, Ordering::Relaxed);
        }
        let mut training = Vec::new();
        let mut failures = Vec::new();
        for (kind, handle) in trainers {
            match handle.join() {
                Ok(Ok(summary)) => training.push(summary),
                Ok(Err(error)) => failures.push(format!("{kind}: {error}")),
                Err(_) => failures.push(format!("{kind}: the training thread panicked")),
            }
        }
        let collected = match flown {
            Ok(collected) => collected,
            Err(error) => {
                tell_ground_error(&mut session, &format!("error: {error}"));
                return Err(Failure::runtime(error.into()));
            }
        };
        if !failures.is_empty() {
            let hint = if failures.iter().any(|f| f.contains("contiguous")) {
                " (interrupts cut the replay short: see `replay info`)"
            } else {
                ""
            };
            tell_ground_error(&mut session, &format!("training failed: {}", failures[0]));
            return Err(Failure::runtime(anyhow::anyhow!(
                "training failed: {}{hint}",
                failures.join("; ")
            )));
        }
        let eval = evaluate_all(&training, &data_dir, args, address == Address::Sim)?;
        report_to_ground(&mut session, &eval).await;
        Ok((collected, training, eval))
    });
    let (collect, training, eval) = flight?;
    let report = RunReport {
        collect,
        training,
        eval,
        wall_s: wall.elapsed().as_secs_f64(),
    };
    notifier.stopping();
    super::report(&report, args.json, print_run);
    Ok(())
}

/// The NAMED_VALUE_FLOAT name of a model's training loss (10 characters at most).
fn loss_gauge(kind: ModelKind) -> &'static str {
    match kind {
        ModelKind::Physics => "loss_phys",
        ModelKind::Rnn => "loss_rnn",
    }
}

/// Both tables for every trained checkpoint.
fn evaluate_all(
    training: &[TrainSummary],
    data_dir: &std::path::Path,
    args: &Plan,
    built_in: bool,
) -> Result<Vec<EvalReport>, Failure> {
    let test_flight = TestFlight::choose(args.ood.as_deref(), built_in);
    training
        .iter()
        .filter_map(|summary| summary.checkpoint.as_ref())
        .map(|dir| {
            evaluate_checkpoint(dir, data_dir, test_flight, 64, args.seed).map_err(Failure::runtime)
        })
        .collect()
}

/// The models' in-distribution RMSE to the ground station, as NAMED_VALUE_FLOAT (for its
/// graphs) and one STATUSTEXT each; a second of pumping lets them go out.
async fn report_to_ground(session: &mut Session, eval: &[EvalReport]) {
    let time_boot_ms = (session.vehicle_time_s() * 1e3) as u32;
    for report in eval {
        let prefix = match report.model {
            ModelKind::Physics => "phys",
            ModelKind::Rnn => "rnn",
        };
        let [position, velocity, attitude, rates] = report.id.overall();
        let mut sent = Ok(());
        for (what, value) in [
            ("pos", position),
            ("vel", velocity),
            ("att", attitude),
            ("rate", rates),
        ] {
            sent = sent.and(session.send_own(&super::gcs::named_value(
                time_boot_ms,
                &format!("{prefix}_{what}"),
                value,
            )));
        }
        let text = format!(
            "{} RMSE pos {position:.2} vel {velocity:.2} att {attitude:.3}",
            report.model
        );
        if let Err(error) = sent.and(session.announce(MavSeverity::MAV_SEVERITY_INFO, &text)) {
            tracing::warn!(%error, "could not tell the ground station the model RMSE");
        }
    }
    if let Err(error) = session.run_for(1.0).await {
        tracing::debug!(%error, "the link ended before the report went out");
    }
}

/// An error for the ground station (best effort: the link may be what failed).
fn tell_ground_error(session: &mut Session, text: &str) {
    if let Err(error) = session.announce(MavSeverity::MAV_SEVERITY_ERROR, text) {
        tracing::debug!(%error, "could not tell the ground station: {text}");
    }
}

fn names(models: &[ModelKind]) -> String {
    models
        .iter()
        .map(|m| m.name())
        .collect::<Vec<_>>()
        .join(" and ")
}

fn print_run(report: &RunReport) {
    super::collect::print_summary("flew", &report.collect);
    for summary in &report.training {
        print_summary(summary);
    }
    for eval in &report.eval {
        println!();
        print_report(eval);
    }
    println!("\ndone in {:.0} s", report.wall_s);
}
