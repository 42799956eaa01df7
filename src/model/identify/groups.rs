//! Each group of the nominal model fitted on part of a flight and judged on the rest: the
//! fit flies only where it predicts the held-out flight no worse than the prior does.

use nalgebra::DVector;

use super::fit::{self, Parameter};
use super::prior::{Prior, RATE_GAIN, RATE_TIME_CONSTANT_S};
use super::rows::Rows;
use crate::model::nominal::{Group, Source};

/// The rows a group is fitted on, judged on, and finally fitted on again.
pub struct Parts<'a> {
    pub seen: &'a Rows,
    pub held_out: &'a Rows,
    pub all: &'a Rows,
}

/// A linear group: `name`'s `parameters` of `y ~ X b` (both made from rows), fitted on
/// the seen rows, judged on the held-out ones against the prior and, where no worse,
/// fitted again on all of them.
pub fn linear(
    name: &str,
    parts: &Parts,
    columns: impl Fn(&Rows) -> Vec<DVector<f64>>,
    y: impl Fn(&Rows) -> DVector<f64>,
    parameters: &[Parameter],
) -> (Vec<f64>, Group) {
    let solve = |rows: &Rows| {
        let (x, y) = (columns(rows), y(rows));
        fit::constrained(&x, &y, parameters, fit::noise_variance(&x, &y))
    };
    let prior: Vec<f64> = parameters.iter().map(|p| p.prior).collect();
    let judge =
        |b: &[f64]| fit::mean_squared_error(&columns(parts.held_out), &y(parts.held_out), b);
    let prior_error = judge(&prior);
    let (error, source) = match solve(parts.seen) {
        None => (None, Source::prior("the fit had no finite solution")),
        Some(seen) => {
            let error = judge(&seen.value);
            (Some(error), Source::judged(error, prior_error))
        }
    };
    let fitted = match source {
        Source::Fit => solve(parts.all),
        Source::Prior { .. } => None,
    };
    let group = |value: Vec<f64>, std: Vec<f64>, at_bound: Vec<bool>, source| {
        let free: Vec<usize> = (0..parameters.len())
            .filter(|&j| parameters[j].low < parameters[j].high)
            .collect();
        let group = Group {
            name: name.to_owned(),
            value: free.iter().map(|&j| value[j]).collect(),
            std: free
                .iter()
                .map(|&j| Some(std[j]).filter(|s| s.is_finite()))
                .collect(),
            at_bound: free.iter().map(|&j| at_bound[j]).collect(),
            held_out_error: error,
            prior_error,
            source,
        };
        (value, group)
    };
    match fitted {
        Some(fit) => group(fit.value, fit.std, fit.at_bound, Source::Fit),
        None => {
            let source = match source {
                Source::Fit => Source::prior("the fit on the whole flight had no solution"),
                other => other,
            };
            let width = parameters.iter().map(|p| p.width).collect();
            group(prior, width, vec![false; parameters.len()], source)
        }
    }
}

/// A rate axis's first-order response: time constant, steady-state gain and the share of
/// it a period late.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Rate {
    pub time_constant_s: f64,
    /// The rate a held setpoint settles at, per unit of setpoint, inside [`RATE_GAIN`].
    pub gain: f64,
    pub lag_share: f64,
}

/// Candidate time constants, log-spaced over [`RATE_TIME_CONSTANT_S`].
const TIME_CONSTANTS: usize = 64;

impl Rate {
    fn prior(prior: &Prior, axis: usize) -> Self {
        Self {
            time_constant_s: prior.rate_time_constant_s(axis),
            gain: 1.0,
            lag_share: prior.rate_lag_share(),
        }
    }

    /// The share of the way to the setpoint the rate goes in one period.
    fn settle(&self, period_s: f64) -> f64 {
        1.0 - (-period_s / self.time_constant_s).exp()
    }

