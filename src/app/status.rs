//! `falcon-companion status [--json]`: what the service has done in the data directory
//! (its books, `service.json`), and the storage it uses. It reads; it never writes.

use std::path::Path;

use super::{Failure, say};
use crate::config::Config;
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
    /// What the links refused or lost and the recorder could not write.
    counts: super::serve::Counts,
    /// Seconds of sorties in all.
    sortie_seconds: f64,
    storage: Storage,
}

/// Bytes on disk, by what holds them, beside the budgets that bound them.
#[derive(Debug, serde::Serialize)]
struct Storage {
    replay_bytes: u64,
    /// `replay.max_bytes`: past it the replay is compacted.
    replay_budget_bytes: u64,
    tlog_bytes: u64,
    /// `link.tlogs_max_mb`: past it the oldest tlogs go.
    tlog_budget_bytes: u64,
    checkpoint_bytes: u64,
}

/// The generations `status` lists one by one (the newest); the rest are counted.
const LISTED: usize = 10;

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

pub(super) fn run_status(settings: &Config, args: &StatusArgs) -> Result<(), Failure> {
    let data_dir = settings.data_dir.as_path();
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
        counts: super::serve::read_counts(data_dir),
        sortie_seconds: ledger.sorties.iter().map(|s| s.seconds).sum(),
        storage: Storage {
            replay_bytes: bytes_under(&data_dir.join(super::replay::REPLAY_FILE)),
            replay_budget_bytes: settings.replay.max_bytes,
            tlog_bytes,
            tlog_budget_bytes: settings.link.tlog_bytes().1,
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
    // The first sortie (where learning began) and the newest five.
    let newest = ledger.sorties.len().saturating_sub(5);
    let skipped = newest.saturating_sub(1);
    for (index, sortie) in ledger.sorties.iter().enumerate() {
        if index > 0 && index < newest {
            if index == 1 {
                say!(out, "  ... {skipped} sorties (all of them: --json)");
            }
            continue;
        }
        let predicted = sortie.prediction.map_or(String::new(), |p| {
            format!(
                "; 15-step error {:.3} m, {:.3} m/s (generation {})",
                p.position_m, p.velocity_m_s, p.generation
            )
        });
        let flew = match sortie.policy {
            Some(policy) => format!("policy {policy} for {:.1} s", sortie.policy_s),
            None => "excitation".to_owned(),
        };
        say!(
            out,
            "  sortie {:>3}: {:.1} s from t = {:.1} s, {} transitions, {flew}, {} interrupts{predicted}",
            sortie.number,
            sortie.seconds,
            sortie.started_s,
            sortie.transitions,
            sortie.interrupts
        );
    }
    let earlier = ledger.generations.len().saturating_sub(LISTED);
    if earlier > 0 {
        say!(
            out,
            "  ... {earlier} earlier generations (all of them: --json)"
        );
    }
    for g in &ledger.generations[earlier..] {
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
    let earlier = ledger.policies.len().saturating_sub(LISTED);
    for p in &ledger.policies[earlier..] {
        let (word, why) = match &p.verdict {
            Verdict::Promoted { why } => ("promoted", why),
            Verdict::Refused { why } => ("refused", why),
        };
        let rolled = p
            .rolled_back
            .as_ref()
            .map_or(String::new(), |r| format!("; rolled back: {r}"));
        let rate = ledger
            .interrupts_per_minute(p.number)
            .map_or(String::new(), |r| format!("; {r:.2} interrupts/min flown"));
        say!(
            out,
            "  generation {:>3} policy to {} updates in generation {}: {word}, {why}{rate}{rolled}",
            p.number,
            p.updates,
            p.world
        );
    }
    for (kind, number) in &ledger.promoted {
        say!(out, "  flying: the {kind} model of generation {number}");
    }
    if let Some(policy) = ledger.policy {
        say!(out, "  flying: the policy of generation {policy}");
    }
    let c = &status.counts;
    let from = c
        .link
        .dropped_from
        .map_or(String::new(), |(system, component)| {
            format!(" (the newest from system {system}, component {component})")
        });
    say!(
        out,
        "  link: {} connections, {} frames in, {} out; signing refused {} unsigned and {} \
         badly signed{from}; {} with a bad CRC, {} malformed, {} not sent",
        c.connections,
        c.link.frames_in,
        c.link.frames_out,
        c.link.unsigned_dropped,
        c.link.bad_signature_dropped,
        c.link.decode.bad_crc,
        c.link.decode.malformed,
        c.link.send_dropped
    );
    say!(
        out,
        "  replay: {} compactions, {} transitions the disk could not take",
        c.compactions,
        c.replay_unwritten
    );
    let s = &status.storage;
    say!(
        out,
        "  storage: replay {:.1} of {:.1} MB, tlogs {:.1} of {:.1} MB, generations {:.1} MB",
        s.replay_bytes as f64 / 1e6,
        s.replay_budget_bytes as f64 / 1e6,
        s.tlog_bytes as f64 / 1e6,
        s.tlog_budget_bytes as f64 / 1e6,
        s.checkpoint_bytes as f64 / 1e6
    );
}
