//! `eval --adapt`: how the model follows a change of the vehicle, on the built-in SITL
//! (the report of [`crate::eval::adapt`]), for the command and the main job alike.

use crate::app::Failure;
use crate::eval::adapt::{AdaptReport, CHANGE_AT_S, ChangeReport, FalseAlarm, Trace, trace};
use crate::sim::changes::Changes;

/// A change [`report`] scripts, at [`CHANGE_AT_S`] of a square flown on the SITL.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Scripted {
    pub name: &'static str,
    /// Its plot's file name, less `.png`.
    pub file: &'static str,
    pub changes: Changes,
    /// What a detection may take at most \[s]; `None` where telling it is not asked
    /// (a change of the wind is a disturbance to fly through, not a vehicle changed).
    pub detect_within_s: Option<f64>,
}

/// Each flight's length \[s].
pub const FLIGHT_S: f64 = 130.0;

/// The changes [`report`] flies: the adaptive-control benchmarks' payload and motor
/// loss, and a change of the steady wind.
pub fn scripted() -> Vec<Scripted> {
    use crate::sim::changes::{MotorWear, Payload, WindChange};
    let wear = |ramp_s| MotorWear {
        start_s: CHANGE_AT_S,
        ramp_s,
        motor: 1,
        thrust_fraction: 0.7,
    };
    vec![
        Scripted {
            name: "payload +30 %",
            file: "adapt-payload",
            changes: Changes {
                payload: Some(Payload {
                    at_s: CHANGE_AT_S,
                    mass_fraction: 0.3,
                    offset_m: [0.0; 3],
                }),
                ..Changes::default()
            },
            detect_within_s: Some(1.0),
        },
        Scripted {
            name: "motor 1 to 70 %, a step",
            file: "adapt-motor-step",
            changes: Changes {
                motor_wear: Some(wear(0.05)),
                ..Changes::default()
            },
            detect_within_s: Some(1.0),
        },
        Scripted {
            name: "motor 1 to 70 % over 60 s",
            file: "adapt-motor-ramp",
            changes: Changes {
                motor_wear: Some(wear(60.0)),
                ..Changes::default()
            },
            detect_within_s: Some(10.0),
        },
        Scripted {
            name: "steady wind +5 m/s",
            file: "adapt-wind",
            changes: Changes {
                wind_change: Some(WindChange {
                    at_s: CHANGE_AT_S,
                    steady_ned_m_s: [5.0, 0.0, 0.0],
                    ramp_s: 0.0,
                }),
                ..Changes::default()
            },
            detect_within_s: None,
        },
    ]
}

/// The gust the flights with no change fly through: 3 m/s across the square for 4 s.
const GUST: crate::sim::environment::Gust = crate::sim::environment::Gust {
    start_s: 70.0,
    ramp_s: 1.0,
    hold_s: 2.0,
    peak_ned_m_s: [0.0, 3.0, 0.0],
};

/// Flies every scripted change and a flight with none on the SITL for each of `seeds`
/// (in turbulence), identifies the model of before on each, and traces it (the first
/// seed's plotted into `plots`, when given); `turn` is called after each flight (the
/// watchdog's sign of progress). A plot that cannot be written is only logged.
///
/// # Errors
/// [`AdaptError`] where a flight cannot be flown or identified.
pub fn report(
    seeds: u64,
    plots: Option<&std::path::Path>,
    turn: &dyn Fn(),
) -> Result<AdaptReport, AdaptError> {
    use crate::sim::environment::WindConfig;
    let config = |seed, changes, gust| crate::sim::SimConfig {
        seed,
        changes,
        wind: WindConfig {
            turbulence_std_m_s: 0.5,
            turbulence_time_constant_s: 2.0,
            gust,
            ..WindConfig::default()
        },
        ..crate::sim::SimConfig::default()
    };
    let history = crate::model::ModelConfig::new(crate::model::ModelKind::Physics).history;
    let fly = |seed, changes, gust| -> Result<Trace, AdaptError> {
        let (sim, flown) =
            crate::sim::recorded::square_flown(config(seed, changes, gust), FLIGHT_S)?;
        let body = sim.vehicle().body;
        let before_end = ((CHANGE_AT_S - 5.0) / crate::sim::recorded::PERIOD_S) as usize;
        let flight = &flown.transitions;
        let before = crate::model::identify::identify(&flight[..before_end], &body)?;
        let trace = trace(flight, &flown.motors, &body, &before, history);
        turn();
        Ok(trace)
    };
    let mut changes = Vec::new();
    for scripted in scripted() {
        let traces = (0..seeds)
            .map(|seed| fly(seed, scripted.changes, None))
            .collect::<Result<Vec<_>, _>>()?;
        let mut report = ChangeReport::of(scripted.name, scripted.detect_within_s, &traces);
        if let (Some(dir), Some(first)) = (plots, traces.first()) {
            let path = dir.join(format!("{}.png", scripted.file));
            let title = format!("{} AT {CHANGE_AT_S} S (SEED 0)", scripted.name);
            match first.plot(&path, &title) {
                Ok(()) => report.plot = Some(path),
                Err(error) => tracing::warn!(%error, "could not write {}", path.display()),
            }
        }
        changes.push(report);
    }
    let mut false_alarms = Vec::new();
    for seed in 0..seeds {
        let trace = fly(seed, Changes::default(), Some(GUST))?;
        false_alarms.extend(
            trace
                .changes
                .into_iter()
                .map(|change| FalseAlarm { seed, change }),
        );
    }
    Ok(AdaptReport {
        seeds,
        changes,
        nominal_hours: seeds as f64 * FLIGHT_S / 3600.0,
        false_alarms,
    })
}

/// Why the adaptation report could not be made.
#[derive(Debug, thiserror::Error)]
pub enum AdaptError {
    #[error(transparent)]
    Sim(#[from] crate::sim::SimError),
    #[error(transparent)]
    Identify(#[from] crate::model::identify::IdentifyError),
}

/// [`report`] on `seeds`, its plots in `data_dir`'s `plots/` (none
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
    report(seeds, plots.as_deref(), turn)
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

#[cfg(test)]
mod tests;
