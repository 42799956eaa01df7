//! The world models, in burn on the CPU: the baseline (MLP initializer + LSTM, Mohajerin &
//! Waslander 2018) and the physics-informed model (MLP -> net body force and moment ->
//! 6-DOF equations -> RK4, gradients through the integrator), their training loop and
//! checkpoints.
//!
//! Both roll out the same way: from the start of a window (the recorded state; the physics
//! model's estimate of it from the window's history, [`start`]), on the recorded actions,
//! on their own predictions. Maths only: the files a checkpoint lives
//! in are [`checkpoint`]'s business.
//!
//! The physics model's maths is written once, in `physics::rows`, generic over the
//! float: in `f32` the training pass and the policy's imagination step are made of it; in
//! `f64` the control loop's [`query`], the rollout start's observer ([`start`]) and the
//! evaluation's references. Its burn tensor version ([`PhysicsModel::rollout`],
//! [`RigidBodyTensors`]) is the reference the tests hold those to, and what `eval` rolls
//! out a batch of windows with; the LSTM is tensors throughout, its training pass aside.

mod calibrate;
pub mod checkpoint;
pub mod identify;
pub(crate) mod kernel;
pub(crate) mod layers;
pub mod nominal;
pub mod online;
pub(crate) mod ops;
pub mod physics;
pub mod query;
mod rigid_body;
pub mod rnn;
pub mod start;
pub mod synthetic;
pub mod train;
mod window;
pub mod worker;

use burn::module::Module;
use burn::tensor::{Device, Tensor, TensorData};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

use crate::replay::{Normaliser, Sequence};

pub use physics::PhysicsModel;
pub use rigid_body::RigidBodyTensors;
pub use rnn::RnnModel;
pub use window::{Window, WindowValues};

/// The device every model runs on: burn's CPU backend (flex). The one place the backend
/// is chosen; burn 0.22 carries it in the `Device`, so model code names no backend type.
pub fn device() -> Device {
    Device::flex()
}

/// [`device`] with gradients recorded, for training.
pub fn training_device() -> Device {
    device().autodiff()
}

/// A tensor's numbers, as `f32` whatever float type the backend keeps them in. Failing
/// to read a model's own tensors on the CPU is a fault of the backend, and it stops here
/// rather than passing on as an empty vector (as weights of nothing, or a score of none).
pub fn numbers<const D: usize>(tensor: Tensor<D>) -> Vec<f32> {
    tensor
        .into_data()
        .try_into_vec_as::<f32>()
        .unwrap_or_else(|e| panic!("reading a tensor's numbers failed: {e:?}"))
}

/// State (12) and action (4) widths.
pub const STATE: usize = 12;
pub const ACTION: usize = 4;

/// Which world model.
#[derive(
    Debug,
    Clone,
    Copy,
    PartialEq,
    Eq,
    PartialOrd,
    Ord,
    Hash,
    serde::Serialize,
    serde::Deserialize,
    clap::ValueEnum,
)]
#[serde(rename_all = "lowercase")]
pub enum ModelKind {
    /// MLP -> net force and moment -> 6-DOF equations -> RK4.
    Physics,
    /// MLP initializer + LSTM (the baseline).
    Rnn,
}

impl ModelKind {
    pub const ALL: [Self; 2] = [Self::Physics, Self::Rnn];

    pub fn name(self) -> &'static str {
        match self {
            Self::Physics => "physics",
            Self::Rnn => "rnn",
        }
    }
}

impl std::fmt::Display for ModelKind {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

/// What it takes to rebuild a model: its architecture and the vehicle's mass properties.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ModelConfig {
    pub kind: ModelKind,
    /// Width of the hidden layers (and of the LSTM's state).
    pub hidden: usize,
    /// Steps of (state, action) before a rollout starts: the RNN's initializer reads them;
    /// the physics model's observer estimates its start from them ([`start`]) and its
    /// network remembers their actions.
    pub history: usize,
    /// Previous actions the physics model's network sees beside the current one (at most
    /// `history`). The motors and the autopilot's rate loop lag the command, so the wrench
    /// at a step depends on the commands before it, not on the current one alone.
    ///
    /// Why 16 (0.8 s): an autopilot's rate loop is PI (PX4's, the SITL's: integral 1.3
    /// times the proportional gain), so its answer to a change of setpoint has a slow
    /// part, the integrator's, that the nominal first-order response lacks: poles near
    /// 1.4 rad/s in roll and pitch, 2 and 3 rad/s in yaw. The network learns that part
    /// from the commands it remembers, and 0.8 s holds most of it.
    pub action_memory: usize,
    /// Vehicle mass \[kg] and inertia [kg m^2], body FRD: the physics model's known part.
    pub mass_kg: f64,
    pub inertia_kg_m2: [[f64; 3]; 3],
    /// The physics model's nominal part, identified from the replay before training
    /// ([`identify::identify`]); without one it holds only the weight.
    #[serde(default)]
    pub nominal: Option<nominal::Nominal>,
    /// Members of the physics model's ensemble ([`PhysicsModel`]): their mean is the
    /// prediction and their spread the model's own doubt. The baseline has one.
    #[serde(default = "one")]
    pub members: usize,
    /// What the members' spread is multiplied by to be the prediction's standard
    /// deviation, fitted on the replay once training ends ([`train::Trainer::calibrate`]):
    /// members trained on the same data agree more than their error warrants.
    #[serde(default = "unit")]
    pub spread_scale: f64,
    /// The share of its bound the physics model's residual flies at, judged on the replay
    /// once training ends ([`train::Trainer::judge_residual`]): 1 where the residual
    /// earns its place at the evaluation's horizon, less where it learnt what does not
    /// hold over it (a recording's noise). Training always fits it whole.
    #[serde(default = "unit")]
    pub residual_scale: f64,
    /// Seed of the initial weights.
    pub seed: u64,
}

