//! `falcon-companion replay info | export`: what the recorded data holds, and the data
//! itself for pandas.

use std::collections::BTreeMap;
use std::io::Write;
use std::path::{Path, PathBuf};

use anyhow::Context;

use super::Failure;
use super::say;
use crate::model::identify::identify;
use crate::model::nominal::Nominal;
use crate::replay::store::{Damage, Loaded, ReplayWriter, load};
use crate::replay::{Coverage, Marks, ReplayBuffer, SPEED_BINS_M_S, TILT_BINS_DEG};

pub use crate::replay::store::REPLAY_FILE;

#[derive(Debug, clap::Args)]
pub struct ReplayArgs {
    #[command(subcommand)]
    pub action: ReplayAction,
}

#[derive(Debug, clap::Subcommand)]
pub enum ReplayAction {
    /// Counts, segments, interrupts and coverage of the recorded data.
    Info {
        /// Print one JSON object on stdout.
        #[arg(long)]
        json: bool,
    },
    /// Bring a flight log into the replay: a .tlog (QGroundControl, MAVProxy, this daemon),
    /// a PX4 .ulg or an ArduPilot DataFlash .bin. Reports what was imported and what was
    /// skipped, and why.
    Import {
        /// The log.
        file: PathBuf,
        /// Print the report as one JSON object on stdout.
        #[arg(long)]
        json: bool,
    },
    /// Write every transition as CSV (one row per transition, header first; stdout unless
    /// --csv FILE) or as Parquet (--parquet FILE), for pandas.
    Export {
        /// Where to write the CSV (default: stdout).
        #[arg(long, value_name = "FILE.csv", conflicts_with = "parquet")]
        csv: Option<PathBuf>,
        /// Write Parquet to this file instead.
        #[arg(long, value_name = "FILE.parquet")]
        parquet: Option<PathBuf>,
    },
}

#[derive(Debug, serde::Serialize)]
struct Info {
    path: PathBuf,
    transitions: usize,
    segments: usize,
    interrupts: usize,
    duration_s: f64,
    sources: BTreeMap<&'static str, usize>,
    /// Transitions with part of their state interpolated, or the actuators at their limit.
    marks: Marks,
    coverage: Coverage,
    corrupt_tail_bytes: u64,
    /// The tail is one record a write cut short, not damage.
    torn_tail: bool,
    /// Stretches between good records that hold none (skipped, left in the file).
    damaged: Vec<Damage>,
    /// The link's tlogs beside the replay, one per start (and its rotations), oldest first.
    tlogs: Vec<Tlog>,
    /// The nominal model the recorded flight identifies (for `[vehicle]`'s mass)...
    nominal: Option<Nominal>,
    /// ...or why it identifies none.
    #[serde(skip_serializing_if = "Option::is_none")]
    nominal_missing: Option<String>,
    /// The speed x tilt coverage as a PNG heat map, where it could be written.
    coverage_plot: Option<PathBuf>,
}

#[derive(Debug, serde::Serialize)]
struct Tlog {
    name: String,
    bytes: u64,
}

/// The `.tlog` files in `data_dir`, by name (which is by start time).
fn tlogs(data_dir: &Path) -> Vec<Tlog> {
    let Ok(entries) = std::fs::read_dir(data_dir) else {
        return Vec::new();
    };
    let mut tlogs: Vec<Tlog> = entries
        .flatten()
        .filter(|e| e.path().extension().is_some_and(|x| x == "tlog"))
        .map(|e| Tlog {
            name: e.file_name().to_string_lossy().into_owned(),
            bytes: e.metadata().map_or(0, |m| m.len()),
        })
        .collect();
    tlogs.sort_by(|a, b| a.name.cmp(&b.name));
    tlogs
}

