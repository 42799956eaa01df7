use super::*;
use crate::model::ModelKind;
use crate::model::synthetic::synthetic_buffer;

/// A tensor's numbers.
pub(crate) fn values<const D: usize>(t: Tensor<D>) -> Vec<f32> {
    t.into_data().try_to_vec::<f32>().unwrap()
}

/// Each error's weight in the fused passes' tests: every component its own.
pub(crate) const TEST_FACTOR: [f32; STATE] =
    [1.0, 1.1, 1.2, 1.3, 1.4, 1.5, 1.6, 1.7, 1.8, 1.9, 2.0, 2.1];

/// Asserts that a fused pass's loss is the tape's `want` and that each of its
/// gradients, `(name, fused, tape)`, is the tape's; the count of the tape's gradient
/// entries that are exactly zero.
pub(crate) fn assert_gradients_match(
    loss: f64,
    want: f64,
    gradients: Vec<(String, Vec<f32>, Vec<f32>)>,
) -> usize {
    assert!(
        (loss - want).abs() <= 1e-5 * want,
        "loss: fused {loss} vs autodiff {want}"
    );
    let mut zeros = 0;
    for (name, have, want) in gradients {
        let largest = want.iter().fold(0.0f32, |m, v| m.max(v.abs()));
        assert!(largest > 0.0, "{name}: no gradient at all");
        zeros += want.iter().filter(|v| **v == 0.0).count();
        for (i, (h, w)) in have.iter().zip(&want).enumerate() {
            assert!(
                (h - w).abs() <= 1e-4 * largest,
                "{name}[{i}]: fused {h} vs autodiff {w} (largest {largest})"
            );
        }
    }
    zeros
}

pub(crate) fn small(kind: ModelKind) -> (ModelConfig, TrainConfig) {
    let model = ModelConfig {
        hidden: 16,
        history: 4,
        action_memory: 2,
        seed: 3,
        ..ModelConfig::new(kind)
    };
    let train = TrainConfig {
        updates: 40,
        batch: 8,
        horizon: 8,
        horizon_start: 4,
        learning_rate: 3e-3,
        seed: 5,
        ..TrainConfig::default()
    };
    (model, train)
}

#[test]
fn the_loss_goes_down_on_a_fixed_seed() {
    let buffer = synthetic_buffer(600);
    for kind in ModelKind::ALL {
        let (model, train) = small(kind);
        let train = TrainConfig {
            horizon_start: 8,
            ..train
        };
        let mut trainer = Trainer::new(model, train, Scaling::from_normaliser(buffer.normaliser()));
        let mut losses = Vec::new();
        while !trainer.done() {
            losses.push(trainer.step(&buffer).unwrap());
        }
        let first: f64 = losses[..5].iter().sum();
        let last: f64 = losses[losses.len() - 5..].iter().sum();
        assert!(last < 0.7 * first, "{kind}: loss {first:.4} -> {last:.4}");
    }
}

#[test]
fn the_same_seed_trains_the_same_model() {
    let buffer = synthetic_buffer(400);
    let run = || {
        let (model, train) = small(ModelKind::Physics);
        let mut trainer = Trainer::new(
            model,
            TrainConfig {
                updates: 5,
                ..train
            },
            Scaling::from_normaliser(buffer.normaliser()),
        );
        (0..5)
            .map(|_| trainer.step(&buffer).unwrap())
            .collect::<Vec<_>>()
    };
    assert_eq!(run(), run());
}

#[test]
fn too_little_data_is_named() {
    let buffer = synthetic_buffer(5);
    let (model, train) = small(ModelKind::Rnn);
    let mut trainer = Trainer::new(model, train, Scaling::from_normaliser(buffer.normaliser()));
    let error = trainer.step(&buffer).unwrap_err();
    assert!(
        matches!(error, TrainError::NotEnoughData { steps: 9, .. }),
        "{error}"
    );
    assert!(error.to_string().contains("collect longer"));
}

#[test]
fn the_horizon_grows_over_the_curriculum() {
    let config = TrainConfig::default();
    assert_eq!(config.horizon_at(0), 8);
    assert_eq!(config.horizon_at(1000), 36);
    assert_eq!(config.horizon_at(2000), 64);
    assert_eq!(config.horizon_at(4999), 64);
}
