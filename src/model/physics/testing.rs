//! What the fused passes' tests share: an ensemble that exercises every path of them.

use burn::module::{Module, ModuleMapper, Param};
use burn::tensor::{Device, Tensor};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

use super::PhysicsModel;
use crate::model::synthetic::synthetic_buffer;
use crate::model::{ModelConfig, ModelKind, Scaling};
use crate::replay::ReplayBuffer;

/// Every weight times three: the hidden layers' clamps and the residual's tanh then
/// saturate on part of a batch, so their gradients' cut-offs are exercised too.
struct Louder;

impl ModuleMapper for Louder {
    fn map_float<const D: usize>(&mut self, param: Param<Tensor<D>>) -> Param<Tensor<D>> {
        param.map(|t| (t * 3.0).detach().require_grad())
    }
}

/// A `members`-member physics model (hidden 16, history 4) on the synthetic flight, its
/// nominal model identified from it, with products of inertia so that every term of the
/// equations is exercised, and [`Louder`] weights; and the flight.
pub(super) fn saturating_ensemble(
    members: usize,
    seed: u64,
    device: &Device,
) -> (PhysicsModel, ModelConfig, ReplayBuffer) {
    let buffer = synthetic_buffer(800);
    let config = ModelConfig {
        hidden: 16,
        history: 4,
        action_memory: 2,
        members,
        inertia_kg_m2: [
            [0.0217, 0.0012, -0.0008],
            [0.0012, 0.0231, 0.0005],
            [-0.0008, 0.0005, 0.040],
        ],
        ..ModelConfig::new(ModelKind::Physics)
    }
    .identified(&buffer);
    let scaling = Scaling::from_normaliser(buffer.normaliser());
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let model = PhysicsModel::new(&config, &scaling, &mut rng, device).map(&mut Louder);
    (model, config, buffer)
}
