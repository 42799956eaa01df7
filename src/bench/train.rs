//! `bench train`: milliseconds per training update (rollout forward, backward, Adam) at
//! batch 32 and a 64-step rollout, f32 on this CPU, beside the same model written the
//! straightforward way.

use std::time::Instant;

use burn::optim::{AdamConfig, GradientsParams, ModuleOptimizer};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

use crate::model::synthetic::synthetic_buffer;
use crate::model::train::{TrainConfig, Trainer};
use crate::model::{ModelConfig, ModelKind, Scaling, Window};
use crate::replay::ReplayBuffer;

/// The targets [ms per update].
pub const PHYSICS_TARGET_MS: f64 = 30.0;
pub const RNN_TARGET_MS: f64 = 8.0;
/// A five-member physics ensemble's update.
pub const ENSEMBLE_TARGET_MS: f64 = 60.0;
const ENSEMBLE_MEMBERS: usize = 5;

#[derive(Debug, Clone, serde::Serialize)]
pub struct TrainBench {
    pub model: ModelKind,
    pub batch: usize,
    pub horizon: usize,
    pub ms_per_update: f64,
    pub target_ms_per_update: f64,
    /// What the baseline is.
    pub baseline: &'static str,
    pub baseline_ms_per_update: f64,
    pub speedup: f64,
    pub updates_timed: usize,
    /// The physics model as an ensemble (one batched model) beside its members trained
    /// one after another.
    pub ensemble: Option<EnsembleBench>,
}

#[derive(Debug, Clone, serde::Serialize)]
pub struct EnsembleBench {
    pub members: usize,
    pub ms_per_update: f64,
    pub target_ms_per_update: f64,
    pub baseline: &'static str,
    pub baseline_ms_per_update: f64,
    pub speedup: f64,
    /// One state's one-step query of the trained ensemble (mean, spread, disagreement) on
    /// one core \[us], against the same through burn (a one-window, one-step `predict`).
    pub query_us: f64,
    pub target_query_us: f64,
    pub query_baseline_us: f64,
}

impl std::fmt::Display for TrainBench {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        writeln!(
            f,
            "{} model, batch {}, {}-step rollout, f32, forward + backward + Adam ({} timed updates, median):",
            self.model, self.batch, self.horizon, self.updates_timed
        )?;
        ours(
            f,
            self.ms_per_update,
            "ms/update",
            self.target_ms_per_update,
        )?;
        write!(
            f,
            "  baseline           {:>8.1} ms/update  ({}), {:.1}x faster",
            self.baseline_ms_per_update, self.baseline, self.speedup
        )?;
        if let Some(e) = &self.ensemble {
            writeln!(
                f,
                "\n{}-member ensemble, the same batch per member:",
                e.members
            )?;
            ours(f, e.ms_per_update, "ms/update", e.target_ms_per_update)?;
            writeln!(
                f,
                "  baseline           {:>8.1} ms/update  ({}), {:.1}x faster",
                e.baseline_ms_per_update, e.baseline, e.speedup
            )?;
            writeln!(
                f,
                "one state, one step, every member (the control loop's query):"
            )?;
            ours(f, e.query_us, "us/state ", e.target_query_us)?;
            write!(
                f,
                "  baseline           {:>8.1} us/state   (the batched model's predict on one window)",
                e.query_baseline_us
            )?;
        }
        Ok(())
    }
}

/// Our figure's line, with its target and whether it is met.
fn ours(f: &mut std::fmt::Formatter<'_>, value: f64, unit: &str, target: f64) -> std::fmt::Result {
    writeln!(
        f,
        "  falcon-companion   {value:>8.1} {unit}  (target <= {target:.0} {}: {})",
        unit.split('/').next().unwrap_or(unit),
        if value <= target { "met" } else { "NOT met" }
    )
}

fn median(mut values: Vec<f64>) -> f64 {
    super::quantile(&mut values, 0.5)
}

