//! What is fitted on the replay once a model has trained: how much of the physics model's
//! residual flies, and the ensemble's spread (members trained on the same data agree more
//! than their error warrants, so the spread is scaled to hold the errors a normal
//! deviation would).

use burn::module::Module;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

use super::train::Trainer;
use super::{STATE, Window, WorldModel, numbers};
use crate::replay::ReplayBuffer;

/// Share of the errors the calibrated two-sigma band holds: a normal error's.
const COVERAGE: f64 = 0.95;
/// Windows the calibration samples.
const CALIBRATION_WINDOWS: usize = 64;

/// The horizon the residual is judged at: the evaluation's, which training (64 steps)
/// does not reach.
const JUDGED_STEPS: usize = 128;
/// Windows the residual is judged on.
const JUDGED_WINDOWS: usize = 32;
/// The shares of its bound the residual may fly at, whole first.
const RESIDUAL_SHARES: [f64; 4] = [1.0, 0.5, 0.25, 0.0];

/// What [`Trainer::judge_residual`] found: the share that flies, and each candidate's
/// score (the mean over position, velocity, attitude and rates of its RMSE over the
/// whole residual's).
#[derive(Debug, Clone, PartialEq)]
pub struct ResidualJudgement {
    pub share: f64,
    pub scores: Vec<(f64, f64)>,
}

impl Trainer {
    /// Fits the physics model's [`super::ModelConfig::residual_scale`] on `buffer`: on
    /// 128-step windows sampled uniformly, the share of its bound (1, 0.5, 0.25 or 0)
    /// whose rollouts are best on balance over the four groups. A residual trained on a
    /// recording whose estimate wanders (a real log's) can fit the noise of its 64 steps
    /// and carry the vehicle off over 128, where the identified physics alone holds; the
    /// share chosen is the one the evaluation's horizon says flies best. `None` (nothing
    /// changed) for the LSTM or where no window fits.
    pub fn judge_residual(&mut self, buffer: &ReplayBuffer) -> Option<ResidualJudgement> {
        if !matches!(self.model(), WorldModel::Physics(_)) {
            return None;
        }
        let history = self.model_config.history;
        let mut rng = ChaCha8Rng::seed_from_u64(self.config.seed ^ 0x5e1d);
        let sequences = buffer.sample_uniform(
            Window::length(history, JUDGED_STEPS),
            JUDGED_WINDOWS,
            &mut rng,
        );
        if sequences.is_empty() {
            return None;
        }
        // Off the autodiff backend, as the spread's calibration.
        let mut model = self.model().valid();
        let window = model.window(&sequences, history, &crate::model::device());
        let (truth, weights) = (
            numbers(window.targets.clone()),
            numbers(window.weights.clone()),
        );
        let errors: Vec<(f64, [f64; 4])> = RESIDUAL_SHARES
            .iter()
            .map(|&share| {
                if let WorldModel::Physics(physics) = &mut model {
                    physics.set_residual_scale(share);
                }
                let mean = numbers(model.predict(&window).mean);
                (share, group_rmse(&mean, &truth, &weights))
            })
            .collect();
        let whole = errors[0].1;
        let scores: Vec<(f64, f64)> = errors
            .iter()
            .map(|(share, e)| {
                let ratios = (0..4).map(|g| if whole[g] > 0.0 { e[g] / whole[g] } else { 1.0 });
                (*share, ratios.sum::<f64>() / 4.0)
            })
            .collect();
        let (share, _) = scores
            .iter()
            .copied()
            .filter(|(_, score)| score.is_finite())
            .min_by(|a, b| a.1.total_cmp(&b.1))?;
        self.set_residual_scale(share);
        Some(ResidualJudgement { share, scores })
    }

    /// Fits the ensemble's [`super::ModelConfig::spread_scale`] on `buffer` (recalibration, as in
    /// Kuleshov et al. 2018): on windows of the training horizon sampled uniformly, the
    /// scale that puts `COVERAGE` of the errors (every component of every step) inside
    /// twice the scaled spread. Returns it; `None` (nothing changed) for a single model or
    /// where no window fits or the members never differ.
    pub fn calibrate(&mut self, buffer: &ReplayBuffer) -> Option<f64> {
        let members = self.model().members();
        if members < 2 {
            return None;
        }
        let history = self.model_config.history;
        let mut rng = ChaCha8Rng::seed_from_u64(self.config.seed ^ 0xca1b);
        let sequences = buffer.sample_uniform(
            Window::length(history, self.config.horizon),
            CALIBRATION_WINDOWS,
            &mut rng,
        );
        if sequences.is_empty() {
            return None;
        }
        // Off the autodiff backend: no backward pass follows to free the graph that every
        // operation there registers.
        let model = self.model().valid();
        let window = model.window(&sequences, history, &crate::model::device());
        let prediction = model.predict(&window);
        let (mean, truth) = (numbers(prediction.mean), numbers(window.targets));
        let spread = numbers(prediction.spread?);
        let current = self.model().spread_scale();
        let mut ratios: Vec<f64> = mean
            .iter()
            .zip(&truth)
            .zip(&spread)
            .enumerate()
            .filter(|(_, (_, s))| **s > 0.0)
            .map(|(i, ((m, t), s))| {
                let mut error = f64::from(*m) - f64::from(*t);
                if (6..9).contains(&(i % STATE)) {
                    error = crate::dynamics::wrap_pi(error);
                }
                error.abs() / (f64::from(*s) / current)
            })
            .filter(|r| r.is_finite())
            .collect();
        if ratios.is_empty() {
            return None;
        }
        ratios.sort_by(f64::total_cmp);
        let at = ((ratios.len() - 1) as f64 * COVERAGE).round() as usize;
        let scale = (ratios[at] / 2.0).clamp(1e-2, 1e3);
        self.set_spread_scale(scale);
        Some(scale)
    }
}

