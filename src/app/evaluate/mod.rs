//! `falcon-companion eval`: the paper's tables (in- and out-of-distribution rollout RMSE)
//! and error-over-time plots for a checkpoint.

use std::path::{Path, PathBuf};

use anyhow::Context;

use super::Failure;
use crate::eval::{self, Calibration, ID_STEPS, OOD_STEPS, RmseTable, ood};

pub mod adapt;
pub mod policy;
mod report;
use crate::model::ModelKind;
use crate::model::checkpoint;
use crate::replay::ReplayBuffer;
use crate::sim::transition::{self, Manoeuvre};
pub(super) use report::print_report;

#[derive(Debug, Clone, clap::Args)]
pub struct EvalArgs {
    /// The checkpoint directory. Default: the newest one in --data-dir (of --model, when
    /// given).
    #[arg(long, value_name = "DIR")]
    pub checkpoint: Option<PathBuf>,
    /// Evaluate the newest checkpoint of this model.
    #[arg(long, value_enum)]
    pub model: Option<ModelKind>,
    /// The out-of-distribution test flight (.tlog, .ulg, DataFlash .bin or a replay file): a
    /// hover-to-forward transition. Default: flown now on the built-in SITL. The window
    /// scored is the manoeuvre found in it (where the speed changes most), or the first
    /// one inside --from/--to; the output says which.
    #[arg(long, value_name = "FILE")]
    pub ood: Option<PathBuf>,
    /// With --ood: score the first window that starts at or after this vehicle time, in seconds.
    #[arg(long, value_name = "S", requires = "ood")]
    pub from: Option<f64>,
    /// With --ood: ... and ends by this vehicle time, in seconds.
    #[arg(long, value_name = "S", requires = "ood")]
    pub to: Option<f64>,
    /// A held-out flight the model never saw (.tlog, .ulg, DataFlash .bin or a replay file): the
    /// in-distribution tables again, sampled from it instead of the replay.
    #[arg(long, value_name = "FILE")]
    pub test: Option<PathBuf>,
    /// In-distribution rollouts sampled from the replay.
    #[arg(long, default_value_t = 64)]
    pub rollouts: usize,
    /// Seed of the sampled rollouts (and of the SITL's test flight).
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Fly the newest policy checkpoint (or --checkpoint DIR of one) and the autopilot's
    /// velocity controller on the policy's command schedule, one pass each, and report
    /// them side by side (on the built-in SITL unless --connect names a vehicle).
    #[arg(long)]
    pub policy: bool,
    /// How the model follows a change of the vehicle: the built-in SITL flies a payload
    /// pick-up, a motor losing 30 % (a step and a 60 s ramp) and a change of the steady
    /// wind, each over --seeds seeds, and the report says when each was detected and
    /// how the 15-step error of the model identified before and of the online estimate
    /// went (`adaptation` in --json). Needs no checkpoint.
    #[arg(long, conflicts_with_all = ["policy", "ood", "test", "checkpoint"])]
    pub adapt: bool,
    /// --adapt: the seeds each change is flown with.
    #[arg(long, default_value_t = 20, requires = "adapt")]
    pub seeds: u64,
    /// Print one JSON object on stdout.
    #[arg(long)]
    pub json: bool,
}

/// What `eval` reports.
#[derive(Debug, Clone, serde::Serialize)]
pub struct EvalReport {
    pub model: ModelKind,
    pub checkpoint: PathBuf,
    pub updates: u64,
    /// Members of the ensemble (1: a single model).
    pub members: usize,
    pub id: RmseTable,
    /// The same rollouts at the horizon a policy imagines ([`SHORT_STEPS`]).
    pub id_short: RmseTable,
    /// A physics model's nominal part flown on the recorded body rates over the same
    /// rollouts ([`eval::reference`]): how much of the error the grid leaves.
    pub id_on_recorded_rates: Option<RmseTable>,
    /// A physics model's nominal part alone, flown on the recorded commands over the same
    /// rollouts ([`eval::reference::nominal_alone`]): what training added to.
    pub id_nominal: Option<RmseTable>,
    /// None when there was no test flight (a real vehicle and no --ood).
    pub ood: Option<RmseTable>,
    pub id_rollouts: usize,
    /// The replay transitions they were sampled from, and whether those are the stretch
    /// the model trained on (`run`) or the whole replay.
    pub id_transitions: usize,
    pub id_trained_on: bool,
    pub id_steps: usize,
    pub id_short_steps: usize,
    pub ood_steps: usize,
    /// Where the test flight came from.
    pub ood_flight: Option<String>,
    /// The vehicle time \[s] the scored out-of-distribution window spans, from and to.
    pub ood_window_s: Option<[f64; 2]>,
    /// The in-distribution tables on a held-out flight (`--test`), both horizons.
    pub held_out: Option<HeldOut>,
    /// With the built-in SITL: a second manoeuvre, one no excitation flies.
    pub unseen: Option<Unseen>,
    pub ood_peak_speed_m_s: Option<f64>,
    /// Whether every prediction was finite (a model that diverges reports infinities).
    pub finite: bool,
    /// An ensemble's spread against its error on each test; `None` for a single model.
    pub calibration: Option<Calibrations>,
    pub plots: Vec<PathBuf>,
}

