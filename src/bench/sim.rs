//! `bench sim`: the simulated vehicle against the same vehicle stepped with explicit Euler.

use std::fmt;
use std::time::Instant;

use serde::Serialize;

use crate::dynamics::Integrator;
use crate::sim::environment::WindConfig;
use crate::sim::{Sim, SimConfig, SimError, Start};

/// The target of the simulator benchmark: simulated seconds per wall second at 1 kHz.
pub const SIM_TARGET_REALTIME_FACTOR: f64 = 2000.0;

#[derive(Debug, Clone, Serialize)]
pub struct Figures {
    pub name: &'static str,
    /// Simulated seconds per wall-clock second (median run).
    pub realtime_factor: f64,
    /// Physics steps per wall-clock second (median run).
    pub steps_per_s: f64,
}

#[derive(Debug, Clone, Serialize)]
pub struct SimBench {
    pub bench: &'static str,
    pub physics_hz: u32,
    pub sim_seconds_per_run: f64,
    pub runs: usize,
    pub optimized_build: bool,
    pub realtime_factor: f64,
    pub steps_per_s: f64,
    pub baseline: Figures,
    pub ratio_to_baseline: f64,
    pub target_realtime_factor: f64,
    pub meets_target: bool,
}

/// The full vehicle (physics, motors, aerodynamics, turbulent wind, sensor noise, all
/// controller loops) holding a hover, with RK4 and with explicit Euler as the baseline.
///
/// # Errors
/// [`SimError`] if the benchmark vehicle cannot be built or diverges.
pub fn sim(seconds: f64, runs: usize) -> Result<SimBench, SimError> {
    let config = |integrator| SimConfig {
        integrator,
        start: Start::Hovering { altitude_m: 10.0 },
        wind: WindConfig {
            steady_ned_m_s: [2.0, 1.0, 0.0],
            turbulence_std_m_s: 0.5,
            turbulence_time_constant_s: 2.0,
            gust: None,
        },
        ..Default::default()
    };
    let measure = |integrator, name| -> Result<Figures, SimError> {
        let mut times = Vec::with_capacity(runs);
        let mut steps = 0;
        for run in 0..runs {
            let mut sim = Sim::new(SimConfig {
                seed: run as u64,
                ..config(integrator)
            })?;
            let start = Instant::now();
            sim.run_for(seconds)?;
            times.push(start.elapsed().as_secs_f64());
            steps = (sim.time_s() / sim.dt_s()).round() as u64;
        }
        times.sort_by(f64::total_cmp);
        let median = times[times.len() / 2];
        Ok(Figures {
            name,
            realtime_factor: seconds / median,
            steps_per_s: steps as f64 / median,
        })
    };
    let rk4 = measure(Integrator::Rk4, "full vehicle, RK4")?;
    let baseline = measure(Integrator::Euler, "same vehicle, explicit Euler")?;
    Ok(SimBench {
        bench: "sim",
        physics_hz: SimConfig::default().physics_hz,
        sim_seconds_per_run: seconds,
        runs,
        optimized_build: !cfg!(debug_assertions),
        realtime_factor: rk4.realtime_factor,
        steps_per_s: rk4.steps_per_s,
        ratio_to_baseline: rk4.realtime_factor / baseline.realtime_factor,
        baseline,
        target_realtime_factor: SIM_TARGET_REALTIME_FACTOR,
        meets_target: rk4.realtime_factor >= SIM_TARGET_REALTIME_FACTOR,
    })
}

impl fmt::Display for SimBench {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        writeln!(
            f,
            "bench sim: {} Hz physics, {} s simulated per run, median of {} runs, one core",
            self.physics_hz, self.sim_seconds_per_run, self.runs
        )?;
        writeln!(f, "{:<32} {:>14} {:>14}", "", "x real time", "steps/s")?;
        writeln!(
            f,
            "{:<32} {:>14.0} {:>14.0}",
            "full vehicle, RK4", self.realtime_factor, self.steps_per_s
        )?;
        writeln!(
            f,
            "{:<32} {:>14.0} {:>14.0}",
            self.baseline.name, self.baseline.realtime_factor, self.baseline.steps_per_s
        )?;
        write!(
            f,
            "RK4 runs at {:.2}x the Euler baseline's speed; target {:.0}x real time: {}",
            self.ratio_to_baseline,
            self.target_realtime_factor,
            if self.meets_target { "met" } else { "NOT met" }
        )?;
        if !self.optimized_build {
            write!(
                f,
                "\n(debug build: figures are meaningless; use `cargo run --release -- bench sim`)"
            )?;
        }
        Ok(())
    }
}
