//! The paper's evaluation: open-loop rollouts of a world model on recorded actions, from
//! the start of each window (as the model estimates it), and the RMSE of every state
//! component against what the vehicle did. In-distribution: 128-step windows sampled from
//! the replay the model was trained on. Out-of-distribution: a hover-to-forward-flight
//! transition never in the training data, 50 steps at 20 Hz.
//!
//! A rollout whose error leaves the range any multirotor flies in ([`physical`]) has
//! diverged: it is stopped there and counted, and the table is the RMSE over the rollouts that did not,
//! so a table is always numbers and says how many it left out.

pub mod adapt;
mod calibration;
mod divergence;
pub mod ood;
pub mod plot;
pub mod reference;

use burn::module::Module;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

use crate::dynamics::wrap_pi;
use crate::model::{STATE, Window, WorldModel, numbers};
use crate::replay::{ReplayBuffer, Sequence};
pub use calibration::Calibration;
pub use divergence::{Divergence, physical};

/// The paper's in-distribution rollout length.
pub const ID_STEPS: usize = 128;
/// The paper's out-of-distribution rollout length.
pub const OOD_STEPS: usize = 50;

#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct Position {
    pub n: f64,
    pub e: f64,
    pub d: f64,
    pub overall: f64,
}

#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct BodyVelocity {
    pub f: f64,
    pub r: f64,
    pub d: f64,
    pub overall: f64,
}

#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct Axes {
    pub x: f64,
    pub y: f64,
    pub z: f64,
    pub overall: f64,
}

/// RMSE per state component in the paper's layout (Tables 1-2); each group's overall is
/// the RMS of its three components.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct RmseTable {
    /// Earth frame \[m].
    pub position: Position,
    /// Body frame [m/s].
    pub velocity: BodyVelocity,
    /// Roll, pitch, yaw \[rad].
    pub attitude: Axes,
    /// Body rates [rad/s].
    pub rates: Axes,
    /// The rollouts the table leaves out.
    pub divergence: Divergence,
}

impl RmseTable {
    /// From the 12 per-component RMSEs; one that is not a number was not scored (nothing
    /// measured it: JSON `null`, `-` in the text) and each group's overall is over the
    /// components that were.
    pub fn from_components(c: &[f64; STATE]) -> Self {
        let overall = |g: usize| {
            let scored: Vec<f64> = c[3 * g..3 * g + 3]
                .iter()
                .copied()
                .filter(|v| !v.is_nan())
                .collect();
            match scored.len() {
                0 => f64::NAN,
                n => (scored.iter().map(|v| v * v).sum::<f64>() / n as f64).sqrt(),
            }
        };
        Self {
            position: Position {
                n: c[0],
                e: c[1],
                d: c[2],
                overall: overall(0),
            },
            velocity: BodyVelocity {
                f: c[3],
                r: c[4],
                d: c[5],
                overall: overall(1),
            },
            attitude: Axes {
                x: c[6],
                y: c[7],
                z: c[8],
                overall: overall(2),
            },
            rates: Axes {
                x: c[9],
                y: c[10],
                z: c[11],
                overall: overall(3),
            },
            divergence: Divergence::default(),
        }
    }

    /// From `squares`, the sum of each component's squared errors over its `points` (the
    /// measured ones; a component with none is not scored), with the rollouts
    /// `divergence` left out.
    pub fn from_squares(
        squares: &[f64; STATE],
        points: &[usize; STATE],
        divergence: Divergence,
    ) -> Self {
        Self {
            divergence,
            ..Self::from_components(&root_mean(squares, points))
        }
    }

    /// The four groups' overall RMSE (position, velocity, attitude, rates).
    pub fn overall(&self) -> [f64; 4] {
        [
            self.position.overall,
            self.velocity.overall,
            self.attitude.overall,
            self.rates.overall,
        ]
    }

    /// The paper's table, one row per group.
    pub fn render(&self) -> String {
        let rows = [
            (
                "Position (Earth) [m]",
                ["N", "E", "D"],
                self.position_values(),
            ),
            (
                "Velocity (Body) [m/s]",
                ["F", "R", "D"],
                self.velocity_values(),
            ),
            (
                "Attitude [rad]",
                ["x", "y", "z"],
                axes_values(&self.attitude),
            ),
            (
                "Angular velocity [rad/s]",
                ["x", "y", "z"],
                axes_values(&self.rates),
            ),
        ];
        let mut out = String::new();
        let shown = |v: f64| match v.is_nan() {
            true => "-".to_owned(),
            false => format!("{v:.3}"),
        };
        for (name, labels, values) in rows {
            out.push_str(&format!(
                "  {name:<26}{:>8}{:>8}{:>8}{:>9}\n  {:<26}{:>8}{:>8}{:>8}{:>9}\n",
                labels[0],
                labels[1],
                labels[2],
                "Overall",
                "RMSE",
                shown(values[0]),
                shown(values[1]),
                shown(values[2]),
                shown(values[3])
            ));
        }
        if self
            .overall()
            .iter()
            .chain(&self.position_values())
            .any(|v| v.is_nan())
        {
            out.push_str("  (-: not measured in the recorded flight, so not scored)\n");
        }
        if let Some(line) = self.divergence.describe() {
            out.push_str(&format!("  ({line})\n"));
        }
        out
    }

    fn position_values(&self) -> [f64; 4] {
        let p = self.position;
        [p.n, p.e, p.d, p.overall]
    }

    fn velocity_values(&self) -> [f64; 4] {
        let v = self.velocity;
        [v.f, v.r, v.d, v.overall]
    }
}

fn axes_values(a: &Axes) -> [f64; 4] {
    [a.x, a.y, a.z, a.overall]
}

