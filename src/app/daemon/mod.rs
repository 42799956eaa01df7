//! `falcon-companion run`, the daemon: connect, fill the replay with chirps, then keep
//! flying chirps while the world models train on their own threads from what the recorder
//! feeds them, hand the vehicle back, and report both models' rollout RMSE (the paper's
//! pipeline, Figure 3).
//!
//! Tasks and channels as ARCHITECTURE.md draws them: the flight loop (link -> telemetry
//! -> supervisor -> link) runs on the async runtime and is the only sender of setpoints;
//! every transition it records is also offered, without ever blocking, to one bounded
//! channel per trainer; each trainer is a plain thread (`model::worker`) that drains its
//! channel before every update and publishes its loss on a `watch` channel. One
//! cancellation token stops everything on SIGINT/SIGTERM (the trainers checkpoint, the
//! flight hands back); a child of it stops the flight once the last trainer is done.

use std::path::PathBuf;
use std::time::Instant;

use anyhow::anyhow;

mod evaluation;
mod plan;
mod policy;
mod restart;
mod trainers;

use evaluation::{Flights, HELD_OUT_FILE, evaluate_all, fly_held_out, ground_results};
pub(super) use plan::Plan;
use plan::check_args;
use restart::{engagement, finish, show_finished};

use super::Failure;
use super::evaluate::policy::PolicyComparison;
use super::evaluate::{EvalReport, print_report};
use super::run_state::{self, Phase, RunState};
use super::say;
use super::train::print_summary;
use crate::config::Config;
use crate::flight::{FlightOptions, FlightSummary, PilotFeed, TrackPlan, fly, report};
use crate::link::Address;
use crate::link::tlog::utc_text;
use crate::model::ModelKind;
use crate::model::worker::TrainSummary;
use crate::policy::worker::PolicySummary;
use crate::replay::recorder::Recorder;
use crate::replay::store::ReplayWriter;
use crate::systemd::Liveness;
use crate::telemetry::GRID_HZ;
use trainers::{Resumed, Trainers, training_failed};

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
    /// With the built-in SITL: vehicle seconds per wall second (default: lockstep, as fast
    /// as the CPU allows while filling, then at the pace of training, each trainer's
    /// run.*_updates_per_s, so that a seed gives the same run on any machine).
    #[arg(long)]
    pub speed: Option<f64>,
    /// The out-of-distribution test flight (.tlog, .ulg, DataFlash .bin or replay file). Default with the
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
    /// Start a new run although the data directory holds one, finished or not (a
    /// restarted run otherwise resumes, and a finished one is not redone). The replay and
    /// checkpoints are kept; the new run trains on what it records itself.
    #[arg(long)]
    pub new: bool,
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
    /// The phase a run restarted in the middle was resumed from.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub resumed: Option<&'static str>,
    pub collect: FlightSummary,
    pub training: Vec<TrainSummary>,
    pub eval: Vec<EvalReport>,
    /// The policy's training, when it trained.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub policy_training: Option<PolicySummary>,
    /// The policy against the autopilot's velocity controller on the same schedule (with
    /// the built-in SITL, once the policy has trained): `policy` and `autopilot`.
    #[serde(flatten)]
    pub policy: Option<PolicyComparison>,
    /// How the model follows a change of the vehicle (with the built-in SITL,
    /// `run.adapt_seeds` of them): `eval --adapt`'s report.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub adaptation: Option<crate::eval::adapt::AdaptReport>,
    pub wall_s: f64,
}

