//! Wiring: turns the parsed command line into work and reports it.

use std::fmt;
use std::time::Instant;

use anyhow::Context;
use clap::{Parser, Subcommand, ValueEnum};

use crate::bench;
use crate::sim::mission::{DemoPlan, FlightReport, fly_demo};
use crate::sim::{Sim, SimConfig};

/// falcon-companion: learns a multirotor's dynamics in flight over MAVLink.
#[derive(Debug, Parser)]
#[command(version, about)]
pub struct Cli {
    /// The vehicle: `sim` (the built-in SITL, the default when left out).
    #[arg(long, global = true, value_name = "ADDR")]
    pub connect: Option<String>,
    #[command(subcommand)]
    pub command: Option<Command>,
}

#[derive(Debug, Subcommand)]
pub enum Command {
    /// (default) Fly the vehicle: at this stage, the scripted takeoff / hover / forward /
    /// hover / land on the built-in SITL, with the tracking error of each phase.
    Run(RunArgs),
    /// Benchmark figures beside their baseline.
    Bench(BenchArgs),
}

#[derive(Debug, Default, clap::Args)]
pub struct RunArgs {
    /// Seed for the simulator's wind and sensor noise.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Print one JSON object on stdout instead of the table.
    #[arg(long)]
    pub json: bool,
}

#[derive(Debug, clap::Args)]
pub struct BenchArgs {
    /// What to measure.
    pub target: BenchTarget,
    /// Vehicle seconds simulated per timed run.
    #[arg(long, default_value_t = 300.0)]
    pub seconds: f64,
    /// Timed runs per figure (the median is reported).
    #[arg(long, default_value_t = 5)]
    pub runs: usize,
    /// Print one JSON object on stdout instead of the table.
    #[arg(long)]
    pub json: bool,
}

#[derive(Debug, Clone, Copy, ValueEnum)]
pub enum BenchTarget {
    /// The simulated vehicle: physics + motors + aerodynamics + controllers, one core.
    Sim,
}

/// A failed command, with the exit code the command line contract gives it.
#[derive(Debug)]
pub struct Failure {
    exit_code: u8,
    error: anyhow::Error,
}

impl Failure {
    /// Bad usage or bad input: exit code 2.
    fn usage(error: anyhow::Error) -> Self {
        Self {
            exit_code: 2,
            error,
        }
    }

    /// The work itself failed: exit code 1.
    fn runtime(error: anyhow::Error) -> Self {
        Self {
            exit_code: 1,
            error,
        }
    }

    pub fn exit_code(&self) -> u8 {
        self.exit_code
    }
}

impl fmt::Display for Failure {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{:#}", self.error)
    }
}

/// Runs the command.
///
/// # Errors
/// A [`Failure`] carrying exit code 2 for bad usage and 1 for a run that failed.
pub fn run(cli: Cli) -> Result<(), Failure> {
    match cli.connect.as_deref() {
        None | Some("sim") => {}
        Some(other) => {
            return Err(Failure::usage(anyhow::anyhow!(
                "--connect {other}: this build flies only the built-in SITL; leave --connect out or pass `sim`"
            )));
        }
    }
    match cli.command.unwrap_or(Command::Run(RunArgs::default())) {
        Command::Run(args) => run_demo(&args),
        Command::Bench(args) => run_bench(&args),
    }
}

fn run_demo(args: &RunArgs) -> Result<(), Failure> {
    let notice = format!(
        "falcon-companion: no vehicle given, flying the built-in SITL (quad-X, PX4-like controllers, seed {})",
        args.seed
    );
    if args.json {
        tracing::info!("{notice}");
    } else {
        println!("{notice}");
    }
    let mut sim = Sim::new(SimConfig {
        seed: args.seed,
        ..Default::default()
    })
    .map_err(|e| Failure::usage(e.into()))?;
    let wall = Instant::now();
    let report = fly_demo(&mut sim, &DemoPlan::default())
        .context("the demo flight failed")
        .map_err(Failure::runtime)?;
    let wall_s = wall.elapsed().as_secs_f64();
    if args.json {
        let json = serde_json::json!({ "flight": report, "wall_s": wall_s });
        println!("{json}");
    } else {
        print_flight(&report, wall_s);
    }
    if report.landed {
        Ok(())
    } else {
        Err(Failure::runtime(anyhow::anyhow!(
            "the vehicle did not end the flight on the ground"
        )))
    }
}

fn print_flight(report: &FlightReport, wall_s: f64) {
    println!(
        "{:<8} {:>9} {:>9} {:>11} {:>12} {:>11}",
        "phase", "time [s]", "pos RMS", "vel RMS", "max pos err", "peak speed"
    );
    for p in &report.phases {
        println!(
            "{:<8} {:>9.1} {:>7.3} m {:>7.3} m/s {:>10.3} m {:>7.2} m/s",
            p.name,
            p.duration_s,
            p.position_rms_m,
            p.velocity_rms_m_s,
            p.max_position_error_m,
            p.peak_speed_m_s
        );
    }
    let [n, e, d] = report.landing_position_ned_m;
    println!(
        "landed: {} at N {n:.2} E {e:.2} D {d:.2} m after {:.1} s of flight (simulated in {wall_s:.2} s, {:.0}x real time)",
        if report.landed { "yes" } else { "NO" },
        report.flight_time_s,
        report.flight_time_s / wall_s
    );
}

fn run_bench(args: &BenchArgs) -> Result<(), Failure> {
    if !(args.seconds.is_finite() && args.seconds > 0.0) || args.runs == 0 {
        return Err(Failure::usage(anyhow::anyhow!(
            "--seconds must be above zero and --runs at least 1"
        )));
    }
    match args.target {
        BenchTarget::Sim => {
            let result =
                bench::sim(args.seconds, args.runs).map_err(|e| Failure::runtime(e.into()))?;
            if args.json {
                println!(
                    "{}",
                    serde_json::to_string(&result).expect("bench figures serialise")
                );
            } else {
                println!("{result}");
            }
        }
    }
    Ok(())
}