fn import(data_dir: &Path, file: &Path, json: bool) -> Result<(), Failure> {
    super::writable_data_dir(data_dir)?;
    let path = data_dir.join(REPLAY_FILE);
    let (mut writer, loaded) = ReplayWriter::open(&path).map_err(|e| Failure::usage(e.into()))?;
    let first_segment = loaded.next_segment();
    let (transitions, report) =
        crate::replay::import::import(file, first_segment).map_err(|e| Failure::usage(e.into()))?;
    for t in &transitions {
        writer.append(t).map_err(|e| Failure::runtime(e.into()))?;
    }
    writer.flush().map_err(|e| Failure::runtime(e.into()))?;
    super::report(&report, json, |report, out| {
        say!(
            out,
            "{}: imported {} transitions in {} segments into {}",
            file.display(),
            report.transitions,
            report.segments,
            path.display()
        );
        let period = 1.0 / crate::telemetry::GRID_HZ;
        let skipped: usize = report.skipped.values().sum();
        let grid = report.transitions + skipped;
        if grid > 0 {
            say!(
                out,
                "  usable for learning: {:.1} s of the {:.1} s on the grid ({:.0} %)",
                report.transitions as f64 * period,
                grid as f64 * period,
                100.0 * report.transitions as f64 / grid as f64
            );
        }
        for line in report.marks.lines() {
            say!(out, "  {line}");
        }
        for (why, count) in &report.skipped {
            say!(
                out,
                "  skipped {count} grid points ({:.1} s): {why}",
                *count as f64 * period
            );
        }
        if !report.messages.is_empty() {
            let messages: Vec<String> = report
                .messages
                .iter()
                .map(|(name, n)| format!("{name} {n}"))
                .collect();
            say!(out, "  from the autopilot: {}", messages.join(", "));
        }
        for note in &report.notes {
            say!(out, "  note: {note}");
        }
    })?;
    Ok(())
}

/// The speed and tilt bins' names, as the table and the plot label them.
fn bin_names() -> (Vec<String>, Vec<String>) {
    let names = |edges: &[f64; 6]| -> Vec<String> {
        (0..6)
            .map(|i| match edges.get(i + 1) {
                Some(next) => format!("{}-{}", edges[i], next),
                None => format!("{}+", edges[i]),
            })
            .collect()
    };
    (names(&SPEED_BINS_M_S), names(&TILT_BINS_DEG))
}

/// `DATA/plots/coverage.png`; a data directory that cannot take it (read-only) costs only
/// the plot, with a warning: `info` is a reading command.
fn coverage_plot(data_dir: &Path, coverage: &Coverage) -> Option<PathBuf> {
    let (speeds, tilts) = bin_names();
    let cells: Vec<Vec<f64>> = coverage.speed_tilt_s.iter().map(|r| r.to_vec()).collect();
    let path = data_dir.join("plots").join("coverage.png");
    let written = std::fs::create_dir_all(data_dir.join("plots")).and_then(|()| {
        crate::eval::plot::heat_map(
            &path,
            "SECONDS FLOWN BY SPEED AND TILT",
            ("M/S", &speeds),
            ("TILT [DEG]", &tilts),
            &cells,
        )
    });
    match written {
        Ok(()) => Some(path),
        Err(error) => {
            tracing::warn!(%error, path = %path.display(), "could not write the coverage plot");
            None
        }
    }
}

/// Seconds flown per speed (rows) and tilt (columns) bin.
fn print_speed_tilt(coverage: &Coverage, out: &mut String) {
    use crate::replay::{SPEED_BINS_M_S, TILT_BINS_DEG};
    let edge = |edges: &[f64; 6], i: usize| match edges.get(i + 1) {
        Some(next) => format!("{}-{}", edges[i], next),
        None => format!("{}+", edges[i]),
    };
    let columns: Vec<String> = (0..6)
        .map(|j| format!("{:>7}", edge(&TILT_BINS_DEG, j)))
        .collect();
    say!(out, "  seconds by speed [m/s] x tilt [deg]:");
    say!(out, "    {:>8}{}", "", columns.join(""));
    for (i, row) in coverage.speed_tilt_s.iter().enumerate() {
        let cells: Vec<String> = row.iter().map(|s| format!("{s:>7.1}")).collect();
        say!(out, "    {:>8}{}", edge(&SPEED_BINS_M_S, i), cells.join(""));
    }
}

fn read(data_dir: &Path) -> Result<(PathBuf, Loaded), Failure> {
    let path = data_dir.join(REPLAY_FILE);
    if !path.exists() {
        return Err(Failure::usage(anyhow::anyhow!(
            "no replay at {}: `collect` records one there, or pass --data-dir",
            path.display()
        )));
    }
    let loaded = load(&path).map_err(|e| Failure::usage(e.into()))?;
    crate::replay::warn_of_damage(&path, &loaded.scanned());
    Ok((path, loaded))
}

