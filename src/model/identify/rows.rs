//! The regressors of the identification, one row per transition that has a neighbour on
//! each side in its segment, and the split of a flight into the part a fit sees and the
//! part it is judged on.

use nalgebra::{DVector, Vector3};

use crate::dynamics::STANDARD_GRAVITY_M_S2;
use crate::replay::Transition;
use crate::telemetry::Measured;

/// Transitions in a block of the split: 2 s on the 20 Hz grid.
const BLOCK: usize = 40;
/// Every this many blocks, one is held out (a fifth of the flight).
const HELD_OUT_EVERY: usize = 5;

/// The regressors, column by column.
#[derive(Debug, Clone)]
pub struct Rows {
    /// Rows.
    pub n: usize,
    /// The mean grid period \[s].
    pub period_s: f64,
    /// Body force per axis that the velocity's change asks for \[N].
    pub force: [DVector<f64>; 3],
    /// The thrust command applied over the central difference's span.
    pub thrust: DVector<f64>,
    pub velocity: [DVector<f64>; 3],
    pub rate: [DVector<f64>; 3],
    pub rate_next: [DVector<f64>; 3],
    pub setpoint: [DVector<f64>; 3],
    pub previous_setpoint: [DVector<f64>; 3],
}

/// One transition's regressors (see [`Rows`]).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Row {
    /// The period the transition spans to the next \[s].
    pub period_s: f64,
    pub force: [f64; 3],
    pub thrust: f64,
    pub velocity: [f64; 3],
    pub rate: [f64; 3],
    pub rate_next: [f64; 3],
    pub setpoint: [f64; 3],
    pub previous_setpoint: [f64; 3],
}

impl Row {
    /// The row of the `k`-th of `transitions` (recorded order) for a vehicle of
    /// `mass_kg`, where it has one (see [`Rows::new`]).
    pub fn at(transitions: &[Transition], k: usize, mass_kg: f64) -> Option<Self> {
        if k == 0 || k + 1 >= transitions.len() {
            return None;
        }
        let (b, a) = span(transitions, k)?;
        let velocity = |t: &Transition| Vector3::new(t.state[3], t.state[4], t.state[5]);
        let (before, here, next) = (&transitions[k - 1], &transitions[k], &transitions[k + 1]);
        let held = &transitions[b..a];
        let span_s: f64 = held.iter().map(|t| t.dt_s).sum();
        // An unmeasured velocity here is where the two measured ones put it.
        let v = match here.measured.all_of(Measured::VELOCITY) {
            true => velocity(here),
            false => {
                let share = held[..k - b].iter().map(|t| t.dt_s).sum::<f64>() / span_s;
                velocity(&transitions[b]).lerp(&velocity(&transitions[a]), share)
            }
        };
        let rates = Vector3::new(here.state[9], here.state[10], here.state[11]);
        let (roll, pitch) = (here.state[6], here.state[7]);
        let gravity_body = STANDARD_GRAVITY_M_S2
            * Vector3::new(
                -pitch.sin(),
                roll.sin() * pitch.cos(),
                roll.cos() * pitch.cos(),
            );
        let coriolis = rates.cross(&v);
        let dv = (velocity(&transitions[a]) - velocity(&transitions[b])) / span_s;
        Some(Self {
            period_s: here.dt_s,
            force: std::array::from_fn(|i| mass_kg * (dv[i] + coriolis[i] - gravity_body[i])),
            // An action holds from its sample to the next: the thrust over the span.
            thrust: held.iter().map(|t| t.action[3] * t.dt_s).sum::<f64>() / span_s,
            velocity: v.into(),
            rate: rates.into(),
            rate_next: std::array::from_fn(|i| next.state[9 + i]),
            setpoint: std::array::from_fn(|i| here.action[i]),
            previous_setpoint: std::array::from_fn(|i| before.action[i]),
        })
    }
}

impl Rows {
    /// The rows of `transitions` (recorded order) for a vehicle of `mass_kg`.
    ///
    /// Derivatives are central differences inside a segment, so a gap or an interrupt never
    /// makes a derivative of two flights; the thrust they are regressed on is the mean of
    /// the commands held over that span. A difference is taken between measured
    /// velocities only: where the neighbour is interpolated (a log's 10 Hz position on
    /// the 20 Hz grid), the one a step further, up to [`REACH`] steps away. No row is made
    /// where the actuators had no authority to spare (saturated, the rate loop cannot
    /// follow its setpoint) or of rates and attitude that were not measured.
    pub fn new(transitions: &[Transition], mass_kg: f64) -> Self {
        let rows: Vec<Row> = (1..transitions.len().saturating_sub(1))
            .filter_map(|k| Row::at(transitions, k, mass_kg))
            .collect();
        let n = rows.len();
        let column = |f: &dyn Fn(&Row) -> f64| DVector::from_iterator(n, rows.iter().map(f));
        let axes =
            |f: &dyn Fn(&Row) -> [f64; 3]| std::array::from_fn(|i| column(&|r: &Row| f(r)[i]));
        Self {
            n,
            period_s: rows.iter().map(|r| r.period_s).sum::<f64>() / n.max(1) as f64,
            force: axes(&|r| r.force),
            thrust: column(&|r| r.thrust),
            velocity: axes(&|r| r.velocity),
            rate: axes(&|r| r.rate),
            rate_next: axes(&|r| r.rate_next),
            setpoint: axes(&|r| r.setpoint),
            previous_setpoint: axes(&|r| r.previous_setpoint),
        }
    }

