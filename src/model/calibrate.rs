//! Recalibration of an ensemble's spread once it has trained: members trained on the same
//! data agree more than their error warrants, so the spread is scaled to hold the errors a
//! normal deviation would.

use burn::module::Module;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

use super::train::Trainer;
use super::{STATE, Window, numbers};
use crate::replay::ReplayBuffer;

/// Share of the errors the calibrated two-sigma band holds: a normal error's.
const COVERAGE: f64 = 0.95;
/// Windows the calibration samples.
const CALIBRATION_WINDOWS: usize = 64;

impl Trainer {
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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::synthetic::synthetic_buffer;
    use crate::model::train::tests::small;
    use crate::model::{ModelKind, Scaling};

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