pub(super) fn run_replay(
    data_dir: &Path,
    vehicle: &crate::config::VehicleSection,
    args: &ReplayArgs,
) -> Result<(), Failure> {
    match &args.action {
        ReplayAction::Import { file, json } => import(data_dir, file, *json)?,
        ReplayAction::Info { json } => {
            let (path, loaded) = read(data_dir)?;
            let mut buffer = ReplayBuffer::new(loaded.transitions.len().max(1));
            for t in &loaded.transitions {
                buffer.push(*t).map_err(|e| Failure::usage(e.into()))?;
            }
            let mut sources = BTreeMap::new();
            for t in &loaded.transitions {
                *sources.entry(t.source.name()).or_insert(0) += 1;
            }
            let body = vehicle
                .rigid_body()
                .map_err(|e| Failure::usage(anyhow::anyhow!("[vehicle]: {e}")))?;
            let identified = identify(&loaded.transitions, &body);
            let coverage = Coverage::of(&loaded.transitions);
            let info = Info {
                path,
                transitions: loaded.transitions.len(),
                segments: buffer.segments(),
                interrupts: loaded.interrupts.len(),
                duration_s: loaded.transitions.iter().map(|t| t.dt_s).sum(),
                sources,
                marks: Marks::of(&loaded.transitions),
                coverage: coverage.clone(),
                corrupt_tail_bytes: loaded.corrupt_tail_bytes,
                torn_tail: loaded.torn_tail,
                damaged: loaded.damaged.clone(),
                tlogs: tlogs(data_dir),
                nominal: identified.as_ref().ok().cloned(),
                nominal_missing: identified.err().map(|e| e.to_string()),
                coverage_plot: coverage_plot(data_dir, &coverage),
            };
            super::report(&info, *json, |info, out| {
                say!(
                    out,
                    "{}: {} transitions ({:.1} s) in {} segments, {} interrupts",
                    info.path.display(),
                    info.transitions,
                    info.duration_s,
                    info.segments,
                    info.interrupts
                );
                for (name, count) in &info.sources {
                    say!(out, "  {name:<10} {count}");
                }
                for line in info.marks.lines() {
                    say!(out, "  {line}");
                }
                let [p, q, r] = info.coverage.rates_rad_s;
                say!(
                    out,
                    "  rates p {:.2}..{:.2}  q {:.2}..{:.2}  r {:.2}..{:.2} rad/s",
                    p[0],
                    p[1],
                    q[0],
                    q[1],
                    r[0],
                    r[1]
                );
                let [u, v, w] = info.coverage.velocity_m_s;
                say!(
                    out,
                    "  velocity u {:.2}..{:.2}  v {:.2}..{:.2}  w {:.2}..{:.2} m/s",
                    u[0],
                    u[1],
                    v[0],
                    v[1],
                    w[0],
                    w[1]
                );
                let [low, high] = info.coverage.thrust;
                say!(out, "  thrust {low:.2}..{high:.2}");
                print_speed_tilt(&info.coverage, out);
                if let Some(nominal) = &info.nominal {
                    say!(
                        out,
                        "  nominal model (identified for {} kg):",
                        vehicle.mass_kg
                    );
                    for line in nominal.to_string().lines() {
                        say!(out, "    {line}");
                    }
                }
                if let Some(why) = &info.nominal_missing {
                    say!(out, "  nominal model: none ({why})");
                }
                if let Some(plot) = &info.coverage_plot {
                    say!(out, "  coverage plot: {}", plot.display());
                }
                for tlog in &info.tlogs {
                    say!(out, "  tlog {} ({} bytes)", tlog.name, tlog.bytes);
                }
                for damage in &info.damaged {
                    say!(out, "  {damage}; the records around it were read");
                }
                if info.corrupt_tail_bytes > 0 && info.torn_tail {
                    say!(
                        out,
                        "  a torn tail of {} bytes was ignored (a write cut short)",
                        info.corrupt_tail_bytes
                    );
                } else if info.corrupt_tail_bytes > 0 {
                    say!(
                        out,
                        "  {} damaged bytes after the last good record were ignored (the next collect copies them aside)",
                        info.corrupt_tail_bytes
                    );
                }
            })?;
        }
        ReplayAction::Export {
            parquet: Some(file),
            ..
        } => {
            let (_, loaded) = read(data_dir)?;
            crate::replay::parquet::write(file, &loaded.transitions)
                .map_err(|e| Failure::runtime(e.into()))?;
        }
        ReplayAction::Export { csv, parquet: None } => {
            let (_, loaded) = read(data_dir)?;
            let mut out: Box<dyn Write> = match csv {
                Some(file) => Box::new(
                    std::fs::File::create(file)
                        .with_context(|| format!("cannot create {}", file.display()))
                        .map_err(Failure::usage)?,
                ),
                None => Box::new(std::io::stdout().lock()),
            };
            crate::replay::csv::write(&mut out, &loaded.transitions)
                .context("cannot write the CSV")
                .map_err(Failure::runtime)?;
        }
    }
    Ok(())
}