/// [`Calibration`] on each of `eval`'s tests.
#[derive(Debug, Clone, serde::Serialize)]
pub struct Calibrations {
    pub id: Calibration,
    pub id_short: Calibration,
    pub held_out: Option<Calibration>,
    pub ood: Option<Calibration>,
    pub unseen: Option<Calibration>,
}

/// The table of a manoeuvre outside everything the excitation flies.
#[derive(Debug, Clone, serde::Serialize)]
pub struct Unseen {
    pub manoeuvre: String,
    pub table: RmseTable,
}

/// `eval --test FILE`'s tables.
#[derive(Debug, Clone, serde::Serialize)]
pub struct HeldOut {
    pub flight: PathBuf,
    pub id: RmseTable,
    pub id_short: RmseTable,
    pub on_recorded_rates: Option<RmseTable>,
    pub nominal: Option<RmseTable>,
    pub rollouts: usize,
}

/// The out-of-distribution test flight.
#[derive(Debug, Clone, Copy)]
pub enum TestFlight<'a> {
    /// A recorded one (`--ood FILE`), scored inside a window of vehicle time if given.
    Recorded(&'a Path, Option<[f64; 2]>),
    /// Flown now on the built-in SITL.
    BuiltIn,
    /// None (a real vehicle and no recording): the OOD table is left out.
    Skip,
}

impl<'a> TestFlight<'a> {
    /// The recording when there is one, else the built-in flight if `built_in` is there.
    pub fn choose(recorded: Option<&'a Path>, built_in: bool) -> Self {
        match (recorded, built_in) {
            (Some(path), _) => Self::Recorded(path, None),
            (None, true) => Self::BuiltIn,
            (None, false) => Self::Skip,
        }
    }
}

/// What an evaluation scores besides the replay.
#[derive(Debug, Clone, Copy)]
pub struct EvalInputs<'a> {
    pub test_flight: TestFlight<'a>,
    /// A held-out flight (`--test`).
    pub held_out: Option<&'a Path>,
    /// In-distribution rollouts sampled (from the replay, and from the held-out flight).
    pub rollouts: usize,
    pub seed: u64,
    /// The stretch of the replay the model trained on, where known (`run`): its
    /// in-distribution table samples there. The whole replay otherwise: in `run` the LSTM
    /// finishes its updates before the policy flies, and the replay then also holds minutes
    /// of flight it never saw (its table read 6.6-8 m, against 1.1 m before the policy).
    pub trained_on: Option<crate::replay::Stretch>,
}

/// Rollout steps a policy imagines ahead: the short horizon scored beside the paper's.
pub const SHORT_STEPS: usize = 15;

