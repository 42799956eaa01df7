//! Training: multi-step rollout loss on normalised states with per-group weights, Adam with
//! gradient-norm clipping, a horizon curriculum, seeded sampling. A step that produces a
//! non-finite loss is refused before it touches the weights.

use burn::module::{Module, ModuleVisitor, Param};
use burn::optim::{AdamConfig, ModuleOptimizer, grad_clipping::GradientClippingConfig};
use burn::tensor::{Device, Tensor};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

use super::physics::Fused;
use super::rnn::Fused as RnnFused;
use super::{ModelConfig, STATE, Scaling, Window, WorldModel};
use crate::replay::ReplayBuffer;

/// Weights of the loss per state group.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct GroupWeights {
    pub position: f64,
    pub velocity: f64,
    pub attitude: f64,
    pub rates: f64,
}

impl Default for GroupWeights {
    /// The paper's code: position 0.1, velocity 0.1, attitude 1, rates 5.
    fn default() -> Self {
        Self {
            position: 0.1,
            velocity: 0.1,
            attitude: 1.0,
            rates: 5.0,
        }
    }
}

impl GroupWeights {
    fn per_dimension(&self) -> [f64; STATE] {
        let g = [self.position, self.velocity, self.attitude, self.rates];
        std::array::from_fn(|i| g[i / 3])
    }
}

/// How to train.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TrainConfig {
    /// Gradient updates in all (the paper reports after 5000).
    pub updates: u64,
    pub batch: usize,
    /// Rollout steps per window once the curriculum is done.
    pub horizon: usize,
    /// Rollout steps at the first update; the horizon grows linearly to `horizon`.
    pub horizon_start: usize,
    /// Share of `updates` over which the horizon grows.
    pub curriculum: f64,
    pub learning_rate: f64,
    /// The learning rate decays along a half cosine to this share of `learning_rate` by
    /// the last update (1 keeps it constant).
    pub learning_rate_final: f64,
    /// Gradient L2-norm clip.
    pub clip_norm: f32,
    pub weights: GroupWeights,
    /// Seed of the window sampling.
    pub seed: u64,
}

impl Default for TrainConfig {
    fn default() -> Self {
        Self {
            updates: 5000,
            batch: 32,
            horizon: 64,
            horizon_start: 8,
            curriculum: 0.4,
            learning_rate: 1e-3,
            learning_rate_final: 0.1,
            clip_norm: 10.0,
            weights: GroupWeights::default(),
            seed: 0,
        }
    }
}

impl TrainConfig {
    /// # Errors
    /// A message naming the field that is out of range.
    pub fn validate(&self) -> Result<(), String> {
        let w = self.weights;
        let checks = [
            (self.batch >= 1, "batch must be at least 1"),
            (
                self.horizon >= 1 && self.horizon <= 1024,
                "horizon must be 1..=1024 steps",
            ),
            (
                self.horizon_start >= 1 && self.horizon_start <= self.horizon,
                "horizon_start must be 1..=horizon",
            ),
            (
                (0.0..=1.0).contains(&self.curriculum),
                "curriculum must be a share in 0..=1",
            ),
            (
                self.learning_rate.is_finite() && self.learning_rate > 0.0,
                "learning_rate must be above zero",
            ),
            (
                self.learning_rate_final.is_finite()
                    && self.learning_rate_final > 0.0
                    && self.learning_rate_final <= 1.0,
                "learning_rate_final must be a share in (0, 1]",
            ),
            (
                self.clip_norm.is_finite() && self.clip_norm > 0.0,
                "clip_norm must be above zero",
            ),
            (
                [w.position, w.velocity, w.attitude, w.rates]
                    .iter()
                    .all(|v| v.is_finite() && *v >= 0.0),
                "weights must be finite and >= 0",
            ),
        ];
        match checks.iter().find(|(ok, _)| !ok) {
            Some((_, message)) => Err((*message).to_owned()),
            None => Ok(()),
        }
    }

    /// The learning rate at update `update`.
    pub fn learning_rate_at(&self, update: u64) -> f64 {
        let share = (update as f64 / self.updates.max(1) as f64).min(1.0);
        let cosine = 0.5 * (1.0 + (std::f64::consts::PI * share).cos());
        self.learning_rate * (self.learning_rate_final + (1.0 - self.learning_rate_final) * cosine)
    }

