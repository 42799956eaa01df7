//! Checkpoints on disk: one directory per save, `<kind>-u<updates>/` under the data
//! directory's `models/`, holding the weights (`model.bpk`), the optimizer state
//! (`optimizer.bpk`) and `checkpoint.json` (model config, training config, normalisation,
//! progress).
//!
//! A save is written into a hidden `.partial` directory, synced, then renamed into place,
//! so a crash mid-save leaves the previous checkpoints whole and never a half-written one
//! that looks complete. Weights that are not finite are refused before anything is written.

use std::fs;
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
    /// [`Trainer::trained_from`].
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub trained_from: Option<PathBuf>,
    /// [`Trainer::generation`].
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub generation: Option<u32>,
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
    crate::durable::write_synced(path, bytes).map_err(write_err(path))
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
        trained_from: trainer.trained_from.clone(),
        generation: trainer.generation,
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
    crate::durable::sync_dir(root);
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
    let mut trainer = Trainer::from_parts(
        model,
        optimizer,
        meta.model,
        train,
        meta.scaling,
        meta.updates,
        device,
    );
    trainer.trained_from = meta.trained_from;
    trainer.generation = meta.generation;
    Ok(trainer)
}

#[cfg(test)]
mod tests;
