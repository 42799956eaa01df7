//! Checkpoints on disk: one directory per save, `<kind>-u<updates>/` under the data
//! directory's `models/`, holding the weights (`model.bpk`), the optimizer state
//! (`optimizer.bpk`) and `checkpoint.json` (model config, training config, normalisation,
//! progress).
//!
//! A save is written into a hidden `.partial` directory, synced, then renamed into place,
//! so a crash mid-save leaves the previous checkpoints whole and never a half-written one
//! that looks complete. Weights that are not finite are refused before anything is written.

use std::fs;
use std::io::Write;
use std::path::{Path, PathBuf};

use burn::module::Module;
use burn::store::ModuleRecord;
use burn::tensor::{Bytes, Device};

use super::train::{TrainConfig, Trainer, weights_finite};
use super::{ModelConfig, ModelKind, Scaling, WorldModel};

/// The folder under the data directory.
pub const MODELS_DIR: &str = "models";
const META: &str = "checkpoint.json";
const WEIGHTS: &str = "model.bpk";
const OPTIMIZER: &str = "optimizer.bpk";
/// Checkpoints kept per model kind (the newest ones).
const KEEP: usize = 3;
/// 3: the physics model is an ensemble (its layers have a member dimension). 2: the physics
/// model is a nominal model plus a bounded residual (a format-1 network
/// predicted the whole wrench, so its weights mean something else).
const FORMAT: u32 = 3;

/// `checkpoint.json`.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Meta {
    pub format: u32,
    pub model: ModelConfig,
    pub train: TrainConfig,
    pub scaling: Scaling,
    pub updates: u64,
    pub loss: Option<f64>,
}

#[derive(Debug, thiserror::Error)]
pub enum CheckpointError {
    #[error("cannot write checkpoint {path}: {source}")]
    Write {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("cannot read checkpoint {path}: {why}; train again or pick another with --checkpoint")]
    Read { path: PathBuf, why: String },
    #[error(
        "the {kind} model's weights are not finite numbers after {updates} updates; the \
         checkpoint was not written and the previous ones are kept"
    )]
    NonFinite { kind: ModelKind, updates: u64 },
    #[error(
        "no checkpoint{which} under {0}; train one first (`falcon-companion train`)",
        which = .1.map(|k| format!(" of the {k} model")).unwrap_or_default()
    )]
    None(PathBuf, Option<ModelKind>),
}

fn write_err(path: &Path) -> impl FnOnce(std::io::Error) -> CheckpointError + '_ {
    move |source| CheckpointError::Write {
        path: path.to_owned(),
        source,
    }
}

fn write_synced(path: &Path, bytes: &[u8]) -> Result<(), CheckpointError> {
    let mut file = fs::File::create(path).map_err(write_err(path))?;
    file.write_all(bytes).map_err(write_err(path))?;
    file.sync_all().map_err(write_err(path))
}

/// Saves `trainer`'s model and optimizer under `data_dir/models/`; returns the directory.
///
/// # Errors
/// [`CheckpointError::NonFinite`] (nothing written) or an I/O failure.
pub fn save(data_dir: &Path, trainer: &Trainer) -> Result<PathBuf, CheckpointError> {
    let kind = trainer.model_config.kind;
    if !weights_finite(trainer.model()) {
        return Err(CheckpointError::NonFinite {
            kind,
            updates: trainer.updates(),
        });
    }
    let root = data_dir.join(MODELS_DIR);
    let record_err = |e: burn::store::RecordError| CheckpointError::Write {
        path: root.clone(),
        source: std::io::Error::other(e.to_string()),
    };
    let weights = trainer
        .model()
        .clone()
        .into_record()
        .into_bytes()
        .map_err(record_err)?;
    let optimizer = trainer.optimizer().into_bytes().map_err(record_err)?;
    let meta = Meta {
        format: FORMAT,
        model: trainer.model_config.clone(),
        train: trainer.config.clone(),
        scaling: trainer.scaling.clone(),
        updates: trainer.updates(),
        loss: trainer.last_loss(),
    };
    let json = serde_json::to_vec_pretty(&meta).expect("checkpoint metadata serialises");
    let name = format!("{kind}-u{:07}", trainer.updates());
    let target = write_dir(
        &root,
        &name,
        &[
            (WEIGHTS, &weights[..]),
            (OPTIMIZER, &optimizer[..]),
            (META, &json[..]),
        ],
    )?;
    prune(&root, kind);
    Ok(target)
}

/// Writes `files` into `root/name/` all or nothing: into a hidden `.partial` directory,
/// each file synced, then renamed into place (replacing an older one of the name).
///
/// # Errors
/// The I/O failure, naming the path.
pub(crate) fn write_dir(
    root: &Path,
    name: &str,
    files: &[(&str, &[u8])],
) -> Result<PathBuf, CheckpointError> {
    fs::create_dir_all(root).map_err(write_err(root))?;
    let partial = root.join(format!(".{name}.partial"));
    let target = root.join(name);
    if partial.exists() {
        fs::remove_dir_all(&partial).map_err(write_err(&partial))?;
    }
    fs::create_dir(&partial).map_err(write_err(&partial))?;
    for (file, bytes) in files {
        write_synced(&partial.join(file), bytes)?;
    }
    if target.exists() {
        fs::remove_dir_all(&target).map_err(write_err(&target))?;
    }
    fs::rename(&partial, &target).map_err(write_err(&target))?;
    if let Ok(dir) = fs::File::open(root) {
        // Makes the rename itself durable; a filesystem that cannot sync a directory
        // still has the data synced.
        let _ = dir.sync_all();
    }
    Ok(target)
}

