//! `run`'s evaluation: the held-out flight the built-in SITL flies after training, both
//! tables for every trained checkpoint, and what the ground station is shown of them.

use std::path::Path;

use super::Plan;
use crate::app::evaluate::{EvalInputs, EvalReport, TestFlight, evaluate_checkpoint};
use crate::flight::{FlightOptions, fly};
use crate::model::ModelKind;
use crate::model::worker::TrainSummary;
use crate::replay::recorder::Recorder;
use crate::replay::store::ReplayWriter;

/// Where the built-in SITL's held-out flight is recorded: chirps flown after training,
/// which no model has seen (appended to, run after run).
pub(super) const HELD_OUT_FILE: &str = "held-out.bin";
/// Vehicle seconds of it per run.
const HELD_OUT_S: f64 = 30.0;

/// With the built-in SITL, once the models have trained: the vehicle flies
/// [`HELD_OUT_S`] more of chirps, in lockstep, into [`HELD_OUT_FILE`], which no trainer
/// is fed, so the evaluation has a flight the models never saw.
pub(super) async fn fly_held_out(
    session: &mut crate::autopilot::session::Session,
    path: &Path,
    options: &FlightOptions,
    stop: &tokio_util::sync::CancellationToken,
) -> anyhow::Result<()> {
    let (writer, loaded) = ReplayWriter::open(path)?;
    let mut recorder = Recorder::new(writer, loaded.next_segment());
    let options = FlightOptions {
        duration_s: HELD_OUT_S,
        fill_s: None,
        ..options.clone()
    };
    tracing::info!(
        "flying {HELD_OUT_S} s of held-out chirps into {}",
        path.display()
    );
    fly(session, &mut recorder, &options, &[], stop).await?;
    Ok(())
}

/// The flights an evaluation scores besides the replay.
#[derive(Debug, Clone, Copy)]
pub(super) struct Flights<'a> {
    /// The built-in SITL flies the test manoeuvres.
    pub built_in: bool,
    pub held_out: Option<&'a Path>,
}

/// Both tables for every trained checkpoint.
pub(super) fn evaluate_all(
    training: &[TrainSummary],
    data_dir: &std::path::Path,
    plan: &Plan,
    flights: Flights<'_>,
    turns: &std::sync::atomic::AtomicU64,
) -> anyhow::Result<Vec<EvalReport>> {
    let test_flight = TestFlight::choose(plan.ood.as_deref(), flights.built_in);
    training
        .iter()
        .filter_map(|summary| Some((summary.checkpoint.as_ref()?, summary.trained_on)))
        .map(|(dir, trained_on)| {
            let turn = || {
                turns.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
            };
            let inputs = EvalInputs {
                test_flight,
                held_out: flights.held_out,
                rollouts: 64,
                seed: plan.seed,
                trained_on,
            };
            evaluate_checkpoint(dir, data_dir, &inputs, &turn)
        })
        .collect()
}

/// The models' in-distribution RMSE as the ground station is shown it.
pub(super) fn ground_results(eval: &[EvalReport]) -> Vec<crate::flight::report::Summary> {
    eval.iter()
        .map(|report| {
            let prefix = match report.model {
                ModelKind::Physics => "phys",
                ModelKind::Rnn => "rnn",
            };
            let [position, velocity, attitude, rates] = report.id.overall();
            crate::flight::report::Summary {
                figures: [
                    ("pos", position),
                    ("vel", velocity),
                    ("att", attitude),
                    ("rate", rates),
                ]
                .into_iter()
                .map(|(what, value)| (format!("{prefix}_{what}"), value))
                .collect(),
                line: format!(
                    "{} RMSE pos {position:.2} vel {velocity:.2} att {attitude:.3}",
                    report.model
                ),
            }
        })
        .collect()
}
