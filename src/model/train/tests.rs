use super::*;
use crate::model::ModelKind;
use crate::model::synthetic::synthetic_buffer;
use crate::replay::Sequence;
use crate::telemetry::Measured;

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

/// `sequences` as a log with slower streams would leave them: position interpolated at
/// every other transition (10 Hz on the 20 Hz grid), the rates at every third.
pub(crate) fn partly_measured(mut sequences: Vec<Sequence>) -> Vec<Sequence> {
    for sequence in &mut sequences {
        for t in sequence.iter_mut() {
            let k = (t.time_s * crate::telemetry::GRID_HZ).round() as i64;
            t.measured.set(Measured::POSITION, k % 2 == 0);
            t.measured.set(Measured::VELOCITY, k % 2 == 0);
            t.measured.set(Measured::RATES, k % 3 != 0);
        }
    }
    sequences
}

#[test]
fn a_target_that_was_not_measured_moves_no_loss_and_the_rest_keep_their_scale() {
    use crate::model::WindowValues;
    let buffer = synthetic_buffer(200);
    let mut rng = ChaCha8Rng::seed_from_u64(2);
    let sequences = partly_measured(buffer.sample(Window::length(4, 6), 3, &mut rng));
    let values = WindowValues::from_sequences(&sequences, 4);
    let mean = values.weights.iter().sum::<f32>() / values.weights.len() as f32;
    assert!((mean - 1.0).abs() < 1e-5, "weights average {mean}");
    let device = crate::model::training_device();
    let loss = |values: &WindowValues| {
        let window = Window::from_values(values, &device);
        let zero = window.targets.zeros_like();
        f64::from(weighted_loss(zero, &window, &TEST_FACTOR, 1).into_scalar::<f32>())
    };
    // Every unmeasured target 100 m off: the loss does not see it; a measured one: it does.
    let mut wrong = values.clone();
    let unmeasured = (0..wrong.targets.len()).filter(|&i| wrong.weights[i] == 0.0);
    let indices: Vec<usize> = unmeasured.collect();
    assert!(!indices.is_empty());
    for &i in &indices {
        wrong.targets[i] += 100.0;
    }
    assert_eq!(loss(&wrong), loss(&values));
    let measured = (0..wrong.targets.len())
        .find(|&i| wrong.weights[i] > 0.0)
        .unwrap();
    wrong.targets[measured] += 100.0;
    assert!(loss(&wrong) > loss(&values) + 1.0);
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
fn a_changed_vehicle_is_flown_and_trained_on_what_came_after_it() {
    let buffer = synthetic_buffer(600);
    let (model, train) = small(ModelKind::Physics);
    let scaling = Scaling::from_normaliser(buffer.normaliser());
    let mut after = Trainer::new(model.clone(), train.clone(), scaling.clone());
    let WorldModel::Physics(physics) = after.model() else {
        unreachable!("a physics trainer");
    };
    let mut nominal = physics.nominal().clone();
    nominal.thrust_n *= 0.8;
    let since_s = buffer.iter().nth(500).unwrap().time_s;
    after.adopt(&crate::model::online::NewVehicle {
        since_s,
        nominal: nominal.clone(),
    });
    let WorldModel::Physics(physics) = after.model() else {
        unreachable!("a physics trainer");
    };
    assert_eq!(physics.nominal(), &nominal);
    assert_eq!(after.model_config.nominal.as_ref(), Some(&nominal));
    assert_eq!(after.adopted.len(), 1);
    assert_eq!(after.adopted[0].thrust_n, Some(nominal.thrust_n));
    // The same vehicle from the start, trained on all the data: other batches.
    let mut all_along = Trainer::new(
        ModelConfig {
            nominal: Some(nominal),
            ..model
        },
        train,
        scaling,
    );
    assert_ne!(
        all_along.step(&buffer).unwrap(),
        after.step(&buffer).unwrap()
    );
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
