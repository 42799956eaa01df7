//! `falcon-companion eval`: the paper's tables (in- and out-of-distribution rollout RMSE)
//! and error-over-time plots for a checkpoint.

use std::path::{Path, PathBuf};

use anyhow::Context;

use super::Failure;
use super::say;
use crate::eval::{self, ID_STEPS, OOD_STEPS, RmseTable, ood};
use crate::model::ModelKind;
use crate::model::checkpoint;
use crate::replay::ReplayBuffer;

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
    /// hover-to-forward transition. Default: flown now on the built-in SITL.
    #[arg(long, value_name = "FILE")]
    pub ood: Option<PathBuf>,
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
    pub id: RmseTable,
    /// None when there was no test flight (a real vehicle and no --ood).
    pub ood: Option<RmseTable>,
    pub id_rollouts: usize,
    pub id_steps: usize,
    pub ood_steps: usize,
    /// Where the test flight came from.
    pub ood_flight: Option<String>,
    pub ood_peak_speed_m_s: Option<f64>,
    /// Whether every prediction was finite (a model that diverges reports infinities).
    pub finite: bool,
    pub plots: Vec<PathBuf>,
}

/// The out-of-distribution test flight.
#[derive(Debug, Clone, Copy)]
pub enum TestFlight<'a> {
    /// A recorded one (`--ood FILE`).
    Recorded(&'a Path),
    /// Flown now on the built-in SITL.
    BuiltIn,
    /// None (a real vehicle and no recording): the OOD table is left out.
    Skip,
}

impl<'a> TestFlight<'a> {
    /// The recording when there is one, else the built-in flight if `built_in` is there.
    pub fn choose(recorded: Option<&'a Path>, built_in: bool) -> Self {
        match (recorded, built_in) {
            (Some(path), _) => Self::Recorded(path),
            (None, true) => Self::BuiltIn,
            (None, false) => Self::Skip,
        }
    }
}

/// Evaluates the checkpoint in `dir` on the replay in `data_dir`, calling `progress`
/// between its steps (for a watchdog).
///
/// # Errors
/// A message naming what is missing (replay, checkpoint, enough data).
pub fn evaluate_checkpoint(
    dir: &Path,
    data_dir: &Path,
    test_flight: TestFlight<'_>,
    rollouts: usize,
    seed: u64,
    progress: &dyn Fn(),
) -> anyhow::Result<EvalReport> {
    let device = crate::model::device();
    let (model, meta) = checkpoint::load(dir, &device)?;
    let history = meta.model.history;
    let buffer = ReplayBuffer::holding(crate::replay::read_recorded(data_dir)?);
    progress();
    let windows = eval::id_windows(&buffer, history, ID_STEPS, rollouts.max(1), seed)?;
    let id = eval::evaluate(&model, &windows, history, &device);
    progress();
    let test = match test_flight {
        TestFlight::Recorded(path) => Some((
            ood::from_log(path, history, OOD_STEPS)?,
            path.display().to_string(),
        )),
        TestFlight::BuiltIn => Some((
            ood::sequence(
                crate::sim::transition::hover_to_forward(history, OOD_STEPS, ood::PERIOD_S, seed)
                    .context("the built-in SITL could not fly the test transition")?
                    .into_iter()
                    .map(|f| (f.time_s, f.state, f.action)),
            ),
            "built-in SITL: hover at 5 m, velocity step to 5 m/s north".to_owned(),
        )),
        TestFlight::Skip => None,
    };
    progress();
    let ood = test.as_ref().map(|(sequence, _)| {
        eval::evaluate(&model, std::slice::from_ref(sequence), history, &device)
    });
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
    Ok(EvalReport {
        model: meta.model.kind,
        checkpoint: dir.to_owned(),
        updates: meta.updates,
        id: id.table,
        ood: ood.as_ref().map(|o| o.table),
        id_rollouts: id.rollouts,
        id_steps: id.steps,
        ood_steps: ood.as_ref().map_or(0, |o| o.steps),
        ood_flight: test.as_ref().map(|(_, from)| from.clone()),
        ood_peak_speed_m_s: test.as_ref().map(|(s, _)| ood::peak_speed_m_s(s)),
        finite: id.finite && ood.as_ref().is_none_or(|o| o.finite),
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
    match (&report.ood, &report.ood_flight) {
        (Some(table), Some(flight)) => {
            say!(
                out,
                "Out-of-distribution: {} steps of {flight} (peak {:.1} m/s)",
                report.ood_steps,
                report.ood_peak_speed_m_s.unwrap_or(f64::NAN)
            );
            out.push_str(&table.render());
        }
        _ => say!(
            out,
            "Out-of-distribution: skipped (no test flight: record a hover-to-forward transition and pass --ood FILE)"
        ),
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
    // The built-in SITL flies the test transition unless a recorded one is given.
    let test_flight = TestFlight::choose(args.ood.as_deref(), true);
    let report = evaluate_checkpoint(
        &dir,
        data_dir,
        test_flight,
        args.rollouts,
        args.seed,
        &|| {},
    )
    .map_err(Failure::usage)?;
    super::report(&report, args.json, print_report)
}