    /// Rollout steps at update `update` (counting from 0).
    pub fn horizon_at(&self, update: u64) -> usize {
        let ramp = (self.curriculum * self.updates as f64).max(1.0);
        let share = (update as f64 / ramp).min(1.0);
        let steps = self.horizon_start as f64 + share * (self.horizon - self.horizon_start) as f64;
        steps.round() as usize
    }
}

#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum TrainError {
    #[error(
        "the replay holds no contiguous stretch of {steps} steps ({seconds:.1} s) to train on; \
         collect longer (`falcon-companion collect --duration 100`) or lower the horizon"
    )]
    NotEnoughData { steps: usize, seconds: f64 },
    #[error(
        "update {update} gave a non-finite loss ({loss}); the step was refused and the weights \
         kept; lower the learning rate or the horizon"
    )]
    NonFinite { update: u64, loss: f64 },
}

/// A model being trained, its optimizer and its sampler.
pub struct Trainer {
    model: WorldModel,
    optimizer: ModuleOptimizer,
    pub model_config: ModelConfig,
    pub config: TrainConfig,
    pub scaling: Scaling,
    /// The recording it trains on, where that is not its data directory's replay (`train
    /// --from FILE`): saved with its checkpoints, so `eval` can judge it on the same data.
    pub trained_from: Option<std::path::PathBuf>,
    /// The service's generation it is (`serve`), saved with its checkpoints.
    pub generation: Option<u32>,
    /// The vehicles adopted after a change (see [`Trainer::adopt`]), oldest first.
    pub adopted: Vec<Adoption>,
    /// While the batches come from after the last change only.
    recent_first: Option<RecentFirst>,
    rng: ChaCha8Rng,
    updates: u64,
    last_loss: Option<f64>,
    device: Device,
}

pub(super) fn optimizer(config: &TrainConfig) -> ModuleOptimizer {
    AdamConfig::new()
        .with_grad_clipping(Some(GradientClippingConfig::Norm(config.clip_norm)))
        .init()
}

impl Trainer {
    /// A fresh model on the CPU.
    pub fn new(model_config: ModelConfig, config: TrainConfig, scaling: Scaling) -> Self {
        let device = crate::model::training_device();
        let model = WorldModel::new(&model_config, &scaling, &device);
        Self::from_parts(
            model,
            optimizer(&config),
            model_config,
            config,
            scaling,
            0,
            device,
        )
    }

    /// Resumes `model` and `optimizer` after `updates` updates.
    pub fn from_parts(
        model: WorldModel,
        optimizer: ModuleOptimizer,
        model_config: ModelConfig,
        config: TrainConfig,
        scaling: Scaling,
        updates: u64,
        device: Device,
    ) -> Self {
        let rng = ChaCha8Rng::seed_from_u64(config.seed);
        Self {
            model,
            optimizer,
            model_config,
            config,
            scaling,
            trained_from: None,
            generation: None,
            adopted: Vec::new(),
            recent_first: None,
            rng,
            updates,
            last_loss: None,
            device,
        }
    }

    pub fn model(&self) -> &WorldModel {
        &self.model
    }

    pub fn optimizer(&self) -> &ModuleOptimizer {
        &self.optimizer
    }

    pub fn device(&self) -> &Device {
        &self.device
    }

    pub fn updates(&self) -> u64 {
        self.updates
    }

    pub fn last_loss(&self) -> Option<f64> {
        self.last_loss
    }

    pub fn done(&self) -> bool {
        self.updates >= self.config.updates
    }

    /// The loss of `model` on `window`: mean over batch and steps of the weighted squared
    /// error of the normalised states, summed over an ensemble's members (each member's
    /// gradient is what it would be trained alone).
    pub fn loss(&self, model: &WorldModel, window: &Window) -> Tensor<1> {
        weighted_loss(
            model.rollout(window),
            window,
            &self.factor(),
            model.members(),
        )
    }

    /// What each normalised error is multiplied by: its group's weight's root over the
    /// component's spread.
    fn factor(&self) -> [f32; STATE] {
        let weights = self.config.weights.per_dimension();
        std::array::from_fn(|i| (weights[i].sqrt() / f64::from(self.scaling.std[i])) as f32)
    }

