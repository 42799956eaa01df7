//! How well a pilot (the policy, or the autopilot's velocity controller) followed the
//! command schedule: interrupts by cause, velocity-tracking RMSE and control effort, over
//! the flight and per part of the schedule. Pure: the logged ticks and interrupts in.

use std::collections::BTreeMap;

use nalgebra::Vector3;

use super::targets::Part;
use crate::safety::supervisor::Interrupt;

/// One logged tick of a flight that followed the schedule.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Tick {
    pub time_s: f64,
    pub part: Part,
    pub commanded_m_s: Vector3<f64>,
    pub flown_m_s: Vector3<f64>,
    /// Distance from the origin \[m] (the hover's figure).
    pub offset_m: f64,
    /// Flown heading less the commanded one, in `[-pi, pi]` \[rad].
    pub heading_error_rad: f64,
    /// The body-rate setpoint the autopilot reports flying [rad/s] (ATTITUDE_TARGET):
    /// the same measure whoever commands.
    pub rates_rad_s: Vector3<f64>,
}

/// Interrupts, all and by cause.
#[derive(Debug, Clone, Default, PartialEq, serde::Serialize)]
pub struct Interrupts {
    pub total: usize,
    pub by_cause: BTreeMap<String, usize>,
}

impl Interrupts {
    fn of<'a>(interrupts: impl Iterator<Item = &'a Interrupt>) -> Self {
        let mut counted = Self::default();
        for interrupt in interrupts {
            counted.total += 1;
            *counted.by_cause.entry(cause_name(interrupt)).or_default() += 1;
        }
        counted
    }
}

/// The cause's name as the replay stores it (`tilt`, `command`, `pilot`, ...).
fn cause_name(interrupt: &Interrupt) -> String {
    serde_json::to_value(&interrupt.cause)
        .ok()
        .and_then(|v| v.get("cause").and_then(|c| c.as_str()).map(str::to_owned))
        .unwrap_or_else(|| "unknown".to_owned())
}

/// The figures of a stretch of flight.
#[derive(Debug, Clone, Default, PartialEq, serde::Serialize)]
pub struct Figures {
    pub seconds: f64,
    pub interrupts: Interrupts,
    pub interrupts_per_minute: f64,
    /// RMS of the NED velocity error [m/s], while the pilot had the vehicle.
    pub velocity_rmse_m_s: f64,
    /// RMS of the body-rate setpoint [rad/s].
    pub control_effort: f64,
    /// RMS distance from the origin \[m] (the hover's goal: within 0.3 m).
    pub position_rms_m: f64,
    /// RMS of the heading error \[deg] (the schedule holds one heading: a pilot that
    /// tracks the velocity flying sideways or backwards shows here).
    pub heading_rmse_deg: f64,
}

impl Figures {
    /// From `ticks`, each with the seconds it stands for.
    fn of(ticks: &[(&Tick, f64)], interrupts: Interrupts) -> Self {
        let n = ticks.len().max(1) as f64;
        let rms = |f: &dyn Fn(&Tick) -> f64| {
            (ticks.iter().map(|(t, _)| f(t).powi(2)).sum::<f64>() / n).sqrt()
        };
        let seconds: f64 = ticks.iter().map(|(_, s)| s).sum();
        Self {
            seconds,
            interrupts_per_minute: if seconds > 0.0 {
                interrupts.total as f64 * 60.0 / seconds
            } else {
                0.0
            },
            interrupts,
            velocity_rmse_m_s: rms(&|t| (t.flown_m_s - t.commanded_m_s).norm()),
            control_effort: rms(&|t| t.rates_rad_s.norm()),
            position_rms_m: rms(&|t| t.offset_m),
            heading_rmse_deg: rms(&|t| t.heading_error_rad).to_degrees(),
        }
    }
}

