//! How the model follows a change of the vehicle: second by second across a flight, the
//! 15-step error of the nominal model as identified before the change and as the online
//! identification has it at each start, and the changes it told.

use crate::dynamics::RigidBody;
use crate::model::nominal::Nominal;
use crate::model::online::{Change, OnlineIdentifier};
use crate::replay::Transition;

/// The horizon judged: what a policy imagines.
pub const STEPS: usize = 15;

/// One flight's trace.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct Trace {
    /// Vehicle time each bin starts at \[s] (a second each).
    pub second_s: Vec<f64>,
    /// The 15-step position RMSE of rollouts starting in each bin \[m]: with the nominal
    /// model identified before the change, and with the online estimate at each start.
    pub fixed_m: Vec<f64>,
    pub online_m: Vec<f64>,
    /// The online estimate at the end of each bin: thrust per command \[N], the steady
    /// force on F and R \[N], and the roll and pitch rates' offsets \[rad/s].
    pub thrust_n: Vec<f64>,
    pub force_offset_n: Vec<[f64; 2]>,
    pub rate_offset_rad_s: Vec<[f64; 2]>,
    /// Each motor's share of the mean output at the end of each bin (NaN without
    /// motor outputs).
    pub motor_share: Vec<[f64; 4]>,
    pub changes: Vec<Change>,
}

/// The trace of `flight` (one segment, on the grid; `motors` its motor outputs, one per
/// transition, or none) for a vehicle of `body` whose nominal
/// model identified before is `before`; each rollout's start estimated from the
/// `history` transitions before it, as the evaluation's are.
pub fn trace(
    flight: &[Transition],
    motors: &[[f64; 4]],
    body: &RigidBody,
    before: &Nominal,
    history: usize,
) -> Trace {
    let period_s = flight.first().map_or(0.05, |t| t.dt_s);
    let mut online = OnlineIdentifier::new(before, body.mass_kg(), period_s);
    // What the online identification knew at each transition (from its state and what
    // came before).
    let mut known = Vec::with_capacity(flight.len());
    let mut changes = Vec::new();
    for (k, t) in flight.iter().enumerate() {
        if let Some(outputs) = motors.get(k) {
            online.motors(*outputs);
        }
        changes.extend(online.step(t));
        known.push((online.nominal(before), online.estimate()));
    }
    let error = |nominal: &Nominal, start: usize| {
        let window = flight[start - history..=start + STEPS].to_vec();
        super::reference::nominal_alone(nominal, body, &[window], history)
            .position
            .overall
    };
    let first_s = flight.first().map_or(0.0, |t| t.time_s);
    let mut trace = Trace {
        second_s: Vec::new(),
        fixed_m: Vec::new(),
        online_m: Vec::new(),
        thrust_n: Vec::new(),
        force_offset_n: Vec::new(),
        rate_offset_rad_s: Vec::new(),
        motor_share: Vec::new(),
        changes,
    };
    let starts: Vec<usize> = (history..flight.len().saturating_sub(STEPS + 1)).collect();
    for bin in starts.chunk_by(|a, b| {
        (flight[*a].time_s - first_s).floor() == (flight[*b].time_s - first_s).floor()
    }) {
        let rms = |errors: Vec<f64>| {
            (errors.iter().map(|e| e * e).sum::<f64>() / errors.len() as f64).sqrt()
        };
        trace
            .second_s
            .push((flight[bin[0]].time_s - first_s).floor() + first_s);
        trace
            .fixed_m
            .push(rms(bin.iter().map(|&k| error(before, k)).collect()));
        trace
            .online_m
            .push(rms(bin.iter().map(|&k| error(&known[k].0, k)).collect()));
        let estimate = known[*bin.last().expect("a bin is never empty")].1;
        trace.thrust_n.push(estimate.thrust_n);
        trace.force_offset_n.push(estimate.force_offset_n);
        let [p, q, _] = estimate.rate_offset_rad_s;
        trace.rate_offset_rad_s.push([p, q]);
        trace.motor_share.push(estimate.motor_share);
    }
    trace
}

impl Trace {
    /// The trace as a PNG at `path`: both errors, and the estimates, second by second.
    ///
    /// # Errors
    /// The file's.
    pub fn plot(&self, path: &std::path::Path, title: &str) -> std::io::Result<()> {
        use super::plot::{Panel, lines};
        let pair = |values: &[[f64; 2]], i: usize| values.iter().map(|v| v[i]).collect();
        let motor = |i: usize| self.motor_share.iter().map(|v| v[i] - 1.0).collect();
        let panels = [
            Panel {
                name: "15-STEP POSITION ERROR [M]",
                lines: vec![
                    ("MODEL OF BEFORE", self.fixed_m.clone()),
                    ("ONLINE", self.online_m.clone()),
                ],
            },
            Panel {
                name: "THRUST PER COMMAND [N]",
                lines: vec![("ONLINE", self.thrust_n.clone())],
            },
            Panel {
                name: "STEADY FORCE [N]",
                lines: vec![
                    ("FORWARD", pair(&self.force_offset_n, 0)),
                    ("RIGHT", pair(&self.force_offset_n, 1)),
                ],
            },
            Panel {
                name: "RATE OFFSET [RAD/S]",
                lines: vec![
                    ("ROLL", pair(&self.rate_offset_rad_s, 0)),
                    ("PITCH", pair(&self.rate_offset_rad_s, 1)),
                ],
            },
            Panel {
                name: "MOTOR OUTPUT / MEAN - 1",
                lines: vec![
                    ("MOTOR 1", motor(0)),
                    ("MOTOR 2", motor(1)),
                    ("MOTOR 3", motor(2)),
                    ("MOTOR 4", motor(3)),
                ],
            },
        ];
        lines(path, title, &panels, 1.0)
    }

    /// The mean error of the online estimate's rollouts over the bins in `from_s..to_s`.
    pub fn level(&self, from_s: f64, to_s: f64) -> f64 {
        let inside: Vec<f64> = self
            .second_s
            .iter()
            .zip(&self.online_m)
            .filter(|(t, _)| (from_s..to_s).contains(*t))
            .map(|(_, e)| *e)
            .collect();
        inside.iter().sum::<f64>() / inside.len().max(1) as f64
    }

    /// Seconds from `change_s` until the online error is back within `factor` of `level`:
    /// the first second from which both its mean over the next [`HOLD_S`] and its mean
    /// over the rest of the flight are. Means, because one second's rollouts are too few
    /// to judge on and turbulence moves the error from second to second as much as a
    /// small change does; the rest of the flight too, because an error that is back for
    /// a moment (or not yet away, early in a slow change) is not back. `None` if it never
    /// is.
    pub fn back_within(&self, change_s: f64, level: f64, factor: f64) -> Option<f64> {
        let after: Vec<(f64, f64)> = self
            .second_s
            .iter()
            .zip(&self.online_m)
            .filter(|(t, _)| **t >= change_s)
            .map(|(t, e)| (*t, *e))
            .collect();
        let mean =
            |bins: &[(f64, f64)]| bins.iter().map(|(_, e)| e).sum::<f64>() / bins.len() as f64;
        let bound = factor * level;
        (0..after.len().saturating_sub(HOLD_S - 1))
            .find(|&i| mean(&after[i..i + HOLD_S]) <= bound && mean(&after[i..]) <= bound)
            .map(|i| after[i].0 - change_s)
    }
}

/// Seconds of bins averaged when judging whether the error is back.
pub const HOLD_S: usize = 10;

mod report;

pub use report::{AdaptReport, CHANGE_AT_S, ChangeReport, FalseAlarm, Spread};
