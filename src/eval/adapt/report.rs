//! The report over seeds: each change's traces summed up against the goals,
//! and the false alarms of flights with no change.

use super::Trace;
use crate::model::online::Change;

/// Vehicle time of each change the report judges \[s]: the level before is the 20 s
/// up to a second before it, the error after the 10 to 40 s after it.
pub const CHANGE_AT_S: f64 = 40.0;

/// The median and the worst of some seconds (`None` where a seed never got there).
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct Spread {
    pub median: Option<f64>,
    pub worst: Option<f64>,
    /// Seeds within the goal, where there is one.
    pub within_goal: Option<usize>,
}

impl Spread {
    fn of(values: &[Option<f64>], goal: Option<f64>) -> Self {
        let mut found: Vec<f64> = values.iter().flatten().copied().collect();
        found.sort_by(f64::total_cmp);
        let missing = values.len() - found.len();
        Self {
            median: (found.len() * 2 > values.len()).then(|| found[values.len() / 2]),
            worst: if missing > 0 {
                None
            } else {
                found.last().copied()
            },
            within_goal: goal.map(|goal| found.iter().filter(|v| **v <= goal).count()),
        }
    }
}

/// What one scripted change did over the seeds.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct ChangeReport {
    pub name: &'static str,
    /// Seconds from the change to its first detection.
    pub detected_s: Spread,
    /// Medians over the seeds of the 15-step position error \[m]: before the change;
    /// 10 to 40 s after it with the model of before, and with the online estimate.
    pub error_before_m: f64,
    pub error_after_fixed_m: f64,
    pub error_after_online_m: f64,
    /// Seconds until the online error is back within 1.2x and 1.0x of its level before
    /// (goals 3 s and 60 s), as [`Trace::back_within`] judges.
    pub back_within_1_2_s: Spread,
    pub back_within_1_0_s: Spread,
    /// The first seed's flight, plotted, where a folder for plots was given and took it.
    pub plot: Option<std::path::PathBuf>,
}

/// The whole report: each scripted change over `seeds`, and the alarms the same seeds
/// raise flying with no change at all, through a gust.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct AdaptReport {
    pub seeds: u64,
    pub changes: Vec<ChangeReport>,
    pub nominal_hours: f64,
    pub false_alarms: Vec<FalseAlarm>,
}

/// A change told on a flight where nothing changed.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct FalseAlarm {
    pub seed: u64,
    pub change: Change,
}

fn median(mut values: Vec<f64>) -> f64 {
    values.sort_by(f64::total_cmp);
    values.get(values.len() / 2).copied().unwrap_or(f64::NAN)
}

impl ChangeReport {
    /// What the change `name` did over `traces` (one a seed, each changed at
    /// [`CHANGE_AT_S`]), against `detect_within_s` (where telling it is asked).
    pub fn of(name: &'static str, detect_within_s: Option<f64>, traces: &[Trace]) -> Self {
        let (mut detected, mut before, mut fixed, mut online) =
            (Vec::new(), Vec::new(), Vec::new(), Vec::new());
        let (mut within_1_2, mut within_1_0) = (Vec::new(), Vec::new());
        for trace in traces {
            detected.push(
                trace
                    .changes
                    .iter()
                    .find(|c| c.at_s >= CHANGE_AT_S)
                    .map(|c| c.at_s - CHANGE_AT_S),
            );
            let level = trace.level(CHANGE_AT_S - 20.0, CHANGE_AT_S - 1.0);
            let after = |errors: &[f64]| {
                let inside: Vec<f64> = trace
                    .second_s
                    .iter()
                    .zip(errors)
                    .filter(|(t, _)| (CHANGE_AT_S + 10.0..CHANGE_AT_S + 40.0).contains(*t))
                    .map(|(_, e)| *e)
                    .collect();
                inside.iter().sum::<f64>() / inside.len().max(1) as f64
            };
            before.push(level);
            fixed.push(after(&trace.fixed_m));
            online.push(after(&trace.online_m));
            within_1_2.push(trace.back_within(CHANGE_AT_S, level, 1.2));
            within_1_0.push(trace.back_within(CHANGE_AT_S, level, 1.0));
        }
        Self {
            name,
            detected_s: Spread::of(&detected, detect_within_s),
            error_before_m: median(before),
            error_after_fixed_m: median(fixed),
            error_after_online_m: median(online),
            back_within_1_2_s: Spread::of(&within_1_2, Some(3.0)),
            back_within_1_0_s: Spread::of(&within_1_0, Some(60.0)),
            plot: None,
        }
    }
}

impl std::fmt::Display for AdaptReport {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let seconds = |v: Option<f64>| v.map_or_else(|| "never".to_owned(), |s| format!("{s:.2}"));
        writeln!(
            f,
            "adaptation: the SITL holding a square in turbulence, each change at {CHANGE_AT_S} s, {} seeds; the nominal model identified before the change, and tracked online",
            self.seeds
        )?;
        writeln!(
            f,
            "{:<28} {:>16} {:>9} {:>9} {:>9} {:>16} {:>16}",
            "change", "detected s", "15-step", "fixed", "online", "<=1.2x s", "<=1.0x s"
        )?;
        writeln!(
            f,
            "{:<28} {:>16} {:>9} {:>9} {:>9} {:>16} {:>16}",
            "", "median/worst", "before m", "after m", "after m", "median/worst", "median/worst"
        )?;
        for c in &self.changes {
            let spread = |s: &Spread| format!("{}/{}", seconds(s.median), seconds(s.worst));
            writeln!(
                f,
                "{:<28} {:>16} {:>9.4} {:>9.4} {:>9.4} {:>16} {:>16}",
                c.name,
                spread(&c.detected_s),
                c.error_before_m,
                c.error_after_fixed_m,
                c.error_after_online_m,
                spread(&c.back_within_1_2_s),
                spread(&c.back_within_1_0_s),
            )?;
        }
        let count = |s: &Spread| s.within_goal.unwrap_or_default();
        for c in &self.changes {
            if let Some(plot) = &c.plot {
                writeln!(f, "  plot of {}: {}", c.name, plot.display())?;
            }
        }
        for c in &self.changes {
            let detected = c.detected_s.within_goal.map_or_else(
                || "no detection asked".to_owned(),
                |n| format!("detected within the goal on {n}/{} seeds", self.seeds),
            );
            writeln!(
                f,
                "  {}: {detected}; back within 1.2x in 3 s on {}, within 1.0x in 60 s on {}",
                c.name,
                count(&c.back_within_1_2_s),
                count(&c.back_within_1_0_s)
            )?;
        }
        write!(
            f,
            "false alarms: {} in {:.2} h of flight with no change, in turbulence and a 3 m/s gust ({:.1} per hour)",
            self.false_alarms.len(),
            self.nominal_hours,
            self.false_alarms.len() as f64 / self.nominal_hours.max(1e-9)
        )?;
        for alarm in &self.false_alarms {
            write!(
                f,
                "\n  seed {}: {} at {:.2} s",
                alarm.seed, alarm.change, alarm.change.at_s
            )?;
        }
        write!(f, "\nthe policy under change is not in this report yet")
    }
}
