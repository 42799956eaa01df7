//! A stream's timed history on the grid's side: appending and pruning, and the lookups a
//! grid point makes of it (interpolation, the zero-order hold, a period's mean).

use std::collections::VecDeque;

use nalgebra::Vector3;

use super::Action;
use crate::telemetry::stats::StreamStats;

/// A value and the vehicle time it was observed at \[s].
#[derive(Debug, Clone, Copy)]
pub(super) struct Timed<T> {
    pub t: f64,
    pub value: T,
}

/// Appends a sample; repeats and reordered samples of the same source are dropped.
pub(super) fn insert<T>(
    history: &mut VecDeque<Timed<T>>,
    stats: &mut StreamStats,
    t: f64,
    value: T,
) {
    match history.back() {
        Some(last) if t <= last.t => {}
        Some(last) => {
            stats.record_interval(t - last.t);
            history.push_back(Timed { t, value });
        }
        None => {
            stats.record_first();
            history.push_back(Timed { t, value });
        }
    }
}

pub(super) fn prune<T>(history: &mut VecDeque<Timed<T>>, keep_from: f64) {
    while history.len() > 2 && history[1].t < keep_from {
        history.pop_front();
    }
}

pub(super) enum Lookup<T> {
    Found(T),
    /// The samples around t are too far apart.
    Missing,
    /// Nothing at or after t yet.
    NotYet,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(super) enum Kind {
    Found,
    Missing,
    NotYet,
}

impl<T> Lookup<T> {
    pub(super) fn kind(&self) -> Kind {
        match self {
            Self::Found(_) => Kind::Found,
            Self::Missing => Kind::Missing,
            Self::NotYet => Kind::NotYet,
        }
    }
}

pub(super) trait Interpolate: Copy {
    fn lerp(&self, other: &Self, s: f64) -> Self;
}

/// Linear interpolation between the samples either side of `t`.
pub(super) fn bracket<T: Interpolate>(
    history: &VecDeque<Timed<T>>,
    t: f64,
    max_gap_s: f64,
) -> Lookup<T> {
    let Some(after) = history.iter().position(|s| s.t >= t) else {
        return Lookup::NotYet;
    };
    let b = &history[after];
    if b.t == t {
        return Lookup::Found(b.value);
    }
    let Some(a) = after.checked_sub(1).map(|i| &history[i]) else {
        return Lookup::Missing;
    };
    if b.t - a.t > max_gap_s {
        return Lookup::Missing;
    }
    Lookup::Found(a.value.lerp(&b.value, (t - a.t) / (b.t - a.t)))
}

/// Whether a sample lies within `near` of `t` (see [`super::Measured`]).
pub(super) fn measured_near<T>(history: &VecDeque<Timed<T>>, t: f64, near: f64) -> bool {
    history.iter().any(|s| (s.t - t).abs() <= near)
}

/// The mean over `[from, to]` of the action the zero-order hold has in force; where
/// nothing was in force yet at `from` (a stream's first period), over the part where
/// something was. `None` when nothing was in force before `to`.
pub(super) fn mean_held(history: &VecDeque<Timed<Action>>, from: f64, to: f64) -> Option<Action> {
    let (mut rates, mut thrust, mut covered) = (Vector3::zeros(), 0.0, 0.0);
    for (i, report) in history.iter().enumerate() {
        let start = report.t.max(from);
        let end = history.get(i + 1).map_or(to, |next| next.t.min(to));
        if end > start {
            let weight = end - start;
            rates += report.value.rates_rad_s * weight;
            thrust += report.value.thrust * weight;
            covered += weight;
        }
    }
    (covered > 0.0).then(|| Action {
        rates_rad_s: rates / covered,
        thrust: thrust / covered,
    })
}

/// Zero-order hold: the action in force at `t` is the last one reported at or before it,
/// and only if a later report shows the stream was alive.
pub(super) fn hold(history: &VecDeque<Timed<Action>>, t: f64, max_gap_s: f64) -> Lookup<Action> {
    let Some(after) = history.iter().position(|s| s.t >= t) else {
        return Lookup::NotYet;
    };
    if history[after].t == t {
        return Lookup::Found(history[after].value);
    }
    match after.checked_sub(1).map(|i| &history[i]) {
        Some(a) if history[after].t - a.t <= max_gap_s => Lookup::Found(a.value),
        _ => Lookup::Missing,
    }
}
