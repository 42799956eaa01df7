//! `falcon-companion eval`: the paper's tables (in- and out-of-distribution rollout RMSE)
//! and error-over-time plots for a checkpoint.

use std::path::{Path, PathBuf};

use anyhow::Context;

use super::Failure;
use super::say;
use crate::eval::{self, Calibration, ID_STEPS, OOD_STEPS, RmseTable, ood};
use crate::model::ModelKind;
use crate::model::checkpoint;
use crate::replay::ReplayBuffer;
use crate::sim::transition::{self, Manoeuvre};

#[derive(Debug, Clone, clap::Args)]
pub struct EvalArgs {
    /// The checkpoint directory. Default: the newest one in --data-dir (of --model, when
    /// given).
    #[arg(long, value_name = "DIR")]
    pub checkpoint: Option<PathBuf>,
    /// Evaluate the newest checkpoint of this model.
    #[arg(long, value_enum)]
    pub model: Option<ModelKind>,
    /// The out-of-distribution test flight (.tlog, .ulg or a replay file): a
    /// hover-to-forward transition. Default: flown now on the built-in SITL. The window
    /// scored is the manoeuvre found in it (where the speed changes most), or the first
    /// one inside --from/--to; the output says which.
    #[arg(long, value_name = "FILE")]
    pub ood: Option<PathBuf>,
    /// With --ood: score the first window that starts at or after this vehicle time [s].
    #[arg(long, value_name = "S", requires = "ood")]
    pub from: Option<f64>,
    /// With --ood: ... and ends by this vehicle time [s].
    #[arg(long, value_name = "S", requires = "ood")]
    pub to: Option<f64>,
    /// A held-out flight the model never saw (.tlog, .ulg or a replay file): the
    /// in-distribution tables again, sampled from it instead of the replay.
    #[arg(long, value_name = "FILE")]
    pub test: Option<PathBuf>,
    /// In-distribution rollouts sampled from the replay.
    #[arg(long, default_value_t = 64)]
    pub rollouts: usize,
    /// Seed of the sampled rollouts (and of the SITL's test flight).
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Print one JSON object on stdout.
    #[arg(long)]
    pub json: bool,
}