/// Times `updates` calls of `step` after two warm-up calls; the median in ms.
fn time_updates(updates: usize, mut step: impl FnMut()) -> f64 {
    step();
    step();
    median(
        (0..updates)
            .map(|_| {
                let start = Instant::now();
                step();
                start.elapsed().as_secs_f64() * 1e3
            })
            .collect(),
    )
}

/// Benchmarks `kind` for `updates` timed updates.
pub fn train(kind: ModelKind, updates: usize) -> TrainBench {
    let buffer = synthetic_buffer(4000);
    let config = TrainConfig {
        horizon_start: 64,
        ..TrainConfig::default()
    };
    let model_config = ModelConfig {
        members: 1,
        ..ModelConfig::new(kind)
    };
    let scaling = Scaling::from_normaliser(buffer.normaliser());
    let mut trainer = Trainer::new(model_config.clone(), config.clone(), scaling.clone());
    let ms = time_updates(updates, || {
        trainer.step(&buffer).expect("synthetic data trains");
    });
    let ensemble = (kind == ModelKind::Physics).then(|| {
        let mut ensemble = Trainer::new(
            ModelConfig {
                members: ENSEMBLE_MEMBERS,
                ..model_config.clone()
            },
            config.clone(),
            scaling.clone(),
        );
        let ms = time_updates(updates, || {
            ensemble.step(&buffer).expect("synthetic data trains");
        });
        let baseline_ms = time_autodiff(
            &buffer,
            &config,
            &ModelConfig {
                members: ENSEMBLE_MEMBERS,
                ..model_config.clone()
            },
            &scaling,
            updates,
        );
        let (query_us, query_baseline_us) = time_query(ensemble.model(), &buffer, updates);
        EnsembleBench {
            query_us,
            target_query_us: QUERY_TARGET_US,
            query_baseline_us,
            members: ENSEMBLE_MEMBERS,
            ms_per_update: ms,
            target_ms_per_update: ENSEMBLE_TARGET_MS,
            baseline: AUTODIFF,
            baseline_ms_per_update: baseline_ms,
            speedup: baseline_ms / ms,
        }
    });
    let (baseline, baseline_ms) = match kind {
        ModelKind::Physics => (
            AUTODIFF,
            time_autodiff(&buffer, &config, &model_config, &scaling, updates),
        ),
        ModelKind::Rnn => (
            "burn's nn::Lstm cell (eight linears per step)",
            naive::time_lstm(&buffer, &config, &model_config, updates),
        ),
    };
    TrainBench {
        model: kind,
        batch: config.batch,
        horizon: config.horizon,
        ms_per_update: ms,
        target_ms_per_update: match kind {
            ModelKind::Physics => PHYSICS_TARGET_MS,
            ModelKind::Rnn => RNN_TARGET_MS,
        },
        baseline,
        baseline_ms_per_update: baseline_ms,
        speedup: baseline_ms / ms,
        updates_timed: updates,
        ensemble,
    }
}

/// The per-state query's target \[us].
const QUERY_TARGET_US: f64 = 1000.0;

/// Microseconds per one-state query of `model`: [`crate::model::query::Query`], then the
/// batched model's `predict` on a one-step window; medians of `runs` x 100 calls.
fn time_query(model: &crate::model::WorldModel, buffer: &ReplayBuffer, runs: usize) -> (f64, f64) {
    let query = model.query().expect("the physics model has a query");
    let history = ModelConfig::new(ModelKind::Physics).history;
    let mut rng = ChaCha8Rng::seed_from_u64(3);
    let sequence = buffer
        .sample_uniform(Window::length(history, 1), 1, &mut rng)
        .remove(0);
    let now = &sequence[history];
    let previous = [sequence[history - 1].action, sequence[history - 2].action];
    let per_call = |mut call: Box<dyn FnMut() + '_>| {
        time_updates(runs, || {
            for _ in 0..100 {
                call();
            }
        }) * 10.0
    };
    let ours = per_call(Box::new(|| {
        std::hint::black_box(query.step(&now.state, &now.action, &previous, now.dt_s));
    }));
    let device = crate::model::device();
    let window = Window::from_sequences(std::slice::from_ref(&sequence), history, &device);
    let batched = per_call(Box::new(|| {
        std::hint::black_box(model.predict(&window).mean.into_data());
    }));
    (ours, batched)
}