pub(super) fn run_daemon(
    address: Address,
    settings: &Config,
    args: &RunArgs,
) -> Result<(), Failure> {
    let data_dir = settings.data_dir.clone();
    let plan = Plan::new(args, settings, address == Address::Sim);
    check_args(&address, &plan)?;
    super::writable_data_dir(&data_dir)?;
    let replay = data_dir.join(super::replay::REPLAY_FILE);
    let (writer, loaded) = ReplayWriter::open(&replay).map_err(|e| Failure::usage(e.into()))?;
    let built_in_vehicle = address == Address::Sim;
    let earlier = if args.new {
        None
    } else {
        run_state::load(&data_dir).map_err(|e| Failure::usage(e.into()))?
    };
    let (mut state, resumed) = match earlier {
        Some(state) if matches!(state.phase, Phase::Done { .. }) && !built_in_vehicle => {
            return show_finished(&data_dir, &state, plan.json);
        }
        Some(state) if !matches!(state.phase, Phase::Done { .. }) => {
            let resumed = Resumed {
                transitions: loaded
                    .transitions
                    .iter()
                    .filter(|t| t.segment >= state.first_segment)
                    .cloned()
                    .collect(),
                started: state.started(),
            };
            (state, Some(resumed))
        }
        // No run yet, `--new`, or a finished run on the built-in SITL, whose vehicle is
        // born with this process: `run` on it stays one command that can be run again.
        _ => {
            let mut state = RunState::begin(loaded.next_segment());
            state
                .enter(Phase::Flying, &data_dir)
                .map_err(|e| Failure::usage(e.into()))?;
            (state, None)
        }
    };
    let resumed_phase = resumed.as_ref().map(|_| state.phase.name());
    let notice = match (&resumed, built_in_vehicle) {
        (Some(resumed), _) => format!(
            "falcon-companion: resuming the run begun {} in {} (phase {}): training on from its {} recorded transitions and its checkpoints{}",
            utc_text(resumed.started),
            data_dir.display(),
            state.phase.name(),
            resumed.transitions.len(),
            if built_in_vehicle {
                ""
            } else {
                "; the vehicle is flown only once it is handed over again"
            }
        ),
        (None, true) => format!(
            "falcon-companion: no vehicle given, flying the built-in SITL (PX4, quad-X, seed {}): {} s of chirps, then {} updates of {} while it flies on",
            plan.seed,
            plan.fill,
            plan.updates,
            names(&plan.models)
        ),
        (None, false) => format!("falcon-companion: flying {address}"),
    };
    if plan.json {
        tracing::info!("{notice}");
    } else {
        super::emit(&format!("{notice}\n"))?;
    }
    let wall = Instant::now();
    let config = super::link_config(address.clone(), Some(data_dir.clone()), settings)?;
    let mut built_in = super::vehicle::BuiltIn {
        speed: plan.speed,
        ..Default::default()
    };
    built_in.config.sim.seed = plan.seed;
    let mut recorder =
        Recorder::new(writer, loaded.next_segment()).with_budget(settings.replay.max_bytes);
    let recorded_before = resumed.as_ref().map_or(0, |r| r.transitions.len());
    let options = FlightOptions {
        duration_s: f64::INFINITY,
        settings: settings.clone(),
        engage: engagement(settings, &address, resumed.is_some()),
        seed: plan.seed,
        fill_s: Some((plan.fill - recorded_before as f64 / GRID_HZ).max(0.0)),
        // What this run trains on: a resumed run's trims go where its own data is thin.
        flown_s: resumed
            .as_ref()
            .map(|r| crate::replay::Coverage::of(&r.transitions).speed_s())
            .unwrap_or_default(),
        ..FlightOptions::default()
    };
    let notifier = crate::systemd::Notifier::from_env();
    let (collect, training, eval, policy_training, policy, adaptation) = super::with_vehicle(
        config,
        built_in,
        "checkpointing the models and handing the vehicle back",
        async |session, shutdown| {
            let liveness = Liveness::default();
            if let Some(reader) = session.link().reader_turns() {
                liveness.watch("link", &reader);
            }
            notifier.watch(liveness.clone(), &shutdown.token, &shutdown.tasks);
            let mut policy_training = None;
            let (collected, training) = match &state.phase {
                Phase::Evaluating { training } => {
                    notifier.ready("resumed: evaluating the trained models");
                    let collected = FlightSummary {
                        replay: replay.clone(),
                        ..FlightSummary::default()
                    };
                    (collected, training.clone())
                }
                _ => {
                    liveness.watch("flight", &session.liveness());
                    let mut trainers = Trainers::start(
                        &plan,
                        &data_dir,
                        &mut recorder,
                        shutdown,
                        &liveness,
                        resumed.as_ref(),
                    )?;
                    notifier.ready(&format!("flying {address}: filling the replay"));
                    let gauges = trainers.gauges.clone();
                    let flight_stop = trainers.flight_stop.clone();
                    let options = FlightOptions {
                        model: trainers.model.clone(),
                        pace: trainers.pace.clone(),
                        vehicle: Some(trainers.vehicle.clone()),
                        track: trainers.policy.as_ref().map(|p| TrackPlan {
                            targets: plan.policy.targets(),
                            pilot: PilotFeed::Policy(p.actor.clone()),
                            settled_start: false,
                        }),
                        ..options.clone()
                    };
                    let policy_thread = trainers.policy.take();
                    let flown = fly(session, &mut recorder, &options, &gauges, &flight_stop).await;
                    // The session lives on (for the report) but its loop is done.
                    liveness.forget("flight");
                    notifier.status("vehicle handed back; finishing training and evaluating");
                    state.enter(Phase::Training, &data_dir)?;
                    if flown.is_err() {
                        // Whatever the flight did, the trainers stop and keep their checkpoints.
                        shutdown.token.cancel();
                    }
                    let joined = tokio::task::spawn_blocking(move || {
                        let policy = policy_thread.map(|p| p.handle.join());
                        (trainers.join(), policy)
                    });
                    let (training, policy) = session.idle_until(joined).await?;
                    policy_training = policy::joined(session, policy)?;
                    let collected = match flown {
                        Ok(collected) => collected,
                        Err(error) => {
                            report::error(session, &format!("error: {error}"));
                            return Err(error.into());
                        }
                    };
                    match training {
                        Ok(training) => (collected, training),
                        Err(failures) => {
                            let (kind, first) = &failures[0];
                            report::error(session, &format!("training failed: {kind}: {first}"));
                            return Err(anyhow!(training_failed(&failures)));
                        }
                    }
                }
            };
            let held_out = data_dir.join(HELD_OUT_FILE);
            let trained = training.iter().all(|t| t.updates >= plan.updates);
            if built_in_vehicle && trained && matches!(state.phase, Phase::Training) {
                fly_held_out(session, &held_out, &options, &shutdown.token).await?;
            }
            let held_out = (built_in_vehicle && held_out.exists()).then_some(held_out);
            // A run stopped before its trainers finished resumes training at its next start.
            if trained {
                state.enter(
                    Phase::Evaluating {
                        training: training.clone(),
                    },
                    &data_dir,
                )?;
            }
            let evaluating = std::sync::Arc::default();
            liveness.watch("evaluation", &evaluating);
            let evaluation = {
                let (training, data_dir, plan) = (training.clone(), data_dir.clone(), plan.clone());
                tokio::task::spawn_blocking(move || {
                    let flights = Flights {
                        built_in: built_in_vehicle,
                        held_out: held_out.as_deref(),
                    };
                    evaluate_all(&training, &data_dir, &plan, flights, &evaluating)
                })
            };
            let eval = session.idle_until(evaluation).await??;
            notifier.status("evaluated; reporting to the ground station");
            report::results(session, &ground_results(&eval)).await;
            let trained_policy = policy_training.as_ref().and_then(|p| p.checkpoint.clone());
            let policy = match trained_policy {
                Some(dir) if built_in_vehicle => {
                    notifier.status("flying the policy and the autopilot on the schedule");
                    Some(
                        policy::fly_checkpoint(session, &data_dir, &options, dir, &shutdown.token)
                            .await?,
                    )
                }
                _ => None,
            };
            let seeds = settings.run.adapt_seeds;
            let adaptation = if built_in_vehicle && seeds > 0 {
                notifier.status("flying the scripted changes of the vehicle");
                let turns = std::sync::Arc::<std::sync::atomic::AtomicU64>::default();
                liveness.watch("adaptation", &turns);
                let data_dir = data_dir.clone();
                let report = tokio::task::spawn_blocking(move || {
                    crate::app::evaluate::adapt::adaptation(seeds, &data_dir, &|| {
                        turns.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
                    })
                });
                Some(session.idle_until(report).await??)
            } else {
                None
            };
            Ok((
                collected,
                training,
                eval,
                policy_training,
                policy,
                adaptation,
            ))
        },
    )?;
    let report = RunReport {
        resumed: resumed_phase,
        collect,
        training,
        eval,
        policy_training,
        policy,
        adaptation,
        wall_s: wall.elapsed().as_secs_f64(),
    };
    if matches!(state.phase, Phase::Evaluating { .. }) {
        finish(&mut state, &report, &data_dir)?;
    }
    notifier.stopping();
    super::report(&report, plan.json, print_run)
}

fn names(models: &[ModelKind]) -> String {
    models
        .iter()
        .map(|m| m.name())
        .collect::<Vec<_>>()
        .join(" and ")
}

fn print_run(report: &RunReport, out: &mut String) {
    super::collect::print_summary("flew", &report.collect, out);
    for summary in &report.training {
        print_summary(summary, out);
    }
    for eval in &report.eval {
        say!(out);
        print_report(eval, out);
    }
    policy::print(report.policy_training.as_ref(), report.policy.as_ref(), out);
    if let Some(adaptation) = &report.adaptation {
        say!(out, "\n{adaptation}");
    }
    say!(out, "\ndone in {:.0} s", report.wall_s);
}
