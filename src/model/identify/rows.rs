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
        let spans: Vec<(usize, usize, usize)> = (1..transitions.len().saturating_sub(1))
            .filter_map(|k| span(transitions, k).map(|(b, a)| (b, k, a)))
            .collect();
        let n = spans.len();
        let column = || [DVector::zeros(n), DVector::zeros(n), DVector::zeros(n)];
        let mut rows = Self {
            n,
            period_s: spans
                .iter()
                .map(|&(_, k, _)| transitions[k].dt_s)
                .sum::<f64>()
                / n.max(1) as f64,
            force: column(),
            thrust: DVector::zeros(n),
            velocity: column(),
            rate: column(),
            rate_next: column(),
            setpoint: column(),
            previous_setpoint: column(),
        };
        let velocity = |t: &Transition| Vector3::new(t.state[3], t.state[4], t.state[5]);
        for (row, &(b, k, a)) in spans.iter().enumerate() {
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
            for axis in 0..3 {
                rows.force[axis][row] = mass_kg * (dv[axis] + coriolis[axis] - gravity_body[axis]);
                rows.velocity[axis][row] = v[axis];
                rows.rate_next[axis][row] = next.state[9 + axis];
                rows.rate[axis][row] = rates[axis];
                rows.setpoint[axis][row] = here.action[axis];
                rows.previous_setpoint[axis][row] = before.action[axis];
            }
            // An action holds from its sample to the next: the thrust over the span.
            rows.thrust[row] = held.iter().map(|t| t.action[3] * t.dt_s).sum::<f64>() / span_s;
        }
        rows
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