/// The paper's best in-distribution RMSE per group (position, velocity, attitude, rates),
/// the target for the physics-informed model.
pub const PAPER_BEST_ID: [f64; 4] = [0.051, 0.064, 0.126, 0.226];
/// The paper's Tables 1 (RNN) and 2 (physics-informed), overall per group.
const PAPER_ID: [(ModelKind, [f64; 4]); 2] = [
    (ModelKind::Rnn, [0.051, 0.064, 0.168, 0.344]),
    (ModelKind::Physics, [0.215, 0.276, 0.126, 0.226]),
];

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
    /// None when there was no test flight (a real vehicle and no --ood).
    pub ood: Option<RmseTable>,
    pub id_rollouts: usize,
    pub id_steps: usize,
    pub id_short_steps: usize,
    pub ood_steps: usize,
    /// Where the test flight came from.
    pub ood_flight: Option<String>,
    /// The vehicle time [s] the scored out-of-distribution window spans, from and to.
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
    let buffer = ReplayBuffer::holding(crate::replay::read_recorded(data_dir)?);
    progress();
    let both_horizons = |buffer: &ReplayBuffer| -> anyhow::Result<_> {
        let windows = eval::id_windows(buffer, history, ID_STEPS, rollouts, seed)?;
        let long = eval::evaluate(&model, &windows, history, &device);
        progress();
        let windows = eval::id_windows(buffer, history, SHORT_STEPS, rollouts, seed)?;
        let short = eval::evaluate(&model, &windows, history, &device);
        progress();
        Ok((long, short))
    };
    let (id, id_short) = both_horizons(&buffer)?;
    let held_out = match inputs.held_out {
        Some(path) => {
            let flight = ReplayBuffer::holding(
                crate::replay::read_recorded(path).context("the held-out flight (--test)")?,
            );
            let (long, short) = both_horizons(&flight)
                .with_context(|| format!("the held-out flight {}", path.display()))?;
            Some((
                HeldOut {
                    flight: path.to_owned(),
                    id: long.table,
                    id_short: short.table,
                    rollouts: long.rollouts,
                },
                long.calibration,
            ))
        }
        None => None,
    };
    let (held_out, held_out_calibration) = held_out.unzip();
    let built_in = |manoeuvre: Manoeuvre| -> anyhow::Result<crate::replay::Sequence> {
        let flown = transition::fly(manoeuvre, history, OOD_STEPS, ood::PERIOD_S, seed)
            .with_context(|| format!("the built-in SITL could not fly {}", manoeuvre.describe()))?;
        Ok(ood::sequence(
            flown.into_iter().map(|f| (f.time_s, f.state, f.action)),
        ))
    };
    let test = match inputs.test_flight {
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
        eval::evaluate(&model, std::slice::from_ref(sequence), history, &device)
    };
    let ood = test.as_ref().map(|(sequence, _, _)| score(sequence));
    // Where the SITL flies the paper's test, it flies one no excitation does as well.
    let unseen = match inputs.test_flight {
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
        ood: ood.as_ref().map(|o| o.table),
        id_rollouts: id.rollouts,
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

pub(super) fn print_report(report: &EvalReport, out: &mut String) {
    say!(
        out,
        "{} model, {} updates ({}):",
        report.model,
        report.updates,
        report.checkpoint.display()
    );
    say!(
        out,
        "In-distribution: {} rollouts of {} steps from the replay",
        report.id_rollouts,
        report.id_steps
    );
    out.push_str(&report.id.render());
    say!(
        out,
        "  at {} steps: {}",
        report.id_short_steps,
        overall_line(&report.id_short)
    );
    let paper = PAPER_ID
        .iter()
        .find(|(kind, _)| *kind == report.model)
        .map(|(_, v)| v)
        .expect("both models are in the paper");
    say!(
        out,
        "  the paper's {} (Gazebo): position {:.3}, velocity {:.3}, attitude {:.3}, rates {:.3}",
        report.model,
        paper[0],
        paper[1],
        paper[2],
        paper[3]
    );
    if report.model == ModelKind::Physics {
        let names = ["position", "velocity", "attitude", "rates"];
        let verdicts: Vec<String> = report
            .id
            .overall()
            .iter()
            .zip(PAPER_BEST_ID)
            .zip(names)
            .map(|((ours, paper), name)| {
                format!(
                    "{name} {ours:.3} vs {paper:.3} {}",
                    if *ours <= paper { "met" } else { "NOT met" }
                )
            })
            .collect();
        say!(out, "  against the paper's best: {}", verdicts.join(", "));
    }
    if let Some(held_out) = &report.held_out {
        say!(
            out,
            "Held-out flight {}: {} rollouts of {} steps",
            held_out.flight.display(),
            held_out.rollouts,
            report.id_steps
        );
        out.push_str(&held_out.id.render());
        say!(
            out,
            "  at {} steps: {}",
            report.id_short_steps,
            overall_line(&held_out.id_short)
        );
    }
    match (&report.ood, &report.ood_flight) {
        (Some(table), Some(flight)) => {
            let window = report
                .ood_window_s
                .map(|[from, to]| format!(", scored from {from:.2} s to {to:.2} s"))
                .unwrap_or_default();
            say!(
                out,
                "Out-of-distribution: {} steps of {flight}{window} (peak {:.1} m/s)",
                report.ood_steps,
                report.ood_peak_speed_m_s.unwrap_or(f64::NAN)
            );
            out.push_str(&table.render());
            if let Some(unseen) = &report.unseen {
                say!(
                    out,
                    "Unseen manoeuvre, {} steps of {}:",
                    report.ood_steps,
                    unseen.manoeuvre
                );
                out.push_str(&unseen.table.render());
            }
        }
        _ => say!(
            out,
            "Out-of-distribution: skipped (no test flight: record a hover-to-forward transition and pass --ood FILE)"
        ),
    }
    if let Some(c) = &report.calibration {
        say!(
            out,
            "Ensemble of {}: errors inside 2 sigma (spread-error correlation)",
            report.members
        );
        let tests = [
            ("in distribution", Some(&c.id)),
            ("in distribution, short", Some(&c.id_short)),
            ("held-out flight", c.held_out.as_ref()),
            ("out of distribution", c.ood.as_ref()),
            ("unseen manoeuvre", c.unseen.as_ref()),
        ];
        for (name, calibration) in tests {
            if let Some(c) = calibration {
                say!(
                    out,
                    "  {name:<24}{:>5.0} % (r = {:.2}), mean spread: position {:.3} m, velocity {:.3} m/s, attitude {:.3} rad, rates {:.3} rad/s",
                    100.0 * c.within_2_sigma,
                    c.spread_error_correlation,
                    c.mean_spread[0],
                    c.mean_spread[1],
                    c.mean_spread[2],
                    c.mean_spread[3]
                );
            }
        }
    }
    if !report.finite {
        say!(
            out,
            "  (some predictions were not finite numbers: the model diverged)"
        );
    }
    for plot in &report.plots {
        say!(out, "  plot: {}", plot.display());
    }
}

/// A table's four overall figures on one line.
fn overall_line(table: &RmseTable) -> String {
    let [position, velocity, attitude, rates] = table.overall();
    format!(
        "position {position:.3} m, velocity {velocity:.3} m/s, attitude {attitude:.3} rad, rates {rates:.3} rad/s"
    )
}

pub(super) fn run_eval(data_dir: &Path, args: &EvalArgs) -> Result<(), Failure> {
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
    };
    let report = evaluate_checkpoint(&dir, data_dir, &inputs, &|| {}).map_err(Failure::usage)?;
    super::report(&report, args.json, print_report)
}