/// What the physics model's update is measured against.
const AUTODIFF: &str = "the same update through burn's autodiff: the tensor rollout, its tape";

/// One Adam update of a physics model (an ensemble: every member on its own block of the
/// batch) through burn's autodiff: [`crate::model::PhysicsModel::rollout`] and the
/// trainer's loss, what the fused pass computes by hand.
fn time_autodiff(
    buffer: &ReplayBuffer,
    config: &TrainConfig,
    model_config: &ModelConfig,
    scaling: &Scaling,
    updates: usize,
) -> f64 {
    let device = crate::model::training_device();
    let mut rng = ChaCha8Rng::seed_from_u64(1);
    let mut model = crate::model::PhysicsModel::new(model_config, scaling, &mut rng, &device);
    let trainer = Trainer::new(model_config.clone(), config.clone(), scaling.clone());
    let mut optimizer: ModuleOptimizer = AdamConfig::new().init();
    let length = Window::length(model_config.history, config.horizon);
    time_updates(updates, || {
        let sequences = buffer.sample(length, config.batch * model_config.members, &mut rng);
        let physics = crate::model::WorldModel::Physics(model.clone());
        let window = physics.window(&sequences, model_config.history, &device);
        let loss = trainer.loss(&physics, &window);
        let grads = GradientsParams::from_grads(loss.backward(), &model);
        model = optimizer.step(config.learning_rate, model.clone(), grads);
    })
}

/// The straightforward versions the fast ones are measured against.
mod naive {
    use burn::module::Module;
    use burn::nn::{Lstm, LstmConfig, LstmState};
    use burn::optim::{AdamConfig, GradientsParams, ModuleOptimizer};
    use burn::tensor::Tensor;
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;

    use super::{Window, time_updates};
    use crate::model::ModelConfig;
    use crate::model::train::TrainConfig;
    use crate::replay::ReplayBuffer;

    #[derive(Module, Debug)]
    struct BaselineRnn {
        init: burn::nn::Linear,
        lstm: Lstm,
        head: burn::nn::Linear,
    }

    pub fn time_lstm(
        buffer: &ReplayBuffer,
        config: &TrainConfig,
        model_config: &ModelConfig,
        updates: usize,
    ) -> f64 {
        let device = crate::model::training_device();
        let h = model_config.hidden;
        let history = model_config.history;
        let mut model = BaselineRnn {
            init: burn::nn::LinearConfig::new(history * 16, 2 * h).init(&device),
            lstm: LstmConfig::new(16, h, true).init(&device),
            head: burn::nn::LinearConfig::new(h, 12).init(&device),
        };
        let mut optimizer: ModuleOptimizer = AdamConfig::new().init();
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        let length = Window::length(history, config.horizon);
        time_updates(updates, || {
            let sequences = buffer.sample(length, config.batch, &mut rng);
            let window = Window::from_sequences(&sequences, history, &device);
            let b = window.batch();
            let z = model
                .init
                .forward(window.history.clone().reshape([b, history * 16]));
            let mut state = LstmState::new(z.clone().narrow(1, h, h), z.narrow(1, 0, h).tanh());
            let mut x = window.start.clone();
            let mut out = Vec::new();
            for action in window.actions.clone().split(1, 1) {
                let input: Tensor<3> =
                    Tensor::cat(vec![x.clone(), action.reshape([b, 4])], 1).unsqueeze_dim(1);
                let (output, next) = model.lstm.forward(input, Some(state));
                state = next;
                x = x + model.head.forward(output.reshape([b, h]));
                out.push(x.clone());
            }
            let loss = (Tensor::stack::<3>(out, 1) - window.targets.clone())
                .square()
                .mean();
            let grads = GradientsParams::from_grads(loss.backward(), &model);
            model = optimizer.step(config.learning_rate, model.clone(), grads);
        })
    }
}