/// Evaluates the checkpoint in `dir` on the replay in `data_dir`, calling `progress`
/// between its steps (for a watchdog).
///
/// # Errors
/// A message naming what is missing (replay, checkpoint, enough data).
pub fn evaluate_checkpoint(
    dir: &Path,
    data_dir: &Path,
    inputs: &EvalInputs<'_>,
    progress: &dyn Fn(),
) -> anyhow::Result<EvalReport> {
    let device = crate::model::device();
    let (model, meta) = checkpoint::load(dir, &device)?;
    let history = meta.model.history;
    let (rollouts, seed) = (inputs.rollouts.max(1), inputs.seed);
    // A model trained from a log (`train --from FILE`) is judged on that log where the
    // data directory has no replay of its own.
    let source = match &meta.trained_from {
        Some(from) if !data_dir.join(crate::replay::store::REPLAY_FILE).exists() => {
            tracing::info!(from = %from.display(), "judging the model on the data it trained on");
            from.clone()
        }
        _ => data_dir.to_owned(),
    };
    let recorded = crate::replay::read_recorded(&source)?;
    let recorded = match inputs.trained_on {
        Some(stretch) => stretch.cut(recorded).context(
            "the replay no longer holds the transitions the model trained on; evaluate it \
             with `falcon-companion eval`",
        )?,
        None => recorded,
    };
    let id_transitions = recorded.len();
    let buffer = ReplayBuffer::holding(recorded);
    progress();
    let physics = match &model {
        crate::model::WorldModel::Physics(physics) => {
            Some((physics.nominal(), physics.body().rigid_body()?))
        }
        crate::model::WorldModel::Rnn(_) => None,
    };
    let both_horizons = |buffer: &ReplayBuffer| -> anyhow::Result<_> {
        let windows = eval::id_windows(buffer, history, ID_STEPS, rollouts, seed)?;
        let long = eval::evaluate(&model, &windows, history);
        let reference = physics.as_ref().map(|(nominal, body)| {
            (
                eval::reference::on_recorded_rates(nominal, body, &windows, history),
                eval::reference::nominal_alone(nominal, body, &windows, history),
            )
        });
        progress();
        let windows = eval::id_windows(buffer, history, SHORT_STEPS, rollouts, seed)?;
        let short = eval::evaluate(&model, &windows, history);
        progress();
        Ok((long, short, reference))
    };
    let (id, id_short, references) = both_horizons(&buffer)?;
    let (id_on_recorded_rates, id_nominal) = references.unzip();
    let held_out = match inputs.held_out {
        Some(path) => {
            let flight = ReplayBuffer::holding(
                crate::replay::read_recorded(path).context("the held-out flight (--test)")?,
            );
            let (long, short, references) = both_horizons(&flight)
                .with_context(|| format!("the held-out flight {}", path.display()))?;
            let (on_recorded_rates, nominal) = references.unzip();
            Some((
                HeldOut {
                    flight: path.to_owned(),
                    id: long.table,
                    id_short: short.table,
                    on_recorded_rates,
                    nominal,
                    rollouts: long.rollouts,
                },
                long.calibration,
            ))
        }
        None => None,
    };
    let (held_out, held_out_calibration) = held_out.unzip();
    let test_flight = match inputs.test_flight {
        TestFlight::BuiltIn if !of_the_built_in_airframe(&meta.model) => {
            tracing::warn!(
                mass_kg = meta.model.mass_kg,
                "the built-in test flights fly the SITL's reference airframe, not the vehicle \
                 this model is of ([vehicle]): out-of-distribution tables left out; record its \
                 own hover-to-forward transition and pass --ood FILE"
            );
            TestFlight::Skip
        }
        other => other,
    };
    let built_in = |manoeuvre: Manoeuvre| -> anyhow::Result<crate::replay::Sequence> {
        let flown = transition::fly(manoeuvre, history, OOD_STEPS, ood::PERIOD_S, seed)
            .with_context(|| format!("the built-in SITL could not fly {}", manoeuvre.describe()))?;
        Ok(ood::sequence(
            flown.into_iter().map(|f| (f.time_s, f.state, f.action)),
        ))
    };
    let test = match test_flight {
        TestFlight::Recorded(path, within) => {
            let (sequence, span) = ood::from_log(path, history, OOD_STEPS, within)?;
            Some((sequence, path.display().to_string(), Some(span)))
        }
        TestFlight::BuiltIn => Some((
            built_in(Manoeuvre::HoverToForward)?,
            Manoeuvre::HoverToForward.describe().to_owned(),
            None,
        )),
        TestFlight::Skip => None,
    };
    progress();
    let score = |sequence: &crate::replay::Sequence| {
        eval::evaluate(&model, std::slice::from_ref(sequence), history)
    };
    let ood = test.as_ref().map(|(sequence, _, _)| score(sequence));
    // Where the SITL flies the paper's test, it flies one no excitation does as well.
    let unseen = match test_flight {
        TestFlight::BuiltIn => Some(score(&built_in(Manoeuvre::ClimbingTurn)?)),
        _ => None,
    };
    progress();
    let plots_dir = data_dir.join("plots");
    std::fs::create_dir_all(&plots_dir)
        .with_context(|| format!("cannot create {}", plots_dir.display()))?;
    let name = dir
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_else(|| meta.model.kind.to_string());
    let period = 1.0 / crate::telemetry::GRID_HZ;
    let id_plot = plots_dir.join(format!("{name}-id-rmse.png"));
    eval::plot::error_over_time(
        &id_plot,
        &format!(
            "{} MODEL: IN-DISTRIBUTION RMSE OVER {} ROLLOUTS",
            meta.model.kind, id.rollouts
        ),
        &id.rmse_over_time,
        period,
    )?;
    let mut plots = vec![id_plot];
    if let Some(ood) = &ood {
        let ood_plot = plots_dir.join(format!("{name}-ood-error.png"));
        eval::plot::error_over_time(
            &ood_plot,
            &format!(
                "{} MODEL: OUT-OF-DISTRIBUTION ERROR, HOVER TO FORWARD",
                meta.model.kind
            ),
            &ood.error_over_time,
            period,
        )?;
        plots.push(ood_plot);
    }
    let calibration = id
        .calibration
        .zip(id_short.calibration)
        .map(|(long, short)| Calibrations {
            id: long,
            id_short: short,
            held_out: held_out_calibration.flatten(),
            ood: ood.as_ref().and_then(|o| o.calibration),
            unseen: unseen.as_ref().and_then(|u| u.calibration),
        });
    Ok(EvalReport {
        model: meta.model.kind,
        checkpoint: dir.to_owned(),
        updates: meta.updates,
        members: meta.model.members,
        id: id.table,
        id_short: id_short.table,
        id_on_recorded_rates,
        id_nominal,
        ood: ood.as_ref().map(|o| o.table),
        id_rollouts: id.rollouts,
        id_transitions,
        id_trained_on: inputs.trained_on.is_some(),
        id_steps: id.steps,
        id_short_steps: id_short.steps,
        ood_steps: ood.as_ref().map_or(0, |o| o.steps),
        ood_flight: test.as_ref().map(|(_, from, _)| from.clone()),
        ood_window_s: test.as_ref().and_then(|(_, _, span)| *span),
        unseen: unseen.as_ref().map(|u| Unseen {
            manoeuvre: Manoeuvre::ClimbingTurn.describe().to_owned(),
            table: u.table,
        }),
        held_out,
        ood_peak_speed_m_s: test.as_ref().map(|(s, _, _)| ood::peak_speed_m_s(s)),
        finite: id.finite
            && id_short.finite
            && ood.as_ref().is_none_or(|o| o.finite)
            && unseen.as_ref().is_none_or(|u| u.finite),
        calibration,
        plots,
    })
}