/// One evaluation: the table and the error over time behind it.
#[derive(Debug, Clone, PartialEq)]
pub struct Evaluation {
    pub table: RmseTable,
    /// RMSE across rollouts at each step, per component `[T][12]`.
    pub rmse_over_time: Vec<[f64; STATE]>,
    /// The first rollout's signed error at each step (for the paper's figures).
    pub error_over_time: Vec<[f64; STATE]>,
    pub rollouts: usize,
    pub steps: usize,
    /// Whether every prediction was a finite number.
    pub finite: bool,
    /// How well an ensemble's spread tells its error; `None` for a single model.
    pub calibration: Option<Calibration>,
}

#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum EvalError {
    #[error(
        "the replay holds no contiguous stretch of {steps} steps ({seconds:.1} s) for a {rollout}-step rollout; collect longer"
    )]
    NotEnoughData {
        steps: usize,
        seconds: f64,
        rollout: usize,
    },
    #[error("the {0}-step test sequence is shorter than the model's history plus one step")]
    TooShort(usize),
}

/// Rolls `model` out over `sequences` (each `history + steps + 1` long) and scores it.
pub fn evaluate(model: &WorldModel, sequences: &[Sequence], history: usize) -> Evaluation {
    // Off the autodiff backend: there every operation registers a step in the graph,
    // tracked or not, and only a backward pass frees it (a service that judged every
    // few seconds grew by megabytes a minute).
    let model = model.valid();
    let window = model.window(sequences, history, &crate::model::device());
    let (b, t) = (window.batch(), window.horizon());
    let prediction = model.predict(&window);
    let predicted = numbers(prediction.mean);
    let spread = prediction.spread.map(numbers);
    let truth = numbers(window.targets);
    let finite = predicted.iter().all(|v| v.is_finite());
    let state = |values: &[f32], i: usize, k: usize| -> [f64; STATE] {
        std::array::from_fn(|c| f64::from(values[(i * t + k) * STATE + c]))
    };
    let stopped: Vec<usize> = (0..b)
        .map(|i| {
            (0..t)
                .find(|&k| !physical(&state(&predicted, i, k), &state(&truth, i, k)))
                .unwrap_or(t)
        })
        .collect();
    let divergence = Divergence::new(&stopped, t);
    let mut sum = vec![[0.0f64; STATE]; t];
    let mut counted = vec![[0usize; STATE]; t];
    let mut first = vec![[0.0f64; STATE]; t];
    let mut total = [0.0f64; STATE];
    let mut points = [0usize; STATE];
    let mut errors = Vec::with_capacity(b * t);
    let mut spreads = Vec::with_capacity(b * t);
    for i in 0..b {
        for k in 0..t {
            let counts = divergence.counts(stopped[i], t, k);
            let predicted = state(&predicted, i, k);
            let truth = state(&truth, i, k);
            let error: [f64; STATE] =
                std::array::from_fn(|c| component_error(c, predicted[c], truth[c]));
            if i == 0 {
                first[k] = error.map(|e| if k < stopped[0] { e } else { f64::NAN });
            }
            if !counts {
                continue;
            }
            // Only what was measured is scored: an interpolated target would judge the
            // interpolation.
            let measured = sequences[i][history + k + 1].measured;
            for c in (0..STATE).filter(|&c| measured.component(c)) {
                sum[k][c] += error[c] * error[c];
                total[c] += error[c] * error[c];
                counted[k][c] += 1;
                points[c] += 1;
            }
            errors.push(std::array::from_fn(|c| match measured.component(c) {
                true => error[c],
                false => f64::NAN,
            }));
            if let Some(spread) = &spread {
                spreads.push(state(spread, i, k));
            }
        }
    }
    let table = RmseTable::from_squares(&total, &points, divergence);
    let components = root_mean(&total, &points);
    let calibration = spread
        .is_some()
        .then(|| Calibration::new(&errors, &spreads, &components));
    Evaluation {
        table,
        rmse_over_time: sum
            .iter()
            .zip(&counted)
            .map(|(row, n)| root_mean(row, n))
            .collect(),
        error_over_time: first,
        rollouts: b,
        steps: t,
        finite,
        calibration,
    }
}

/// Each component's root mean square: `squares` summed over `points` of it (not a number
/// where there were none).
fn root_mean(squares: &[f64; STATE], points: &[usize; STATE]) -> [f64; STATE] {
    std::array::from_fn(|c| match points[c] {
        0 => f64::NAN,
        n => (squares[c] / n as f64).sqrt(),
    })
}

/// The error of component `c` of a predicted state: attitude wrapped to +-pi, and a
/// prediction that is not a number counted as infinitely wrong.
fn component_error(c: usize, predicted: f64, truth: f64) -> f64 {
    let error = predicted - truth;
    let error = if (6..9).contains(&c) {
        wrap_pi(error)
    } else {
        error
    };
    if error.is_finite() {
        error
    } else {
        f64::INFINITY
    }
}

/// `count` in-distribution windows of [`ID_STEPS`] sampled uniformly from `buffer`.
///
/// # Errors
/// [`EvalError::NotEnoughData`] when no window fits.
pub fn id_windows(
    buffer: &ReplayBuffer,
    history: usize,
    steps: usize,
    count: usize,
    seed: u64,
) -> Result<Vec<Sequence>, EvalError> {
    let length = Window::length(history, steps);
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let sequences = buffer.sample_uniform(length, count, &mut rng);
    if sequences.is_empty() {
        return Err(EvalError::NotEnoughData {
            steps: length,
            seconds: length as f64 / crate::telemetry::GRID_HZ,
            rollout: steps,
        });
    }
    Ok(sequences)
}

#[cfg(test)]
mod tests;
