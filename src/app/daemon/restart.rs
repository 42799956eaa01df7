//! `run` across restarts: who may hand a resumed run the vehicle, how a finished run is
//! kept, and what a start that finds it finished says.

use std::path::Path;
use std::time::{SystemTime, UNIX_EPOCH};

use anyhow::anyhow;

use super::RunReport;
use crate::app::Failure;
use crate::app::run_state::{self, Phase, REPORT_FILE, RunState};
use crate::config::{Config, Engage};
use crate::link::Address;
use crate::link::tlog::utc_text;

/// Who hands the vehicle over. A resumed run is never handed it by itself: whatever it
/// was doing before the restart, the vehicle is the pilot's until handed over anew (only
/// the built-in SITL's vehicle, which is new with every start, is flown unattended).
pub(super) fn engagement(settings: &Config, address: &Address, resumed: bool) -> Engage {
    let configured = settings.engage(address);
    if resumed && configured == Engage::Auto && *address != Address::Sim {
        tracing::warn!(
            "engage = \"auto\", but this run is resumed after a restart: waiting for the pilot or ground station to hand the vehicle over"
        );
        return Engage::Pilot;
    }
    configured
}

/// Keeps the finished run's report and marks the run done, in that order: a crash in
/// between evaluates again rather than leaving a done run without its report.
pub(super) fn finish(
    state: &mut RunState,
    report: &RunReport,
    data_dir: &Path,
) -> Result<(), Failure> {
    let json = serde_json::to_vec_pretty(report).expect("reports serialise to JSON");
    run_state::write_atomically(&data_dir.join(REPORT_FILE), &json)
        .and_then(|()| {
            state.enter(
                Phase::Done {
                    finished_unix_ms: run_state::unix_ms(SystemTime::now()),
                },
                data_dir,
            )
        })
        .map_err(|e| Failure::runtime(e.into()))
}

/// A finished run is not redone: its report again (the kept JSON with `--json`). Under
/// systemd it still says READY before it stops: a `Type=notify` service that exits before
/// READY has failed, and `Restart=on-failure` would start it again and again.
pub(super) fn show_finished(data_dir: &Path, state: &RunState, json: bool) -> Result<(), Failure> {
    let report_path = data_dir.join(REPORT_FILE);
    let finished = match state.phase {
        Phase::Done { finished_unix_ms } => {
            utc_text(UNIX_EPOCH + std::time::Duration::from_millis(finished_unix_ms))
        }
        _ => "earlier".into(),
    };
    let notifier = crate::systemd::Notifier::from_env();
    notifier.ready(&format!("the run finished at {finished}; nothing to do"));
    notifier.stopping();
    if json {
        let text = std::fs::read_to_string(&report_path).map_err(|e| {
            Failure::runtime(anyhow!(
                "the run in {} finished at {finished}, but its report {} cannot be read: {e}",
                data_dir.display(),
                report_path.display()
            ))
        })?;
        return crate::app::emit(&format!("{}\n", text.trim_end()));
    }
    crate::app::emit(&format!(
        "falcon-companion: the run in {} finished at {finished}; it is not flown again \
         (its report: {}). `falcon-companion run --new` starts another run.\n",
        data_dir.display(),
        report_path.display()
    ))
}