/// Complete checkpoints of `kind` under `root`, oldest first: updates, when saved, where.
fn list(root: &Path, kind: Option<ModelKind>) -> Vec<(u64, std::time::SystemTime, PathBuf)> {
    let Ok(entries) = fs::read_dir(root) else {
        return Vec::new();
    };
    let mut found: Vec<(u64, std::time::SystemTime, PathBuf)> = entries
        .filter_map(Result::ok)
        .filter_map(|e| {
            let name = e.file_name().into_string().ok()?;
            let (k, updates) = name.split_once("-u")?;
            let k = ModelKind::ALL.into_iter().find(|m| m.name() == k)?;
            if kind.is_some_and(|want| want != k) {
                return None;
            }
            let updates: u64 = updates.parse().ok()?;
            let modified = fs::metadata(e.path().join(META)).ok()?.modified().ok()?;
            Some((updates, modified, e.path()))
        })
        .collect();
    found.sort_by_key(|(updates, modified, _)| (*modified, *updates));
    found
}

fn prune(root: &Path, kind: ModelKind) {
    let all = list(root, Some(kind));
    for (_, _, old) in all.iter().take(all.len().saturating_sub(KEEP)) {
        if let Err(error) = fs::remove_dir_all(old) {
            tracing::warn!(%error, path = %old.display(), "could not remove an old checkpoint");
        }
    }
}

/// The newest checkpoint (of `kind`, or of any kind) under `data_dir`.
///
/// # Errors
/// [`CheckpointError::None`] when there is none.
pub fn newest(data_dir: &Path, kind: Option<ModelKind>) -> Result<PathBuf, CheckpointError> {
    let root = data_dir.join(MODELS_DIR);
    list(&root, kind)
        .pop()
        .map(|(_, _, path)| path)
        .ok_or(CheckpointError::None(root, kind))
}

/// The newest checkpoint of `kind` saved at `since` or later (a run's own, when `since`
/// is when it began), if there is one.
pub fn newest_since(
    data_dir: &Path,
    kind: ModelKind,
    since: std::time::SystemTime,
) -> Option<PathBuf> {
    list(&data_dir.join(MODELS_DIR), Some(kind))
        .pop()
        .filter(|(_, saved, _)| *saved >= since)
        .map(|(_, _, path)| path)
}

pub(crate) fn read_err(path: &Path, why: impl ToString) -> CheckpointError {
    CheckpointError::Read {
        path: path.to_owned(),
        why: why.to_string(),
    }
}

/// Reads `checkpoint.json` of the checkpoint in `dir`.
///
/// # Errors
/// [`CheckpointError::Read`] naming what is missing or malformed.
pub fn read_meta(dir: &Path) -> Result<Meta, CheckpointError> {
    let text = fs::read(dir.join(META)).map_err(|e| read_err(dir, e))?;
    let meta: Meta = serde_json::from_slice(&text).map_err(|e| read_err(dir, e))?;
    if meta.format != FORMAT {
        return Err(read_err(
            dir,
            format!("format {} (this build reads {FORMAT})", meta.format),
        ));
    }
    meta.model.validate().map_err(|e| read_err(dir, e))?;
    meta.train.validate().map_err(|e| read_err(dir, e))?;
    if !meta.scaling.is_valid() {
        return Err(read_err(dir, "the normalisation statistics are malformed"));
    }
    Ok(meta)
}

/// Loads the model in `dir` onto `device`.
///
/// # Errors
/// [`CheckpointError::Read`] when a file is missing, malformed, or does not fit the model
/// its config describes.
pub fn load(dir: &Path, device: &Device) -> Result<(WorldModel, Meta), CheckpointError> {
    let meta = read_meta(dir)?;
    let bytes = fs::read(dir.join(WEIGHTS)).map_err(|e| read_err(dir, e))?;
    let record =
        ModuleRecord::from_bytes(Bytes::from_bytes_vec(bytes)).map_err(|e| read_err(dir, e))?;
    let model = WorldModel::new(&meta.model, &meta.scaling, device)
        .try_load_record(record)
        .map_err(|e| read_err(dir, e))?;
    if !weights_finite(&model) {
        return Err(read_err(dir, "its weights are not finite numbers"));
    }
    Ok((model, meta))
}

/// A trainer that carries on from the checkpoint in `dir` (to `updates` in all, when
/// given).
///
/// # Errors
/// As [`load`].
pub fn resume(dir: &Path, updates: Option<u64>) -> Result<Trainer, CheckpointError> {
    let device = crate::model::training_device();
    let (model, meta) = load(dir, &device)?;
    let bytes = fs::read(dir.join(OPTIMIZER)).map_err(|e| read_err(dir, e))?;
    let mut train = meta.train.clone();
    if let Some(updates) = updates {
        train.updates = updates;
    }
    let optimizer = super::train::optimizer(&train)
        .from_bytes(Bytes::from_bytes_vec(bytes))
        .map_err(|e| read_err(dir, e))?;
    Ok(Trainer::from_parts(
        model,
        optimizer,
        meta.model,
        train,
        meta.scaling,
        meta.updates,
        device,
    ))
}

#[cfg(test)]
mod tests {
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
}