    /// The next rates it predicts for `rows`' `axis`: `w' = w + s (K (sp + l (sp_before -
    /// sp)) - w)`, the discrete response to the setpoint held over the period.
    fn predict(&self, rows: &Rows, axis: usize) -> DVector<f64> {
        let s = self.settle(rows.period_s);
        let (w, sp, before) = (
            &rows.rate[axis],
            &rows.setpoint[axis],
            &rows.previous_setpoint[axis],
        );
        let setpoint = sp + (before - sp) * self.lag_share;
        w + (setpoint * self.gain - w) * s
    }

    /// The mean squared error of the next rates it predicts.
    pub fn error(&self, rows: &Rows, axis: usize) -> f64 {
        (self.predict(rows, axis) - &rows.rate_next[axis]).norm_squared() / rows.n.max(1) as f64
    }
}

/// The rate response of `axis`, fitted on `rows`: for each candidate time constant the
/// gain, the lag share (inside [0, 1]) and a bias are a linear fit, and the prior on the
/// time constant (log-normal, a factor of e wide) is added to its cost. Also the 68 %
/// range of the time constant (where the cost is within 1 of its least).
///
/// With `s` the share of the way a period settles, the step is linear in the setpoint's
/// two parts: `w' - w + s w = a sp + b sp_before + c`, `a = s K (1 - l)`, `b = s K l`.
/// The gain is bounded on both sides ([`RATE_GAIN`]): a fit whose `a + b` leaves
/// `[s K_min, s]` is solved again on that bound, where it is one parameter fewer.
fn fit_rate(rows: &Rows, axis: usize, prior: &Prior) -> Option<(Rate, [f64; 2], bool)> {
    let (w, sp, before) = (
        &rows.rate[axis],
        &rows.setpoint[axis],
        &rows.previous_setpoint[axis],
    );
    let step = &rows.rate_next[axis] - w;
    let noise = fit::noise_variance(
        &[sp - w, before - w, DVector::from_element(rows.n, 1.0)],
        &step,
    );
    let tau_prior = prior.rate_time_constant_s(axis);
    let [low, high] = RATE_TIME_CONSTANT_S.map(f64::ln);
    let ones = DVector::from_element(rows.n, 1.0);
    let bias = Parameter {
        prior: 0.0,
        width: 10.0,
        low: f64::NEG_INFINITY,
        high: f64::INFINITY,
    };
    let lag_prior = prior.rate_lag_share();
    let cost = |tau: f64| {
        let s = 1.0 - (-rows.period_s / tau).exp();
        let y = &step + w * s;
        // Both parts of the setpoint free; the prior is a unit gain.
        let part = |share: f64| Parameter {
            prior: s * share,
            width: 0.5 * s,
            low: 0.0,
            high: s,
        };
        let columns = [sp.clone(), before.clone(), ones.clone()];
        let free = fit::constrained(
            &columns,
            &y,
            &[part(1.0 - lag_prior), part(lag_prior), bias],
            noise,
        )
        .map(|fit| (fit.cost, fit.value[0], fit.value[1]))
        .filter(|(_, a, b)| (RATE_GAIN[0] * s..=s).contains(&(a + b)));
        // On a bound of the gain: `y - s K sp = s K l (sp_before - sp) + c`.
        let on = |gain: f64| {
            let lag = Parameter {
                prior: s * gain * lag_prior,
                width: 0.5 * s,
                low: 0.0,
                high: s * gain,
            };
            let fit = fit::constrained(
                &[before - sp, ones.clone()],
                &(&y - sp * (s * gain)),
                &[lag, bias],
                noise,
            )?;
            let b = fit.value[0];
            Some((fit.cost, s * gain - b, b))
        };
        let (cost, a, b) = match free {
            Some(fit) => fit,
            None => [on(RATE_GAIN[0]), on(RATE_GAIN[1])]
                .into_iter()
                .flatten()
                .min_by(|x, y| x.0.total_cmp(&y.0))?,
        };
        let rate = Rate {
            time_constant_s: tau,
            gain: (a + b) / s,
            lag_share: b / (a + b),
        };
        Some((cost + (tau / tau_prior).ln().powi(2), rate))
    };
    let grid: Vec<(f64, Rate)> = (0..TIME_CONSTANTS)
        .filter_map(|k| {
            let tau = (low + (high - low) * k as f64 / (TIME_CONSTANTS - 1) as f64).exp();
            cost(tau)
        })
        .collect();
    let (_, best) = *grid.iter().min_by(|a, b| a.0.total_cmp(&b.0))?;
    // The optimum between the best candidate's neighbours, by golden section on ln(tau);
    // and a finer scan there for the range.
    let step_ln = (high - low) / (TIME_CONSTANTS - 1) as f64;
    let centre = best.time_constant_s.ln();
    let (mut a, mut b) = ((centre - step_ln).max(low), (centre + step_ln).min(high));
    let golden = 0.5 * (5f64.sqrt() - 1.0);
    let at = |ln: f64| cost(ln.exp()).map_or(f64::INFINITY, |(c, _)| c);
    for _ in 0..40 {
        let (c, d) = (b - golden * (b - a), a + golden * (b - a));
        if at(c) < at(d) {
            b = d;
        } else {
            a = c;
        }
    }
    let fine: Vec<(f64, Rate)> = (0..=20)
        .map(|k| (centre + step_ln * (k as f64 / 10.0 - 1.0)).clamp(low, high))
        .chain([0.5 * (a + b)])
        .filter_map(|ln| cost(ln.exp()))
        .collect();
    let all = || grid.iter().chain(&fine);
    let (least, rate) = *all().min_by(|a, b| a.0.total_cmp(&b.0))?;
    let within: Vec<f64> = all()
        .filter(|(c, _)| *c <= least + 1.0)
        .map(|(_, r)| r.time_constant_s)
        .collect();
    let range = [
        within.iter().copied().fold(f64::INFINITY, f64::min),
        within.iter().copied().fold(0.0, f64::max),
    ];
    let at_bound = rate.time_constant_s <= RATE_TIME_CONSTANT_S[0] * 1.0001
        || rate.time_constant_s >= RATE_TIME_CONSTANT_S[1] * 0.9999;
    Some((rate, range, at_bound))
}