/// The RMSE of `mean` against `truth` per group (position, velocity, attitude, rates),
/// each component weighted as the loss weighs it (0 where it was not measured).
fn group_rmse(mean: &[f32], truth: &[f32], weights: &[f32]) -> [f64; 4] {
    let mut total = [0.0; 4];
    let mut count = [0.0; 4];
    for (i, ((m, t), w)) in mean.iter().zip(truth).zip(weights).enumerate() {
        let c = i % STATE;
        let mut error = f64::from(*m) - f64::from(*t);
        if (6..9).contains(&c) {
            error = crate::dynamics::wrap_pi(error);
        }
        if error.is_finite() {
            total[c / 3] += f64::from(*w) * error * error;
            count[c / 3] += f64::from(*w);
        } else {
            total[c / 3] = f64::INFINITY;
        }
    }
    std::array::from_fn(|g| (total[g] / count[g].max(f64::MIN_POSITIVE)).sqrt())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::synthetic::synthetic_buffer;
    use crate::model::train::tests::small;
    use crate::model::{ModelKind, Scaling};

    /// Every weight times ten: a residual that adds loud noise.
    struct Loud;

    impl burn::module::ModuleMapper for Loud {
        fn map_float<const D: usize>(
            &mut self,
            param: burn::module::Param<burn::tensor::Tensor<D>>,
        ) -> burn::module::Param<burn::tensor::Tensor<D>> {
            param.map(|t| (t * 10.0).detach().require_grad())
        }
    }

    #[test]
    fn a_residual_flies_only_as_far_as_the_evaluation_s_horizon_says_it_helps() {
        let buffer = synthetic_buffer(2000);
        let scaling = || Scaling::from_normaliser(buffer.normaliser());
        // Beside the nominal model identified from the flight, a residual of noise.
        let (model, train) = small(ModelKind::Physics);
        let mut noisy = Trainer::new(model.clone().identified(&buffer), train.clone(), scaling());
        noisy.poison_for_test(&mut Loud);
        let judged = noisy
            .judge_residual(&buffer)
            .expect("a physics model is judged");
        assert!(judged.share < 1.0, "{judged:?}");
        assert_eq!(noisy.model_config.residual_scale, judged.share);
        // Training fits the residual whole again.
        noisy.step(&buffer).unwrap();
        assert_eq!(noisy.model_config.residual_scale, 1.0);
        // Beside a prior of the weight alone, the trained residual is the model.
        let mut needed = Trainer::new(model, train, scaling());
        while !needed.done() {
            needed.step(&buffer).unwrap();
        }
        let judged = needed.judge_residual(&buffer).unwrap();
        assert_eq!(judged.share, 1.0, "{judged:?}");
        let (rnn, train) = small(ModelKind::Rnn);
        let mut rnn = Trainer::new(rnn, train, scaling());
        assert_eq!(rnn.judge_residual(&buffer), None);
    }

    #[test]
    fn calibration_puts_most_errors_inside_two_sigma_on_windows_it_did_not_fit() {
        let buffer = synthetic_buffer(800);
        let (model, train) = small(ModelKind::Physics);
        let mut trainer = Trainer::new(model, train, Scaling::from_normaliser(buffer.normaliser()));
        while !trainer.done() {
            trainer.step(&buffer).unwrap();
        }
        let within = |trainer: &Trainer| {
            let windows = crate::eval::id_windows(&buffer, 4, 8, 32, 77).unwrap();
            crate::eval::evaluate(trainer.model(), &windows, 4)
                .calibration
                .expect("an ensemble is calibrated")
                .within_2_sigma
        };
        let raw = within(&trainer);
        let scale = trainer.calibrate(&buffer).expect("five members differ");
        assert_eq!(trainer.model_config.spread_scale, scale);
        let calibrated = within(&trainer);
        assert!(
            (0.85..=1.0).contains(&calibrated) && (calibrated - raw).abs() > 0.05,
            "scale {scale:.2}: {raw:.3} -> {calibrated:.3} inside 2 sigma"
        );
        let (single, train) = small(ModelKind::Rnn);
        let mut single = Trainer::new(single, train, Scaling::from_normaliser(buffer.normaliser()));
        assert_eq!(single.calibrate(&buffer), None);
    }
}