    /// The translation regressors of `axis` (the thrust first on D), all with the sign
    /// of a force that opposes motion or lifts: `-T`, `-v`, `-v|v|`.
    pub fn translation(&self, axis: usize) -> Vec<DVector<f64>> {
        let v = &self.velocity[axis];
        let mut columns = vec![-v.clone(), -v.component_mul(&v.abs())];
        if axis == 2 {
            columns.insert(0, -self.thrust.clone());
        }
        columns
    }
}

/// How many steps a velocity difference reaches for a measured velocity on each side.
const REACH: usize = 2;

/// The measured velocities the row at `k` differences, `(before, after)`: the nearest on
/// each side within [`REACH`] steps, all in `k`'s segment; `None` where there is none, or
/// where the row would hold what was not measured or was flown saturated.
fn span(transitions: &[Transition], k: usize) -> Option<(usize, usize)> {
    let (here, next) = (&transitions[k], &transitions[k + 1]);
    let one_flight = |t: &Transition| t.segment == here.segment && t.dt_s > 0.0;
    if !(here.measured.all_of(Measured::ATTITUDE)
        && here.measured.all_of(Measured::RATES)
        && next.measured.all_of(Measured::RATES))
        || next.segment != here.segment
    {
        return None;
    }
    let before = (1..=REACH.min(k))
        .map(|j| k - j)
        .take_while(|&i| one_flight(&transitions[i]))
        .find(|&i| transitions[i].measured.all_of(Measured::VELOCITY))?;
    let after = (k + 1..=(k + REACH).min(transitions.len() - 1))
        .take_while(|&i| transitions[i].segment == here.segment && transitions[i - 1].dt_s > 0.0)
        .find(|&i| transitions[i].measured.all_of(Measured::VELOCITY))?;
    let flown_saturated = transitions[before..after].iter().any(|t| t.saturated);
    (!flown_saturated && one_flight(here)).then_some((before, after))
}

/// `transitions` split into the part a fit sees and the part it is judged on: blocks of
/// [`BLOCK`] transitions, one in [`HELD_OUT_EVERY`] held out. Each block is a segment of
/// its own in both, so no difference or observer runs across the seam.
pub fn split(transitions: &[Transition]) -> (Vec<Transition>, Vec<Transition>) {
    let block = BLOCK;
    let mut seen = Vec::with_capacity(transitions.len());
    let mut judged = Vec::with_capacity(transitions.len() / HELD_OUT_EVERY + block);
    let mut segment = 0u32;
    let mut last = None;
    for (k, t) in transitions.iter().enumerate() {
        let index = k / block;
        if last != Some((index, t.segment)) {
            segment += 1;
            last = Some((index, t.segment));
        }
        let held = index % HELD_OUT_EVERY == HELD_OUT_EVERY - 1;
        let part = if held { &mut judged } else { &mut seen };
        part.push(Transition { segment, ..*t });
    }
    (seen, judged)
}

/// Whether the `k`-th transition of a flight is in the part [`split`] holds out.
#[cfg(test)]
pub fn held_out(k: usize) -> bool {
    (k / BLOCK) % HELD_OUT_EVERY == HELD_OUT_EVERY - 1
}

/// The sum of squares of `y` about its mean.
pub fn spread(y: &DVector<f64>) -> f64 {
    let mean = y.mean();
    y.iter().map(|v| (v - mean).powi(2)).sum()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::replay::Source;

    #[test]
    fn the_split_holds_out_a_fifth_in_blocks_that_are_segments_of_their_own() {
        let flight: Vec<Transition> = (0..400)
            .map(|k| Transition {
                time_s: k as f64 * 0.05,
                state: [0.0; 12],
                action: [0.0; 4],
                dt_s: 0.05,
                source: Source::Chirp,
                segment: 0,
                measured: crate::telemetry::Measured::ALL,
                saturated: false,
            })
            .collect();
        let (seen, held_out) = split(&flight);
        assert_eq!(seen.len(), 320);
        assert_eq!(held_out.len(), 80);
        // No segment is in both parts.
        assert!(
            held_out
                .iter()
                .all(|h| seen.iter().all(|s| s.segment != h.segment))
        );
        // The held-out blocks are two segments, each one block long.
        let mut segments: Vec<u32> = held_out.iter().map(|t| t.segment).collect();
        segments.dedup();
        assert_eq!(segments.len(), 2);
    }
}
