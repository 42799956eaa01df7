//! `bench adapt`: one grid step of the online identification and its change detector,
//! beside a plain least-squares refit of the same windows.

use std::fmt;
use std::time::Instant;

use serde::Serialize;

use crate::model::identify::{IdentifyError, identify};
use crate::model::online::{OnlineIdentifier, refit};
use crate::sim::environment::WindConfig;
use crate::sim::recorded::{PERIOD_S, square_flown};
use crate::sim::{SimConfig, SimError};

#[derive(Debug, Clone, Serialize)]
pub struct AdaptBench {
    pub bench: &'static str,
    /// Grid steps of SITL flight each run feeds in.
    pub steps: usize,
    pub runs: usize,
    pub optimized_build: bool,
    /// Median per grid step: recursive least squares on every group, the motor shares
    /// and the CUSUM \[us].
    pub online_us_per_step: f64,
    /// Median per grid step: the rows of the longest window built again and every group
    /// solved by least squares \[us].
    pub refit_us_per_step: f64,
    pub speedup: f64,
    /// Thrust per command at the flight's end: online, refitted, and the SITL's \[N].
    pub thrust_n: [f64; 3],
}

/// `seconds` of the SITL holding a square in turbulence, fed to the online identifier
/// and, step by step, refitted from scratch; `runs` timed runs each, the medians kept.
///
/// Why the benchmark could not run.
#[derive(Debug, thiserror::Error)]
pub enum AdaptBenchError {
    #[error(transparent)]
    Sim(#[from] SimError),
    #[error(transparent)]
    Identify(#[from] IdentifyError),
    #[error("--seconds {0} is shorter than the refit's window of {1} s: ask for more")]
    TooShort(f64, f64),
}

/// # Errors
/// [`AdaptBenchError`] if the flight cannot be flown or identified (too short).
pub fn adapt(seconds: f64, runs: usize) -> Result<AdaptBench, AdaptBenchError> {
    let config = SimConfig {
        wind: WindConfig {
            steady_ned_m_s: [2.0, 1.0, 0.0],
            turbulence_std_m_s: 0.5,
            turbulence_time_constant_s: 2.0,
            gust: None,
        },
        ..SimConfig::default()
    };
    // The longest memory (drag's), and the row each side a difference needs.
    let window = (crate::model::online::DRAG_MEMORY_S / PERIOD_S) as usize + 2;
    if seconds < 2.0 * window as f64 * PERIOD_S {
        return Err(AdaptBenchError::TooShort(
            seconds,
            2.0 * window as f64 * PERIOD_S,
        ));
    }
    let (sim, flown) = square_flown(config, seconds)?;
    let flight = flown.transitions;
    let mass = sim.vehicle().body.mass_kg();
    // What a checkpoint would hold: the batch identification of the flight.
    let nominal = identify(&flight, &sim.vehicle().body)?;
    let drag_d = [
        nominal.drag_linear_n_s_m[2],
        nominal.drag_quadratic_n_s2_m2[2],
    ];
    let median = |mut times: Vec<f64>| {
        times.sort_by(f64::total_cmp);
        times[times.len() / 2]
    };
    let mut online_thrust = f64::NAN;
    let online = median(
        (0..runs)
            .map(|_| {
                let mut online = OnlineIdentifier::new(&nominal, mass, PERIOD_S);
                let start = Instant::now();
                for (t, outputs) in flight.iter().zip(&flown.motors) {
                    online.motors(*outputs);
                    std::hint::black_box(online.step(t));
                }
                online_thrust = online.estimate().thrust_n;
                start.elapsed().as_secs_f64() / flight.len() as f64
            })
            .collect(),
    );
    let mut refit_thrust = f64::NAN;
    let refitted = median(
        (0..runs)
            .map(|_| {
                let start = Instant::now();
                for end in window..=flight.len() {
                    let estimate = refit(&flight[end - window..end], mass, drag_d);
                    refit_thrust = std::hint::black_box(estimate).thrust_n;
                }
                start.elapsed().as_secs_f64() / (flight.len() - window + 1) as f64
            })
            .collect(),
    );
    Ok(AdaptBench {
        bench: "adapt",
        steps: flight.len(),
        runs,
        optimized_build: !cfg!(debug_assertions),
        online_us_per_step: online * 1e6,
        refit_us_per_step: refitted * 1e6,
        speedup: refitted / online,
        thrust_n: [
            online_thrust,
            refit_thrust,
            4.0 * sim.vehicle().max_rotor_thrust_n,
        ],
    })
}

impl fmt::Display for AdaptBench {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        writeln!(
            f,
            "bench adapt: {} grid steps of SITL flight in turbulence, median of {} runs, one core",
            self.steps, self.runs
        )?;
        writeln!(f, "{:<70} {:>10}", "", "us/step")?;
        writeln!(
            f,
            "{:<70} {:>10.2}",
            "online: recursive least squares on every group, motor shares + CUSUM",
            self.online_us_per_step
        )?;
        writeln!(
            f,
            "{:<70} {:>10.2}",
            "baseline: least squares refitted on the same windows", self.refit_us_per_step
        )?;
        write!(
            f,
            "online is {:.0}x faster; thrust per command at the end {:.2} N online, {:.2} N refitted, {:.2} N in the SITL",
            self.speedup, self.thrust_n[0], self.thrust_n[1], self.thrust_n[2]
        )?;
        if !self.optimized_build {
            write!(
                f,
                "\n(debug build: figures are meaningless; use `cargo run --release -- bench adapt`)"
            )?;
        }
        Ok(())
    }
}
