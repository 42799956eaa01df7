//! The policy's part of `run`'s end: how its trainer thread ended, the comparison flights of
//! its checkpoint beside the autopilot's velocity controller, and its lines in the report.

use std::path::{Path, PathBuf};

use anyhow::anyhow;
use tokio_util::sync::CancellationToken;

use super::super::evaluate::policy::{PolicyComparison, compare, print_comparison};
use super::super::say;
use crate::autopilot::session::Session;
use crate::flight::{FlightOptions, report};
use crate::policy::worker::{PolicyFailure, PolicySummary};

/// How the policy's thread ended, joined (`None`: there was none). A failure is told to
/// the ground station and fails the run.
pub(super) fn joined(
    session: &mut Session,
    outcome: Option<std::thread::Result<Result<PolicySummary, PolicyFailure>>>,
) -> anyhow::Result<Option<PolicySummary>> {
    match outcome {
        None => Ok(None),
        Some(Ok(Ok(summary))) => Ok(Some(summary)),
        Some(Ok(Err(error))) => {
            report::error(session, &format!("policy training failed: {error}"));
            Err(anyhow!("policy training failed: {error}"))
        }
        Some(Err(_panic)) => Err(anyhow!("{}", PolicyFailure::Panicked)),
    }
}

/// The policy checkpoint in `dir` and the autopilot's velocity controller, each flying one
/// pass of the schedule.
pub(super) async fn fly_checkpoint(
    session: &mut Session,
    data_dir: &Path,
    options: &FlightOptions,
    dir: PathBuf,
    stop: &CancellationToken,
) -> anyhow::Result<PolicyComparison> {
    let trainer = crate::policy::checkpoint::load(&dir)?;
    let updates = trainer.updates();
    compare(
        session,
        data_dir,
        options,
        trainer.snapshot(),
        (dir, updates),
        stop,
    )
    .await
}

/// The policy's lines of `run`'s report: its training, then the comparison.
pub(super) fn print(
    training: Option<&PolicySummary>,
    comparison: Option<&PolicyComparison>,
    out: &mut String,
) {
    if let Some(p) = training {
        say!(
            out,
            "\npolicy: {} updates in {:.0} s ({:.0} ms/update), imagined reward per step {:.3} -> {:.3}",
            p.updates,
            p.wall_s,
            p.ms_per_update,
            p.first_reward.unwrap_or(f64::NAN),
            p.final_reward.unwrap_or(f64::NAN)
        );
    }
    if let Some(comparison) = comparison {
        print_comparison(comparison, out);
    }
}
