use super::*;
use crate::model::Window;
use crate::model::synthetic::synthetic_buffer;
use crate::model::train::TrainConfig;
use burn::module::{ModuleMapper, Param};
use burn::tensor::Tensor;
use rand::SeedableRng;

fn temp(name: &str) -> crate::scratch::Scratch {
    crate::scratch::Scratch::new(&format!("falcon-ckpt-{name}-"))
}

fn trained(kind: ModelKind) -> (Trainer, crate::replay::ReplayBuffer) {
    let buffer = synthetic_buffer(300);
    let (model, train) = crate::model::train::tests::small(kind);
    let train = TrainConfig {
        updates: 3,
        batch: 4,
        horizon: 6,
        horizon_start: 6,
        ..train
    };
    let mut trainer = Trainer::new(model, train, Scaling::from_normaliser(buffer.normaliser()));
    while !trainer.done() {
        trainer.step(&buffer).unwrap();
    }
    (trainer, buffer)
}

fn predictions(
    model: &WorldModel,
    buffer: &crate::replay::ReplayBuffer,
    device: &Device,
) -> Vec<f32> {
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(9);
    let sequences = buffer.sample_uniform(Window::length(4, 20), 4, &mut rng);
    model
        .predict(&Window::from_sequences(&sequences, 4, device))
        .mean
        .into_data()
        .try_to_vec::<f32>()
        .unwrap()
}

#[test]
fn a_saved_and_loaded_model_predicts_exactly_the_same() {
    for kind in ModelKind::ALL {
        let scratch = temp(kind.name());
        let dir = scratch.path();
        let (trainer, buffer) = trained(kind);
        let saved = save(dir, &trainer).unwrap();
        assert_eq!(newest(dir, Some(kind)).unwrap(), saved);
        let device = crate::model::device();
        let (loaded, meta) = load(&saved, &device).unwrap();
        assert_eq!(meta.updates, 3);
        let (original, _) = load(&saved, &device).unwrap();
        let before = predictions(trainer.model(), &buffer, trainer.device());
        assert_eq!(before, predictions(&loaded, &buffer, &device), "{kind}");
        assert_eq!(before, predictions(&original, &buffer, &device));
        // And training carries on from it.
        let mut resumed = resume(&saved, Some(5)).unwrap();
        assert_eq!(resumed.updates(), 3);
        resumed.step(&buffer).unwrap();
        assert_eq!(resumed.updates(), 4);
    }
}

/// Turns every weight into NaN, as a diverged update would.
struct Poison;
impl ModuleMapper for Poison {
    fn map_float<const D: usize>(&mut self, param: Param<Tensor<D>>) -> Param<Tensor<D>> {
        param.map(|t| t * f32::NAN)
    }
}

#[test]
fn a_model_that_predicts_nan_is_caught_and_the_checkpoint_is_not_overwritten() {
    let scratch = temp("nan");
    let dir = scratch.path();
    let (mut trainer, buffer) = trained(ModelKind::Physics);
    let saved = save(dir, &trainer).unwrap();
    let weights_before = fs::read(saved.join(WEIGHTS)).unwrap();

    trainer.poison_for_test(&mut Poison);
    let error = trainer.step(&buffer).unwrap_err();
    assert!(
        matches!(
            error,
            crate::model::train::TrainError::NonFinite { update: 3, .. }
        ),
        "{error}"
    );
    assert_eq!(trainer.updates(), 3, "the refused step did not count");
    let refused = save(dir, &trainer).unwrap_err();
    assert!(
        matches!(refused, CheckpointError::NonFinite { .. }),
        "{refused}"
    );
    assert!(refused.to_string().contains("previous ones are kept"));
    assert_eq!(fs::read(saved.join(WEIGHTS)).unwrap(), weights_before);
    assert_eq!(newest(dir, None).unwrap(), saved);
    assert!(
        fs::read_dir(dir.join(MODELS_DIR)).unwrap().count() == 1,
        "no partial directory left behind"
    );
}

#[test]
fn a_damaged_checkpoint_is_named_not_loaded() {
    let scratch = temp("damaged");
    let dir = scratch.path();
    let (trainer, _) = trained(ModelKind::Rnn);
    let saved = save(dir, &trainer).unwrap();
    fs::write(saved.join(WEIGHTS), b"not a burnpack").unwrap();
    let error = load(&saved, &crate::model::device()).unwrap_err();
    assert!(
        error.to_string().contains(&saved.display().to_string()),
        "{error}"
    );
    fs::write(saved.join(META), b"{").unwrap();
    let error = load(&saved, &crate::model::device()).unwrap_err();
    assert!(error.to_string().contains("train again"), "{error}");
}

#[test]
fn pruning_keeps_exactly_the_newest_three_of_five() {
    let scratch = temp("prune");
    let dir = scratch.path();
    let buffer = synthetic_buffer(300);
    let (model, train) = crate::model::train::tests::small(ModelKind::Physics);
    let train = TrainConfig {
        updates: 5,
        batch: 4,
        horizon: 6,
        horizon_start: 6,
        ..train
    };
    let mut trainer = Trainer::new(model, train, Scaling::from_normaliser(buffer.normaliser()));
    for _ in 0..5 {
        trainer.step(&buffer).unwrap();
        save(dir, &trainer).unwrap();
    }
    let left: Vec<u64> = list(&dir.join(MODELS_DIR), Some(ModelKind::Physics))
        .into_iter()
        .map(|(updates, _, _)| updates)
        .collect();
    assert_eq!(left, vec![3, 4, 5]);
    let entries = fs::read_dir(dir.join(MODELS_DIR)).unwrap().count();
    assert_eq!(entries, 3, "nothing else is left behind");
}

/// A crash between writing a checkpoint's files and renaming its directory into place
/// leaves a `.partial` directory, here with a newer update count and its weights cut
/// short: it is never taken for the newest, and the checkpoint before it still loads.
#[test]
fn a_save_cut_short_before_its_rename_leaves_the_previous_checkpoint_in_force() {
    let scratch = temp("crash");
    let dir = scratch.path();
    let (trainer, _) = trained(ModelKind::Physics);
    let good = save(dir, &trainer).unwrap();
    let partial = dir.join(MODELS_DIR).join(".physics-u0000099.partial");
    fs::create_dir(&partial).unwrap();
    for file in [META, WEIGHTS, OPTIMIZER] {
        fs::copy(good.join(file), partial.join(file)).unwrap();
    }
    let weights = fs::read(partial.join(WEIGHTS)).unwrap();
    fs::write(partial.join(WEIGHTS), &weights[..weights.len() / 2]).unwrap();
    assert_eq!(newest(dir, Some(ModelKind::Physics)).unwrap(), good);
    assert_eq!(newest(dir, None).unwrap(), good);
    load(&good, &crate::model::device()).unwrap();
    // Resuming from the checkpoint in force works too.
    assert_eq!(resume(&good, None).unwrap().updates(), trainer.updates());
}
