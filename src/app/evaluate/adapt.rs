//! `eval --adapt`: how the model follows a change of the vehicle, on the built-in SITL
//! (the report of [`crate::eval::adapt`]), for the command and the main job alike.

use crate::app::Failure;
use crate::eval::adapt::{AdaptError, AdaptReport};

/// [`crate::eval::adapt::report`] on `seeds`, its plots in `data_dir`'s `plots/` (none
/// where that folder cannot be made: the figures matter more).
///
/// # Errors
/// [`AdaptError`].
pub fn adaptation(
    seeds: u64,
    data_dir: &std::path::Path,
    turn: &dyn Fn(),
) -> Result<AdaptReport, AdaptError> {
    let plots = data_dir.join("plots");
    let plots = match std::fs::create_dir_all(&plots) {
        Ok(()) => Some(plots),
        Err(error) => {
            tracing::warn!(%error, "cannot create {}: no plots", plots.display());
            None
        }
    };
    crate::eval::adapt::report(seeds, plots.as_deref(), turn)
}

/// `eval --adapt --json`'s object.
#[derive(Debug, serde::Serialize)]
struct Adaptation {
    adaptation: AdaptReport,
}

pub(super) fn run(settings: &crate::config::Config, args: &super::EvalArgs) -> Result<(), Failure> {
    if args.seeds == 0 {
        return Err(Failure::usage(anyhow::anyhow!(
            "--seeds must be at least 1"
        )));
    }
    let adaptation = adaptation(args.seeds, &settings.data_dir, &|| {})
        .map_err(|e| Failure::runtime(e.into()))?;
    crate::app::report(&Adaptation { adaptation }, args.json, |r, out| {
        crate::app::say!(out, "{}", r.adaptation)
    })
}
