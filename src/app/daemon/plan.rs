//! What a `run` will do: its settings once flags and the config are merged, and the
//! checks that refuse a run before it flies.

use std::path::PathBuf;

use super::RunArgs;
use crate::app::Failure;
use crate::config::Config;
use crate::link::Address;
use crate::model::{ModelConfig, ModelKind, Window};
use crate::telemetry::GRID_HZ;

/// `run`'s settings once flags and the config are merged (flags win).
#[derive(Debug, Clone)]
pub(in crate::app) struct Plan {
    pub(in crate::app) fill: f64,
    pub(in crate::app) updates: u64,
    pub(in crate::app) models: Vec<ModelKind>,
    pub(in crate::app) checkpoint_every: u64,
    /// Members of the physics model's ensemble.
    pub(in crate::app) ensemble: usize,
    pub(in crate::app) seed: u64,
    pub(in crate::app) speed: Option<f64>,
    pub(in crate::app) ood: Option<PathBuf>,
    pub(in crate::app) json: bool,
    pub(in crate::app) vehicle: crate::config::VehicleSection,
    /// The policy's hyperparameters and schedule (`updates` 0: no policy).
    pub(in crate::app) policy: crate::policy::PolicyConfig,
    /// The envelope's command limits, which the policy's outputs span.
    pub(in crate::app) action_scale: crate::policy::task::ActionScale,
    /// The envelope's limits on the state, which the policy's imagination charges for.
    pub(in crate::app) bounds: crate::policy::task::Bounds,
    /// When this run began: checkpoints older than this are an earlier run's.
    pub(in crate::app) began: std::time::SystemTime,
    /// The trainers' pace, with the built-in SITL in lockstep (`None`: unpaced).
    pub(in crate::app) pace: Option<PaceRates>,
}

impl Plan {
    /// `built_in`: the vehicle is the built-in SITL.
    pub(in crate::app) fn new(args: &RunArgs, config: &Config, built_in: bool) -> Self {
        Self {
            fill: args.fill.unwrap_or(config.run.fill_s),
            updates: args.updates.unwrap_or(config.run.updates),
            models: if args.models.is_empty() {
                config.run.models.clone()
            } else {
                args.models.clone()
            },
            checkpoint_every: args.checkpoint_every.unwrap_or(config.run.checkpoint_every),
            ensemble: config.run.ensemble,
            seed: args.seed,
            speed: args.speed,
            ood: args.ood.clone(),
            json: args.json,
            vehicle: config.vehicle.clone(),
            policy: config.policy.clone(),
            action_scale: crate::policy::task::ActionScale::spanning(&config.limits().envelope),
            bounds: crate::policy::task::Bounds::of(&config.limits()),
            began: std::time::SystemTime::now(),
            pace: (built_in && args.speed.is_none()).then(|| PaceRates::of(&config.run)),
        }
    }
}

/// Refuses settings no run can use, before anything connects.
pub(in crate::app) fn check_args(address: &Address, args: &Plan) -> Result<(), Failure> {
    let usage = |m: &str| Err(Failure::usage(anyhow::anyhow!("{m}")));
    if !(args.fill.is_finite() && args.fill > 0.0) {
        return usage("--fill must be above zero seconds");
    }
    // The report judges each model on the flight it trained on, 128 steps at a time: a
    // fill shorter than one such window could only fail after all of the training.
    let history = args
        .models
        .iter()
        .map(|&kind| ModelConfig::new(kind).history);
    let window = Window::length(history.max().unwrap_or(0), crate::eval::ID_STEPS);
    let window_s = window as f64 / GRID_HZ;
    if args.fill < window_s {
        return usage(&format!(
            "--fill (run.fill_s) of {} s records less than one {}-step evaluation rollout \
             needs ({window_s:.2} s of flight): fill for {} s or more",
            args.fill,
            crate::eval::ID_STEPS,
            window_s.ceil()
        ));
    }
    if args.updates == 0 {
        return usage("--updates must be at least 1");
    }
    if args.models.is_empty() {
        return usage("--models needs at least one of physics, rnn");
    }
    crate::app::vehicle::check_speed(address, args.speed)?;
    Ok(())
}

/// Each trainer's updates per second of vehicle time in a paced run.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(in crate::app) struct PaceRates {
    pub physics: f64,
    pub rnn: f64,
    pub policy: f64,
}

impl PaceRates {
    pub fn of(run: &crate::config::RunSection) -> Self {
        Self {
            physics: run.physics_updates_per_s,
            rnn: run.rnn_updates_per_s,
            policy: run.policy_updates_per_s,
        }
    }

    pub(super) fn model(&self, kind: ModelKind) -> f64 {
        match kind {
            ModelKind::Physics => self.physics,
            ModelKind::Rnn => self.rnn,
        }
    }
}

impl Default for PaceRates {
    fn default() -> Self {
        Self::of(&crate::config::RunSection::default())
    }
}
