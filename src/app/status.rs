//! `falcon-companion status [--json]`: what the service has done in the data directory
//! (its books, `service.json`), and the storage it uses. It reads; it never writes.

use std::path::Path;

use super::{Failure, say};
use crate::service::{Ledger, Verdict};

#[derive(Debug, clap::Args)]
pub struct StatusArgs {
    /// Print one JSON object on stdout.
    #[arg(long)]
    pub json: bool,
}

#[derive(Debug, serde::Serialize)]
struct Status {
    #[serde(flatten)]
    ledger: Ledger,
    /// Seconds of sorties in all.
    sortie_seconds: f64,
    storage: Storage,
}

/// Bytes on disk, by what holds them.
#[derive(Debug, serde::Serialize)]
struct Storage {
    replay_bytes: u64,
    tlog_bytes: u64,
    checkpoint_bytes: u64,
}

/// Bytes under `path` (a file, or a directory's files at any depth); 0 where nothing is.
fn bytes_under(path: &Path) -> u64 {
    match std::fs::metadata(path) {
        Ok(meta) if meta.is_dir() => std::fs::read_dir(path)
            .into_iter()
            .flatten()
            .flatten()
            .map(|entry| bytes_under(&entry.path()))
            .sum(),
        Ok(meta) => meta.len(),
        Err(_) => 0,
    }
}

pub(super) fn run_status(data_dir: &Path, args: &StatusArgs) -> Result<(), Failure> {
    if !data_dir.join(super::serve::LEDGER_FILE).exists() {
        return Err(Failure::usage(anyhow::anyhow!(
            "the service has not run in {} (no {}); start it with `falcon-companion serve`, \
             or point --data-dir at its data directory",
            data_dir.display(),
            super::serve::LEDGER_FILE
        )));
    }
    let ledger = super::serve::read_ledger(data_dir).map_err(Failure::usage)?;
    let tlog_bytes = std::fs::read_dir(data_dir)
        .into_iter()
        .flatten()
        .flatten()
        .filter(|e| e.path().extension().is_some_and(|x| x == "tlog"))
        .map(|e| bytes_under(&e.path()))
        .sum();
    let status = Status {
        sortie_seconds: ledger.sorties.iter().map(|s| s.seconds).sum(),
        storage: Storage {
            replay_bytes: bytes_under(&data_dir.join(super::replay::REPLAY_FILE)),
            tlog_bytes,
            checkpoint_bytes: bytes_under(&data_dir.join("generations")),
        },
        ledger,
    };
    super::report(&status, args.json, print)
}

fn print(status: &Status, out: &mut String) {
    let ledger = &status.ledger;
    say!(
        out,
        "{} sorties, {:.1} s flown; {} generations trained",
        ledger.sorties.len(),
        status.sortie_seconds,
        ledger.generations.len()
    );
    for sortie in ledger.sorties.iter().rev().take(5).rev() {
        let predicted = sortie.prediction.map_or(String::new(), |p| {
            format!(
                "; 15-step error {:.3} m, {:.3} m/s (generation {})",
                p.position_m, p.velocity_m_s, p.generation
            )
        });
        say!(
            out,
            "  sortie {:>3}: {:.1} s from t = {:.1} s, {} transitions{predicted}",
            sortie.number,
            sortie.seconds,
            sortie.started_s,
            sortie.transitions
        );
    }
    for g in &ledger.generations {
        let (word, why) = match &g.verdict {
            Verdict::Promoted { why } => ("promoted", why),
            Verdict::Refused { why } => ("refused", why),
        };
        let shown = |groups: &[Option<f64>; 4]| {
            groups
                .iter()
                .map(|v| v.map_or("-".to_owned(), |v| format!("{v:.3}")))
                .collect::<Vec<_>>()
                .join(" / ")
        };
        say!(
            out,
            "  generation {:>3} {} to {} updates on {} transitions: 15-step held-out {} ({}): {word}, {why}",
            g.number,
            g.model,
            g.updates,
            g.trained_on,
            shown(&g.held_out),
            g.incumbent
                .as_ref()
                .map_or("nothing flying before".to_owned(), |i| format!(
                    "flying {}",
                    shown(i)
                ))
        );
    }
    for (kind, number) in &ledger.promoted {
        say!(out, "  flying: the {kind} model of generation {number}");
    }
    let s = &status.storage;
    say!(
        out,
        "  storage: replay {:.1} MB, tlogs {:.1} MB, generations {:.1} MB",
        s.replay_bytes as f64 / 1e6,
        s.tlog_bytes as f64 / 1e6,
        s.checkpoint_bytes as f64 / 1e6
    );
}
