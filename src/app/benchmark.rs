//! `falcon-companion bench`: run a benchmark and print its figures.

use clap::ValueEnum;

use super::say;
use super::{Failure, runtime};
use crate::bench;

#[derive(Debug, clap::Args)]
pub struct BenchArgs {
    /// What to measure.
    pub target: BenchTarget,
    /// Vehicle seconds per timed run (sim: default 300; link: seconds of offboard hover
    /// whose turnarounds are timed, default 10; adapt: seconds of flight fed in, default
    /// 120).
    #[arg(long)]
    pub seconds: Option<f64>,
    /// link: wall seconds of real-time flight whose CPU and memory cost is measured
    /// (0 skips it).
    #[arg(long, default_value_t = 20.0)]
    pub flying_seconds: f64,
    /// train: which world model.
    #[arg(long, value_enum, default_value_t = crate::model::ModelKind::Physics)]
    pub model: crate::model::ModelKind,
    /// Timed runs per figure, the median reported (sim, adapt: default 5; train: timed
    /// updates, default 20; policy: timed updates, default 10).
    #[arg(long)]
    pub runs: Option<usize>,
    /// Print one JSON object on stdout instead of the table.
    #[arg(long)]
    pub json: bool,
}

#[derive(Debug, Clone, Copy, ValueEnum)]
pub enum BenchTarget {
    /// The simulated vehicle: physics + motors + aerodynamics + controllers, one core.
    Sim,
    /// The link: decode throughput, telemetry-to-setpoint latency, cost of flying.
    Link,
    /// A world model's training update (forward + backward + Adam), batch 32, 64 steps.
    Train,
    /// The policy's actor-critic update in imagination (1024 starts x 15 steps), and the
    /// actor's inference for one state.
    Policy,
    /// One grid step of the online identification and change detection, beside a
    /// least-squares refit of the same windows.
    Adapt,
}

pub(super) fn run_bench(args: &BenchArgs) -> Result<(), Failure> {
    let seconds_ok = args.seconds.is_none_or(|s| s.is_finite() && s > 0.0);
    if !seconds_ok
        || args.runs == Some(0)
        || !(args.flying_seconds.is_finite() && args.flying_seconds >= 0.0)
    {
        return Err(Failure::usage(anyhow::anyhow!(
            "--seconds must be above zero, --runs at least 1 and --flying-seconds at or above zero"
        )));
    }

    match args.target {
        BenchTarget::Sim => {
            let result = bench::sim(args.seconds.unwrap_or(300.0), args.runs.unwrap_or(5))
                .map_err(|e| Failure::runtime(e.into()))?;
            super::report(&result, args.json, |r, out| say!(out, "{r}"))?;
        }
        BenchTarget::Train => {
            let result = bench::train::train(args.model, args.runs.unwrap_or(20));
            super::report(&result, args.json, |r, out| say!(out, "{r}"))?;
        }
        BenchTarget::Policy => {
            let result = bench::policy::policy(args.runs.unwrap_or(10));
            super::report(&result, args.json, |r, out| say!(out, "{r}"))?;
        }
        BenchTarget::Adapt => {
            let result = bench::adapt::adapt(args.seconds.unwrap_or(120.0), args.runs.unwrap_or(5))
                .map_err(|e| Failure::runtime(e.into()))?;
            super::report(&result, args.json, |r, out| say!(out, "{r}"))?;
        }
        BenchTarget::Link => {
            let seconds = args.seconds.unwrap_or(10.0);
            let result = runtime()?
                .block_on(bench::link::link(seconds, args.flying_seconds))
                .map_err(|e| Failure::runtime(e.into()))?;
            super::report(&result, args.json, |r, out| say!(out, "{r}"))?;
        }
    }
    Ok(())
}