fn one() -> usize {
    1
}

fn unit() -> f64 {
    1.0
}

impl ModelConfig {
    /// The paper's reference airframe (2.0 kg, diag(0.0217, 0.0217, 0.040)).
    pub fn new(kind: ModelKind) -> Self {
        Self {
            kind,
            hidden: 64,
            history: match kind {
                ModelKind::Physics => 20,
                ModelKind::Rnn => 10,
            },
            action_memory: match kind {
                ModelKind::Physics => 16,
                ModelKind::Rnn => 2,
            },
            mass_kg: 2.0,
            inertia_kg_m2: [[0.0217, 0.0, 0.0], [0.0, 0.0217, 0.0], [0.0, 0.0, 0.040]],
            nominal: None,
            members: match kind {
                ModelKind::Physics => 5,
                ModelKind::Rnn => 1,
            },
            spread_scale: 1.0,
            residual_scale: 1.0,
            seed: 0,
        }
    }

    /// With the nominal model identified from what `buffer` holds (the physics model's
    /// prior); where it cannot be identified, the prior holds only the weight, and the log
    /// says why.
    pub fn identified(mut self, buffer: &crate::replay::ReplayBuffer) -> Self {
        if self.kind == ModelKind::Physics {
            let transitions: Vec<_> = buffer.iter().copied().collect();
            let Ok(body) = self.rigid_body() else {
                tracing::warn!("no nominal model: the mass properties are not a rigid body's");
                return self;
            };
            match identify::identify(&transitions, &body) {
                Ok(nominal) => {
                    tracing::info!("nominal model (identified): {nominal}");
                    self.nominal = Some(nominal);
                }
                Err(error) => {
                    tracing::warn!(%error, "no nominal model: the prior holds only the weight")
                }
            }
        }
        self
    }

    /// # Errors
    /// A message naming the field when the config cannot make a model.
    pub fn validate(&self) -> Result<(), String> {
        if !(1..=4096).contains(&self.hidden) {
            return Err(format!("hidden must be 1..=4096, got {}", self.hidden));
        }
        if self.kind == ModelKind::Rnn && !(1..=200).contains(&self.history) {
            return Err(format!(
                "history must be 1..=200 steps for the rnn, got {}",
                self.history
            ));
        }
        match (self.kind, self.members) {
            (_, 0) | (_, 33..) => {
                return Err(format!("members must be 1..=32, got {}", self.members));
            }
            (ModelKind::Rnn, 2..) => {
                return Err(format!(
                    "the rnn is a single model (members 1), got {}; the ensemble is the physics model's",
                    self.members
                ));
            }
            _ => {}
        }
        if !(0.0..=1.0).contains(&self.residual_scale) {
            return Err(format!(
                "residual_scale must be 0..=1, got {}",
                self.residual_scale
            ));
        }
        if self.action_memory > self.history {
            return Err(format!(
                "action_memory ({}) must not exceed history ({})",
                self.action_memory, self.history
            ));
        }
        self.rigid_body().map(|_| ()).map_err(|e| e.to_string())
    }

    /// The rigid body of [`ModelConfig::mass_kg`] and [`ModelConfig::inertia_kg_m2`].
    ///
    /// # Errors
    /// If they are not a rigid body's (a validated config's are).
    pub fn rigid_body(&self) -> Result<crate::dynamics::RigidBody, crate::dynamics::DynamicsError> {
        crate::dynamics::RigidBody::new(
            self.mass_kg,
            nalgebra::Matrix3::from_fn(|r, c| self.inertia_kg_m2[r][c]),
        )
    }
}

/// Per-dimension mean and spread of the states then the actions, frozen when a model is
/// made (from the replay's running [`Normaliser`]) and saved with its checkpoints.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Scaling {
    pub mean: Vec<f32>,
    pub std: Vec<f32>,
}