/// Whether a model of `config`'s vehicle can be scored on the built-in SITL's flights:
/// they fly the reference airframe, so a model of another mass or inertia would be
/// scored on a vehicle it was never meant for.
fn of_the_built_in_airframe(config: &crate::model::ModelConfig) -> bool {
    let airframe = crate::sim::airframe::Airframe::default();
    let close = |a: f64, b: f64| (a - b).abs() <= 1e-6 * b.abs().max(1e-9);
    close(config.mass_kg, airframe.mass_kg)
        && (0..3).all(|r| {
            (0..3).all(|c| close(config.inertia_kg_m2[r][c], airframe.inertia_kg_m2[r][c]))
        })
}

pub(super) fn run_eval(
    address: crate::link::Address,
    settings: &crate::config::Config,
    args: &EvalArgs,
) -> Result<(), Failure> {
    if args.policy {
        return policy::run(address, settings, args);
    }
    if args.adapt {
        return adapt::run(settings, args);
    }
    let data_dir = &settings.data_dir;
    if args.rollouts == 0 {
        return Err(Failure::usage(anyhow::anyhow!(
            "--rollouts must be at least 1"
        )));
    }
    let dir = match &args.checkpoint {
        Some(dir) => dir.clone(),
        None => checkpoint::newest(data_dir, args.model).map_err(|e| Failure::usage(e.into()))?,
    };
    let within = match (args.from, args.to) {
        (None, None) => None,
        (from, to) => {
            let [from, to] = [
                from.unwrap_or(f64::NEG_INFINITY),
                to.unwrap_or(f64::INFINITY),
            ];
            if from.is_nan() || to.is_nan() || from >= to {
                return Err(Failure::usage(anyhow::anyhow!(
                    "--from ({from} s) must come before --to ({to} s)"
                )));
            }
            Some([from, to])
        }
    };
    // The built-in SITL flies the test transition unless a recorded one is given.
    let test_flight = match args.ood.as_deref() {
        Some(path) => TestFlight::Recorded(path, within),
        None => TestFlight::BuiltIn,
    };
    let inputs = EvalInputs {
        test_flight,
        held_out: args.test.as_deref(),
        rollouts: args.rollouts,
        seed: args.seed,
        trained_on: None,
    };
    let report = evaluate_checkpoint(&dir, data_dir, &inputs, &|| {}).map_err(Failure::usage)?;
    super::report(&report, args.json, print_report)
}