    /// One update on a batch drawn from `buffer`; returns the loss before the update (per
    /// member). Each member of an ensemble draws a batch of its own: over the updates,
    /// each sees its own resampling of the replay (the bootstrap, drawn as it goes rather
    /// than fixed up front, so that transitions recorded while training reach them all).
    ///
    /// # Errors
    /// [`TrainError::NotEnoughData`] when no window fits; [`TrainError::NonFinite`] when
    /// the loss is not finite (the weights are left as they were).
    pub fn step(&mut self, buffer: &ReplayBuffer) -> Result<f64, TrainError> {
        // Each update draws from its own place in the stream, so a resumed run samples
        // what the uninterrupted one would have.
        self.rng.set_word_pos(u128::from(self.updates) << 20);
        // Training fits the residual whole; how much of it flies is judged once it ends.
        if self.model_config.residual_scale != 1.0 {
            self.set_residual_scale(1.0);
        }
        let history = self.model_config.history;
        let horizon = self.config.horizon_at(self.updates);
        let length = Window::length(history, horizon);
        let members = self.model.members();
        let batch = self.config.batch * members;
        let sequences = match self.recent_first {
            Some(recent) if self.updates < recent.until_update => {
                buffer.sample_since(length, batch, recent.since_s, &mut self.rng)
            }
            _ => buffer.sample(length, batch, &mut self.rng),
        };
        if sequences.is_empty() {
            return Err(TrainError::NotEnoughData {
                steps: length,
                seconds: length as f64 / crate::telemetry::GRID_HZ,
            });
        }
        let values = self.model().window_values(&sequences, history);
        // Both models' passes are written out by hand (`physics::Fused`, `rnn::Fused`):
        // the loss and gradient of the tensor rollout's autodiff, several times faster.
        let (loss, grads) = match &self.model {
            WorldModel::Physics(model) => {
                let gradient = Fused::new(model).loss_and_gradient(&values, &self.factor());
                (gradient.loss, model.gradients(gradient))
            }
            WorldModel::Rnn(model) => {
                let gradient = RnnFused::new(model).loss_and_gradient(&values, &self.factor());
                (gradient.loss, model.gradients(gradient))
            }
        };
        let value = loss / members as f64;
        if !value.is_finite() {
            return Err(TrainError::NonFinite {
                update: self.updates,
                loss: value,
            });
        }
        // A clone shares the parameters' storage; the step hands back the updated model.
        self.model = self.optimizer.step(
            self.config.learning_rate_at(self.updates),
            self.model.clone(),
            grads,
        );
        self.updates += 1;
        self.last_loss = Some(value);
        Ok(value)
    }
}

impl Trainer {
    /// Sets the ensemble's [`ModelConfig::spread_scale`], in the config a checkpoint saves
    /// and in the model.
    pub(super) fn set_spread_scale(&mut self, scale: f64) {
        self.model_config.spread_scale = scale;
        if let WorldModel::Physics(model) = &mut self.model {
            model.set_spread_scale(scale);
        }
    }

    /// Sets the physics model's [`ModelConfig::residual_scale`], in the config a checkpoint
    /// saves and in the model.
    pub(super) fn set_residual_scale(&mut self, scale: f64) {
        self.model_config.residual_scale = scale;
        if let WorldModel::Physics(model) = &mut self.model {
            model.set_residual_scale(scale);
        }
    }
}

#[cfg(test)]
impl Trainer {
    /// Rewrites the weights (a test's stand-in for an update that diverged).
    pub(crate) fn poison_for_test(&mut self, mapper: &mut impl burn::module::ModuleMapper) {
        self.model = self.model.clone().map(mapper);
    }
}

/// [`Trainer::loss`] of `rollout` against `window`'s targets: the mean over batch and
/// steps of `sum_i w_i ((x_i - target_i) factor_i)^2` (`w` the window's weights), times
/// the ensemble's `members`.
pub fn weighted_loss(
    rollout: Tensor<3>,
    window: &Window,
    factor: &[f32; STATE],
    members: usize,
) -> Tensor<1> {
    let factor: Tensor<3> = Scaling::row(factor, &window.start.device()).unsqueeze();
    (((rollout - window.targets.clone()) * factor).square() * window.weights.clone())
        .sum_dim(2)
        .mean()
        * members as f32
}

/// True when every weight of `model` is a finite number.
pub fn weights_finite(model: &WorldModel) -> bool {
    struct Finite(bool);
    impl ModuleVisitor for Finite {
        fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<D>>) {
            if self.0 {
                self.0 = param
                    .val()
                    .into_data()
                    .try_to_vec::<f32>()
                    .is_ok_and(|v| v.iter().all(|x| x.is_finite()));
            }
        }
    }
    let mut visitor = Finite(true);
    model.visit(&mut visitor);
    visitor.0
}

mod adopt;

use adopt::RecentFirst;
pub use adopt::{Adoption, RECENT_FIRST_UPDATES};

#[cfg(test)]
pub(crate) mod tests;