impl Scaling {
    /// From the replay's statistics; spreads are floored (a dimension that never moved,
    /// such as yaw in a still-heading flight, must not blow up its normalised error).
    pub fn from_normaliser(normaliser: &Normaliser) -> Self {
        const FLOOR: [f64; STATE + ACTION] = [
            0.1, 0.1, 0.1, 0.05, 0.05, 0.05, 0.02, 0.02, 0.02, 0.05, 0.05, 0.05, 0.05, 0.05, 0.05,
            0.01,
        ];
        let std = normaliser.std();
        let mean = if normaliser.mean.len() == STATE + ACTION {
            normaliser.mean.clone()
        } else {
            vec![0.0; STATE + ACTION]
        };
        Self {
            mean: mean.iter().map(|&m| m as f32).collect(),
            std: (0..STATE + ACTION)
                .map(|i| std.get(i).copied().unwrap_or(1.0).max(FLOOR[i]) as f32)
                .collect(),
        }
    }

    fn row(values: &[f32], device: &Device) -> Tensor<2> {
        Tensor::from_data(TensorData::new(values.to_vec(), [1, values.len()]), device)
    }

    pub fn is_valid(&self) -> bool {
        self.mean.len() == STATE + ACTION
            && self.std.len() == STATE + ACTION
            && self.mean.iter().all(|v| v.is_finite())
            && self.std.iter().all(|v| v.is_finite() && *v > 0.0)
    }
}

/// Either world model, behind one rollout.
// A handful exist at a time (one per trainer or evaluation); boxing buys nothing.
#[allow(clippy::large_enum_variant)]
#[derive(Module, Debug)]
pub enum WorldModel {
    Physics(PhysicsModel),
    Rnn(RnnModel),
}

impl WorldModel {
    /// A freshly initialised model (weights from `config.seed`).
    pub fn new(config: &ModelConfig, scaling: &Scaling, device: &Device) -> Self {
        let mut rng = ChaCha8Rng::seed_from_u64(config.seed);
        match config.kind {
            ModelKind::Physics => {
                Self::Physics(PhysicsModel::new(config, scaling, &mut rng, device))
            }
            ModelKind::Rnn => Self::Rnn(RnnModel::new(config, scaling, &mut rng, device)),
        }
    }

    pub fn kind(&self) -> ModelKind {
        match self {
            Self::Physics(_) => ModelKind::Physics,
            Self::Rnn(_) => ModelKind::Rnn,
        }
    }

    /// Members of the ensemble (1: a single model).
    pub fn members(&self) -> usize {
        match self {
            Self::Physics(model) => model.members(),
            Self::Rnn(_) => 1,
        }
    }

    /// [`ModelConfig::spread_scale`].
    pub fn spread_scale(&self) -> f64 {
        match self {
            Self::Physics(model) => model.spread_scale(),
            Self::Rnn(_) => 1.0,
        }
    }

    /// Predicted states after each step of `window` `[B, T, 12]`, raw units. An ensemble's
    /// members fly a block of the batch each (see [`PhysicsModel`]): this is training's
    /// rollout; [`WorldModel::predict`] is the ensemble's prediction.
    pub fn rollout(&self, window: &Window) -> Tensor<3> {
        match self {
            Self::Physics(model) => model.rollout(window),
            Self::Rnn(model) => model.rollout(window),
        }
    }

    /// The rollout windows of `sequences` (each `history + horizon + 1` long). The
    /// physics model starts each from its observer's estimate ([`start`]); the RNN from
    /// the recorded state, its initializer reading the history itself.
    pub fn window_values(&self, sequences: &[Sequence], history: usize) -> WindowValues {
        let mut values = WindowValues::from_sequences(sequences, history);
        if let Self::Physics(model) = self
            && let Some(starts) = model.starts(sequences, history)
        {
            values.start = starts;
        }
        values
    }

    /// [`WorldModel::window_values`] as tensors on `device`.
    pub fn window(&self, sequences: &[Sequence], history: usize, device: &Device) -> Window {
        Window::from_values(&self.window_values(sequences, history), device)
    }

    /// A snapshot to query state by state (the physics model's; the baseline has none).
    pub fn query(&self) -> Option<query::Query> {
        match self {
            Self::Physics(model) => Some(query::Query::new(model)),
            Self::Rnn(_) => None,
        }
    }

    /// Every member flies every window of `window`: the members' mean and, for an
    /// ensemble, their spread (standard deviation) at each step, `[B, T, 12]` each.
    pub fn predict(&self, window: &Window) -> Prediction {
        let n = self.members();
        if n == 1 {
            return Prediction {
                mean: self.rollout(window),
                spread: None,
            };
        }
        let [b, t] = [window.batch(), window.horizon()];
        let all: Tensor<4> = self.rollout(&window.repeat(n)).reshape([n, b, t, STATE]);
        let mean = all.clone().mean_dim(0);
        let spread = (all - mean.clone()).square().mean_dim(0).sqrt() * self.spread_scale();
        Prediction {
            mean: mean.reshape([b, t, STATE]),
            spread: Some(spread.reshape([b, t, STATE])),
        }
    }
}

/// What [`WorldModel::predict`] says.
#[derive(Debug, Clone)]
pub struct Prediction {
    pub mean: Tensor<3>,
    /// The ensemble's spread; `None` for a single model.
    pub spread: Option<Tensor<3>>,
}