/// A pilot's report: the whole flight, and each part of the schedule.
#[derive(Debug, Clone, Default, PartialEq, serde::Serialize)]
pub struct Tracking {
    #[serde(flatten)]
    pub overall: Figures,
    pub parts: BTreeMap<Part, Figures>,
    /// How the vehicle was when the pilot took the schedule (its first tick): two pilots'
    /// figures compare only from like starts.
    pub start: Start,
}

/// The vehicle at a pilot's first tick of the schedule.
#[derive(Debug, Clone, Copy, Default, PartialEq, serde::Serialize)]
pub struct Start {
    /// Distance from the origin \[m].
    pub offset_m: f64,
    /// Speed [m/s].
    pub speed_m_s: f64,
}

impl Tracking {
    /// From ticks logged about every `period_s` and the interrupts of the flight (each
    /// counted in the part of the last tick before it). A tick stands for the time to the
    /// next one, at most two periods (a longer gap is a hand-back, not flight).
    pub fn of(ticks: &[Tick], interrupts: &[Interrupt], period_s: f64) -> Self {
        let part_at = |time_s: f64| {
            ticks
                .iter()
                .take_while(|t| t.time_s <= time_s)
                .last()
                .map_or(Part::Hover, |t| t.part)
        };
        let spans = ticks.iter().enumerate().map(|(i, t)| {
            ticks.get(i + 1).map_or(period_s, |next| {
                (next.time_s - t.time_s).clamp(0.0, 2.0 * period_s)
            })
        });
        let all: Vec<(&Tick, f64)> = ticks.iter().zip(spans).collect();
        let parts = Part::ALL
            .into_iter()
            .filter_map(|part| {
                let here: Vec<(&Tick, f64)> = all
                    .iter()
                    .copied()
                    .filter(|(t, _)| t.part == part)
                    .collect();
                (!here.is_empty()).then(|| {
                    let counted =
                        Interrupts::of(interrupts.iter().filter(|i| part_at(i.time_s) == part));
                    (part, Figures::of(&here, counted))
                })
            })
            .collect();
        Self {
            overall: Figures::of(&all, Interrupts::of(interrupts.iter())),
            parts,
            start: ticks.first().map_or_else(Start::default, |t| Start {
                offset_m: t.offset_m,
                speed_m_s: t.flown_m_s.norm(),
            }),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::safety::supervisor::Cause;

    #[test]
    fn figures_are_counted_per_part() {
        let tick = |time_s: f64, part, error: f64| Tick {
            time_s,
            part,
            commanded_m_s: Vector3::new(1.0, 0.0, 0.0),
            flown_m_s: Vector3::new(1.0 + error, 0.0, 0.0),
            offset_m: 0.2,
            heading_error_rad: 0.1,
            rates_rad_s: Vector3::new(0.0, 0.5, 0.0),
        };
        let ticks = [
            tick(0.0, Part::Hover, 0.0),
            tick(0.05, Part::Hover, 0.0),
            tick(0.1, Part::Transition, 2.0),
            tick(0.15, Part::Transition, 2.0),
        ];
        let interrupts = [Interrupt {
            time_s: 0.12,
            cause: Cause::Tilt { degrees: 36.0 },
        }];
        let report = Tracking::of(&ticks, &interrupts, 0.05);
        assert!((report.overall.velocity_rmse_m_s - 2.0f64.sqrt()).abs() < 1e-12);
        assert_eq!(report.overall.interrupts.by_cause["tilt"], 1);
        assert_eq!(report.parts[&Part::Hover].interrupts.total, 0);
        assert_eq!(report.parts[&Part::Transition].interrupts.total, 1);
        assert!((report.parts[&Part::Transition].velocity_rmse_m_s - 2.0).abs() < 1e-12);
        assert!((report.overall.control_effort - 0.5).abs() < 1e-12);
        assert!((report.overall.heading_rmse_deg - 0.1f64.to_degrees()).abs() < 1e-9);
        assert!((report.overall.seconds - 0.2).abs() < 1e-12);
    }
}
