//! `falcon-companion collect`: the paper's data collection, made safe to run on a vehicle
//! (the flight subsystem, recording into the replay in --data-dir).

use super::say;
use crate::flight::{FlightOptions, FlightSummary, fly};
use crate::replay::recorder::Recorder;
use crate::replay::store::ReplayWriter;

#[derive(Debug, clap::Args)]
pub struct CollectArgs {
    /// Seconds of vehicle time to collect for.
    #[arg(long, default_value_t = 100.0)]
    pub duration: f64,
    /// Seed for the trims (and, with the built-in SITL, its wind and sensors).
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// With the built-in SITL (no --connect): vehicle seconds per wall second, 1 = real
    /// time. Default: lockstep, as fast as the CPU allows.
    #[arg(long)]
    pub speed: Option<f64>,
    /// Print the summary as one JSON object on stdout.
    #[arg(long)]
    pub json: bool,
}

pub(super) fn run_collect(
    address: crate::link::Address,
    settings: &crate::config::Config,
    args: &CollectArgs,
) -> Result<(), super::Failure> {
    let data_dir = settings.data_dir.clone();
    use super::Failure;
    if !(args.duration.is_finite() && args.duration > 0.0) {
        return Err(Failure::usage(anyhow::anyhow!(
            "--duration must be above zero seconds"
        )));
    }
    super::vehicle::check_speed(&address, args.speed)?;
    let engage = settings.engage(&address);
    let config = super::link_config(address, Some(data_dir.clone()), settings)?;
    let mut built_in = super::vehicle::BuiltIn {
        speed: args.speed,
        ..Default::default()
    };
    built_in.config.sim.seed = args.seed;
    let replay = data_dir.join(super::replay::REPLAY_FILE);
    let (writer, loaded) = ReplayWriter::open(&replay).map_err(|e| Failure::usage(e.into()))?;
    if loaded.corrupt_tail_bytes > 0 {
        eprintln!(
            "warning: {} ended in a torn record ({} bytes, a write cut short); it was cut off",
            replay.display(),
            loaded.corrupt_tail_bytes
        );
    }
    let mut recorder =
        Recorder::new(writer, loaded.next_segment()).with_budget(settings.replay.max_bytes);
    let options = FlightOptions {
        duration_s: args.duration,
        settings: settings.clone(),
        engage,
        seed: args.seed,
        flown_s: crate::replay::Coverage::of(&loaded.transitions).speed_s(),
        ..FlightOptions::default()
    };
    let summary = super::with_vehicle(
        config,
        built_in,
        "handing the vehicle back",
        async |session, shutdown| {
            Ok(fly(session, &mut recorder, &options, &[], &shutdown.token).await?)
        },
    )?;
    super::report(&summary, args.json, |summary, out| {
        print_summary("collected", summary, out)
    })
}

/// The collection's line (and its interrupts) for people.
pub(super) fn print_summary(verb: &str, summary: &FlightSummary, out: &mut String) {
    say!(
        out,
        "{verb} {:.1} s: {} transitions ({} during chirps) in {} segments, {} chirps, {} interrupts, worst control tick {:.3} ms -> {}",
        summary.vehicle_time_s,
        summary.recorded.transitions,
        summary.recorded.chirp_transitions,
        summary.recorded.segments,
        summary.chirps,
        summary.interrupts.len(),
        summary.worst_step_ms,
        summary.replay.display()
    );
    for interrupt in &summary.interrupts {
        say!(
            out,
            "  interrupt at t = {:.1} s: {}",
            interrupt.time_s,
            interrupt.cause
        );
    }
    for change in &summary.vehicle_changes {
        say!(out, "  at t = {:.1} s: {change}", change.at_s);
    }
}
