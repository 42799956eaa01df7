//! The baseline the online identification is measured against: each group refitted by
//! plain least squares on the rows it remembers, from scratch.

use nalgebra::{DMatrix, DVector};

use super::{DRAG_MEMORY_S, Estimate, RATE_MEMORY_S, THRUST_MEMORY_S};
use crate::model::identify::rows::Rows;
use crate::replay::Transition;

/// Least squares of `y` on `columns`, over their last `n` rows.
fn solve(columns: &[&DVector<f64>], y: &DVector<f64>, n: usize) -> Vec<f64> {
    let n = n.min(y.len());
    let start = y.len() - n;
    let x = DMatrix::from_fn(n, columns.len(), |r, c| columns[c][start + r]);
    let y = y.rows(start, n).into_owned();
    x.svd(true, true).solve(&y, 1e-12).map_or_else(
        |_| vec![f64::NAN; columns.len()],
        |beta| beta.iter().copied().collect(),
    )
}

/// The estimate plain least squares makes of the newest `transitions` for a vehicle of
/// `mass_kg` whose drag along D is `drag_d` (linear, quadratic): the thrust on the rows
/// of the last [`THRUST_MEMORY_S`], the rates on [`RATE_MEMORY_S`], drag on
/// [`DRAG_MEMORY_S`] (with the steady force beside it), with no prior and no bounds.
pub fn refit(transitions: &[Transition], mass_kg: f64, drag_d: [f64; 2]) -> Estimate {
    let rows = Rows::new(transitions, mass_kg);
    let window = |memory_s: f64| (memory_s / rows.period_s.max(1e-3)).round() as usize;
    let v = &rows.velocity[2];
    let lift = &rows.force[2] + v * drag_d[0] + v.component_mul(&v.abs()) * drag_d[1];
    let thrust = -solve(&[&rows.thrust], &lift, window(THRUST_MEMORY_S))[0];
    let ones = DVector::from_element(rows.n, 1.0);
    let drag: Vec<Vec<f64>> = (0..2)
        .map(|axis| {
            let v = &rows.velocity[axis];
            let columns = [&-v, &-v.component_mul(&v.abs()), &ones];
            solve(&columns, &rows.force[axis], window(DRAG_MEMORY_S))
        })
        .collect();
    let mut estimate = Estimate {
        thrust_n: thrust,
        drag_linear_n_s_m: [drag[0][0], drag[1][0]],
        drag_quadratic_n_s2_m2: [drag[0][1], drag[1][1]],
        force_offset_n: [drag[0][2], drag[1][2]],
        rate_offset_rad_s: [0.0; 3],
        rate_time_constant_s: [0.0; 3],
        rate_gain: [0.0; 3],
        rate_lag_share: [0.0; 3],
        // The refit is of the transitions alone (the bench's baseline).
        motor_share: [f64::NAN; 4],
    };
    for axis in 0..3 {
        let step = &rows.rate_next[axis] - &rows.rate[axis];
        let minus_w = -&rows.rate[axis];
        let columns = [
            &rows.setpoint[axis],
            &rows.previous_setpoint[axis],
            &minus_w,
            &ones,
        ];
        let beta = solve(&columns, &step, window(RATE_MEMORY_S));
        let (a, b, s) = (beta[0], beta[1], beta[2]);
        estimate.rate_time_constant_s[axis] = -rows.period_s / (1.0 - s).ln();
        estimate.rate_offset_rad_s[axis] = beta[3] / s;
        estimate.rate_gain[axis] = (a + b) / s;
        estimate.rate_lag_share[axis] = b / (a + b);
    }
    estimate
}