/// The rate response of `axis`, judged like a linear group.
pub fn rate(parts: &Parts, axis: usize, prior: &Prior) -> (Rate, Group) {
    let name = format!("rate {}", ["p", "q", "r"][axis]);
    let fallback = Rate::prior(prior, axis);
    let prior_error = fallback.error(parts.held_out, axis);
    let (error, source) = match fit_rate(parts.seen, axis, prior) {
        None => (None, Source::prior("the fit had no finite solution")),
        Some((rate, ..)) => {
            let error = rate.error(parts.held_out, axis);
            (Some(error), Source::judged(error, prior_error))
        }
    };
    let fitted = match source {
        Source::Fit => fit_rate(parts.all, axis, prior),
        Source::Prior { .. } => None,
    };
    let (rate, range, at_bound, source) = match fitted {
        Some((rate, range, at_bound)) => (rate, range, at_bound, Source::Fit),
        None => {
            let tau = fallback.time_constant_s;
            let source = match source {
                Source::Fit => Source::prior("the fit on the whole flight had no solution"),
                other => other,
            };
            (
                fallback,
                [tau / std::f64::consts::E, tau * std::f64::consts::E],
                false,
                source,
            )
        }
    };
    let group = Group {
        name,
        value: vec![rate.time_constant_s, rate.gain, rate.lag_share],
        // The time constant's 68 % range, as half its width.
        std: vec![Some(0.5 * (range[1] - range[0])), None, None],
        // A unit gain is a tracking loop's, not a bound the fit ran into.
        at_bound: vec![at_bound, rate.gain <= RATE_GAIN[0] * 1.0001, false],
        held_out_error: error,
        prior_error,
        source,
    };
    (rate, group)
}
