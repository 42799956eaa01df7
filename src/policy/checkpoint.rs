//! Policy checkpoints, as the world models' are: `models/policy-u<updates>/` holding the
//! actor, the critic, the slow critic, both optimizers' state and `policy.json` (the
//! config, the action scale, the returns' scale, progress), written all or nothing.

use std::fs;
use std::path::{Path, PathBuf};

use burn::module::Module;
use burn::store::ModuleRecord;
use burn::tensor::Bytes;

use super::PolicyConfig;
use super::returns::ReturnScale;
use super::task::{ActionScale, Bounds};
use super::train::PolicyTrainer;
use crate::model::checkpoint::{CheckpointError, MODELS_DIR, read_err, write_dir};

const META: &str = "policy.json";
const FILES: [&str; 5] = [
    "actor.bpk",
    "critic.bpk",
    "slow-critic.bpk",
    "actor-optimizer.bpk",
    "critic-optimizer.bpk",
];
const FORMAT: u32 = 1;
/// Policy checkpoints kept (the newest ones).
const KEEP: usize = 3;
const PREFIX: &str = "policy-u";

/// `policy.json`.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Meta {
    pub format: u32,
    pub config: PolicyConfig,
    pub scale: ActionScale,
    /// The envelope it trained for (checkpoints before it was kept: the default one's).
    #[serde(default)]
    pub bounds: Bounds,
    pub return_scale: ReturnScale,
    pub updates: u64,
}

/// Saves `trainer` under `data_dir/models/`; returns the directory.
///
/// # Errors
/// An I/O failure, naming the path; the previous checkpoints are kept.
pub fn save(data_dir: &Path, trainer: &PolicyTrainer) -> Result<PathBuf, CheckpointError> {
    let root = data_dir.join(MODELS_DIR);
    let record_err = |e: burn::store::RecordError| CheckpointError::Write {
        path: root.clone(),
        source: std::io::Error::other(e.to_string()),
    };
    let blobs = [
        trainer.actor.clone().into_record().into_bytes(),
        trainer.critic.clone().into_record().into_bytes(),
        trainer.slow_critic.clone().into_record().into_bytes(),
        trainer.actor_optimizer.into_bytes(),
        trainer.critic_optimizer.into_bytes(),
    ];
    let mut bytes = Vec::with_capacity(blobs.len());
    for blob in blobs {
        bytes.push(blob.map_err(record_err)?);
    }
    let meta = Meta {
        format: FORMAT,
        config: trainer.config.clone(),
        scale: trainer.scale,
        bounds: trainer.bounds,
        return_scale: trainer.return_scale,
        updates: trainer.updates,
    };
    let json = serde_json::to_vec_pretty(&meta).expect("policy metadata serialises");
    let mut files: Vec<(&str, &[u8])> = FILES
        .iter()
        .copied()
        .zip(bytes.iter().map(|b| &b[..]))
        .collect();
    files.push((META, &json));
    let target = write_dir(&root, &format!("{PREFIX}{:07}", trainer.updates), &files)?;
    let all = list(&root);
    for old in all.iter().take(all.len().saturating_sub(KEEP)) {
        if let Err(error) = fs::remove_dir_all(old) {
            tracing::warn!(%error, path = %old.display(), "could not remove an old policy checkpoint");
        }
    }
    Ok(target)
}

/// Complete policy checkpoints under `root`, fewest updates first.
fn list(root: &Path) -> Vec<PathBuf> {
    let Ok(entries) = fs::read_dir(root) else {
        return Vec::new();
    };
    let mut found: Vec<(u64, PathBuf)> = entries
        .filter_map(Result::ok)
        .filter_map(|e| {
            let name = e.file_name().into_string().ok()?;
            let updates = name.strip_prefix(PREFIX)?.parse().ok()?;
            e.path().join(META).exists().then(|| (updates, e.path()))
        })
        .collect();
    found.sort();
    found.into_iter().map(|(_, path)| path).collect()
}

/// The newest policy checkpoint under `data_dir`.
///
/// # Errors
/// [`CheckpointError::Read`] when there is none.
pub fn newest(data_dir: &Path) -> Result<PathBuf, CheckpointError> {
    let root = data_dir.join(MODELS_DIR);
    list(&root).pop().ok_or_else(|| {
        read_err(
            &root,
            "no policy checkpoint there; `falcon-companion run` trains one",
        )
    })
}

/// The trainer saved in `dir`, ready to carry on (or to fly its actor).
///
/// # Errors
/// [`CheckpointError::Read`] naming what is missing, malformed or does not fit.
pub fn load(dir: &Path) -> Result<PolicyTrainer, CheckpointError> {
    let text = fs::read(dir.join(META)).map_err(|e| read_err(dir, e))?;
    let meta: Meta = serde_json::from_slice(&text).map_err(|e| read_err(dir, e))?;
    if meta.format != FORMAT {
        return Err(read_err(
            dir,
            format!("policy format {} (this build reads {FORMAT})", meta.format),
        ));
    }
    let read = |file: &str| -> Result<Bytes, CheckpointError> {
        fs::read(dir.join(file))
            .map(Bytes::from_bytes_vec)
            .map_err(|e| read_err(dir, format!("{file}: {e}")))
    };
    let record = |file: &str| -> Result<ModuleRecord, CheckpointError> {
        ModuleRecord::from_bytes(read(file)?).map_err(|e| read_err(dir, format!("{file}: {e}")))
    };
    let mut trainer = PolicyTrainer::new(meta.config.clone(), meta.scale, meta.bounds);
    let fit = |e: burn::store::RecordError| read_err(dir, e);
    trainer.actor = trainer
        .actor
        .clone()
        .try_load_record(record(FILES[0])?)
        .map_err(fit)?;
    trainer.critic = trainer
        .critic
        .clone()
        .try_load_record(record(FILES[1])?)
        .map_err(fit)?;
    trainer.slow_critic = trainer
        .slow_critic
        .clone()
        .try_load_record(record(FILES[2])?)
        .map_err(fit)?;
    trainer.actor_optimizer = std::mem::replace(&mut trainer.actor_optimizer, empty())
        .from_bytes(read(FILES[3])?)
        .map_err(fit)?;
    trainer.critic_optimizer = std::mem::replace(&mut trainer.critic_optimizer, empty())
        .from_bytes(read(FILES[4])?)
        .map_err(fit)?;
    trainer.return_scale = meta.return_scale;
    trainer.updates = meta.updates;
    let finite = trainer
        .snapshot()
        .act(&[0.0; super::task::OBSERVATION])
        .raw
        .iter()
        .all(|v| v.is_finite());
    if !finite {
        return Err(read_err(dir, "the actor's weights are not finite numbers"));
    }
    Ok(trainer)
}

fn empty() -> burn::optim::ModuleOptimizer {
    burn::optim::AdamConfig::new().init()
}
