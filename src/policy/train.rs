//! One actor-critic update in imagination: from every start of a replay batch, the actor
//! flies `horizon` steps through the physics ensemble (the mean residual, the members'
//! disagreement a cost); lambda-returns bootstrapped by the critic, normalised by their
//! percentile range; the actor's gradient is backpropagated through the world model (the
//! physics-informed model is a deterministic tensor program); the critic regresses the
//! returns in symlog space (DreamerV3's squashing; a plain regression, not its two-hot
//! bins) with a pull toward its slow copy.

use std::collections::VecDeque;

use burn::module::Module;
use burn::optim::{
    AdamConfig, GradientsParams, ModuleOptimizer, grad_clipping::GradientClippingConfig,
};
use burn::tensor::{Device, Tensor, TensorData};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, StandardNormal};

use super::PolicyConfig;
use super::nets::{Actor, ActorSnapshot, Critic};
use super::returns::{ReturnScale, lambda_returns};
use super::starts::Starts;
use super::task::{ActionScale, Bounds, observe_t, reward_t};
use crate::model::{ACTION, PhysicsModel};
use crate::replay::ReplayBuffer;
use crate::telemetry::GRID_HZ;

/// How imagination steps an ensemble.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Stepping {
    /// All members on the same states, one step on their mean residual
    /// ([`crate::model::physics::Imagination::step`]).
    MeanResidual,
    /// Each member flies its own copy of the batch (the straightforward ensemble rollout,
    /// `members` times the rows): the benchmark's baseline.
    EachMember,
}

/// What an update did.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct UpdateStats {
    /// Mean imagined reward per step (minus the task's cost).
    pub reward: f64,
    /// Mean lambda-return.
    pub ret: f64,
    pub actor_loss: f64,
    pub critic_loss: f64,
    /// Mean disagreement of the world model along the imagined rollouts.
    pub disagreement: f64,
}

#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum PolicyError {
    #[error("the replay holds no stretch of {0} steps to start imagination from; collect first")]
    NotEnoughData(usize),
    #[error(
        "policy update {update} gave a non-finite {what} ({value}); the step was refused and \
         the weights kept; lower the learning rates"
    )]
    NonFinite {
        update: u64,
        what: &'static str,
        value: f64,
    },
}

/// `sign(x) ln(1 + |x|)`, and its inverse.
fn symlog(x: Tensor<2>) -> Tensor<2> {
    x.clone().sign() * (x.abs() + 1.0).log()
}

fn symexp(x: Tensor<2>) -> Tensor<2> {
    x.clone().sign() * (x.abs().exp() - 1.0)
}

fn optimizer(clip_norm: f64) -> ModuleOptimizer {
    AdamConfig::new()
        .with_grad_clipping(Some(GradientClippingConfig::Norm(clip_norm as f32)))
        .init()
}

/// The actor, the critic, the slow critic, their optimizers and the returns' scale.
pub struct PolicyTrainer {
    pub(super) actor: Actor,
    pub(super) critic: Critic,
    pub(super) slow_critic: Critic,
    pub(super) actor_optimizer: ModuleOptimizer,
    pub(super) critic_optimizer: ModuleOptimizer,
    pub(super) return_scale: ReturnScale,
    pub config: PolicyConfig,
    pub scale: ActionScale,
    /// The envelope imagination charges for nearing.
    pub bounds: Bounds,
    pub(super) updates: u64,
    pub(super) last: Option<UpdateStats>,
    rng: ChaCha8Rng,
    device: Device,
}

impl PolicyTrainer {
    /// Fresh networks (weights from `config.seed`) for commands scaled by `scale`, in an
    /// envelope of `bounds`.
    pub fn new(config: PolicyConfig, scale: ActionScale, bounds: Bounds) -> Self {
        let device = crate::model::training_device();
        let mut rng = ChaCha8Rng::seed_from_u64(config.seed);
        let actor = Actor::new(config.width, config.layers, &mut rng, &device);
        let critic = Critic::new(config.width, config.layers, &mut rng, &device);
        let slow_critic = critic.clone().toward(&critic, 1.0);
        Self {
            actor,
            slow_critic,
            critic,
            actor_optimizer: optimizer(config.clip_norm),
            critic_optimizer: optimizer(config.clip_norm),
            return_scale: ReturnScale::new(config.return_rate),
            scale,
            bounds,
            updates: 0,
            last: None,
            rng: ChaCha8Rng::seed_from_u64(config.seed ^ 0x5eed),
            config,
            device,
        }
    }

    pub fn updates(&self) -> u64 {
        self.updates
    }

    pub fn last(&self) -> Option<UpdateStats> {
        self.last
    }

    /// How its outputs become commands.
    pub fn scale(&self) -> ActionScale {
        self.scale
    }

    pub fn snapshot(&self) -> ActorSnapshot {
        self.actor.snapshot(self.scale)
    }

    /// Starts for the next update, drawn from `buffer` (seeded by the update count, so a
    /// resumed trainer draws what the uninterrupted one would have).
    pub fn starts(&mut self, buffer: &ReplayBuffer, memory: usize) -> Result<Starts, PolicyError> {
        self.rng.set_word_pos(u128::from(self.updates) << 24);
        Starts::sample(
            buffer,
            &self.config,
            memory,
            &self.scale,
            &mut self.rng,
            &self.device,
        )
        .ok_or(PolicyError::NotEnoughData(memory.max(1) + 1))
    }

    /// The imagined rollouts from `starts` under the actor in `world`: each step's
    /// observation (and the last state's), reward, entropy and disagreement. `noise`
    /// samples the actor; without it, the actor's mean flies.
    fn imagine(
        &mut self,
        world: &PhysicsModel,
        starts: &Starts,
        noise: bool,
        stepping: Stepping,
    ) -> Imagined {
        let imagination = world.imagination(&self.device);
        let repeated;
        let starts = match stepping {
            Stepping::MeanResidual => starts,
            Stepping::EachMember => {
                repeated = starts.repeat(imagination.members());
                &repeated
            }
        };
        let step = |x, command: &Tensor<2>, memory: &[Tensor<2>], dt: &Tensor<2>| match stepping {
            Stepping::MeanResidual => imagination.step(x, command, memory, dt),
            Stepping::EachMember => imagination.step_each_member(x, command, memory, dt),
        };
        let b = starts.batch();
        let dt = Tensor::full([b, 1], 1.0 / GRID_HZ, &self.device);
        let costs = self.config.costs(self.bounds);
        let mut x = starts.states.clone();
        let mut previous: VecDeque<Tensor<2>> = starts
            .previous
            .iter()
            .take(imagination.action_memory())
            .cloned()
            .collect();
        let mut previous_u = starts.previous_outputs.clone();
        let mut imagined = Imagined::default();
        let mut observation = observe_t(&x, &starts.commands, &previous_u);
        for _ in 0..self.config.horizon {
            let distribution = self.actor.forward(observation.clone());
            let u = if noise {
                let values: Vec<f32> = (0..b * ACTION)
                    .map(|_| StandardNormal.sample(&mut self.rng))
                    .collect();
                distribution.sample(Tensor::from_data(
                    TensorData::new(values, [b, ACTION]),
                    &self.device,
                ))
            } else {
                distribution.mean.clone()
            };
            let command = self.scale.command_t(&u);
            let memory: Vec<Tensor<2>> = previous.iter().cloned().collect();
            let (next, disagreement) = step(x, &command, &memory, &dt);
            // The next step's observation is what the reward reads of the state reached.
            let reached = observe_t(&next, &starts.commands, &u);
            imagined
                .rewards
                .push(reward_t(&costs, &reached, &u, &previous_u, &disagreement));
            imagined.entropy.push(distribution.entropy());
            imagined
                .saturation
                .push(distribution.pressing(self.config.saturation_from));
            imagined.disagreement.push(disagreement);
            imagined.observations.push(observation);
            if !previous.is_empty() {
                previous.pop_back();
                previous.push_front(command);
            }
            previous_u = u;
            x = next;
            observation = reached;
        }
        imagined.observations.push(observation);
        imagined
    }

    /// Mean reward per step of the actor's mean flown from `starts` in `world`, without
    /// learning anything: what a test compares before and after training.
    pub fn imagined_reward(&mut self, world: &PhysicsModel, starts: &Starts) -> f64 {
        let imagined = self.imagine(world, starts, false, Stepping::MeanResidual);
        scalar(Tensor::cat(imagined.rewards, 1).mean())
    }

    /// One update of the actor and the critic in `world` from `starts`, through the pass
    /// written out by hand (`fused`).
    ///
    /// # Errors
    /// [`PolicyError::NonFinite`] when a loss is not finite (nothing is changed).
    pub fn update(
        &mut self,
        world: &PhysicsModel,
        starts: &Starts,
    ) -> Result<UpdateStats, PolicyError> {
        let computed = self.fused_pass(world, starts);
        self.apply(computed)
    }

    /// [`PolicyTrainer::update`] in burn's tensor ops and autodiff, imagination stepped as
    /// `stepping` says: the reference the fused pass is tested against, and the
    /// benchmark's baseline.
    ///
    /// # Errors
    /// As [`PolicyTrainer::update`].
    pub fn update_with(
        &mut self,
        world: &PhysicsModel,
        starts: &Starts,
        stepping: Stepping,
    ) -> Result<UpdateStats, PolicyError> {
        let computed = self.tensor_pass(world, starts, stepping);
        self.apply(computed)
    }

    /// The losses and gradients of an update in burn's tensor ops.
    fn tensor_pass(
        &mut self,
        world: &PhysicsModel,
        starts: &Starts,
        stepping: Stepping,
    ) -> Computed {
        let imagined = self.imagine(world, starts, true, stepping);
        let rows = imagined.observations[0].dims()[0];
        // The bootstraps of the states reached, in one pass of a frozen copy of the critic:
        // the actor's gradient runs through the states into the actor, and computes no
        // gradient for the critic's weights, which its own loss trains.
        let reached = Tensor::cat(imagined.observations[1..].to_vec(), 0);
        let next_values = symexp(self.critic.clone().no_grad().forward(reached)).split(rows, 0);
        let returns = lambda_returns(
            &imagined.rewards,
            &next_values,
            self.config.discount,
            self.config.lambda,
        );
        let returned = crate::model::numbers(returns.clone());
        let mut return_scale = self.return_scale;
        return_scale.update(&returned);
        let entropy = Tensor::cat(imagined.entropy, 1).mean();
        let saturation = Tensor::cat(imagined.saturation, 1).mean();
        let actor_loss = (returns.clone() / return_scale.divisor()).mean().neg()
            - entropy * self.config.entropy
            + saturation * self.config.saturation_cost;
        // The critic learns on what was imagined, not through it.
        let horizon = self.config.horizon;
        let seen = Tensor::cat(imagined.observations[..horizon].to_vec(), 0).detach();
        let targets = symlog(
            returns
                .clone()
                .detach()
                .transpose()
                .reshape([horizon * rows, 1]),
        );
        let predicted = self.critic.forward(seen.clone());
        let slow = self.slow_critic.forward(seen).detach();
        let critic_loss = (predicted.clone() - targets).square().mean()
            + (predicted - slow).square().mean() * self.config.slow_critic_weight;
        let stats = UpdateStats {
            reward: scalar(Tensor::cat(imagined.rewards, 1).mean()),
            ret: returned.iter().map(|&v| f64::from(v)).sum::<f64>() / returned.len().max(1) as f64,
            actor_loss: scalar(actor_loss.clone()),
            critic_loss: scalar(critic_loss.clone()),
            disagreement: scalar(Tensor::cat(imagined.disagreement, 1).mean()),
        };
        Computed {
            stats,
            actor: GradientsParams::from_grads(actor_loss.backward(), &self.actor),
            critic: GradientsParams::from_grads(critic_loss.backward(), &self.critic),
            return_scale,
        }
    }

    /// Steps both optimizers on what a pass computed, unless a loss is not finite.
    fn apply(&mut self, computed: Computed) -> Result<UpdateStats, PolicyError> {
        let Computed {
            stats,
            actor,
            critic,
            return_scale,
        } = computed;
        for (what, value) in [
            ("actor loss", stats.actor_loss),
            ("critic loss", stats.critic_loss),
        ] {
            if !value.is_finite() {
                return Err(PolicyError::NonFinite {
                    update: self.updates,
                    what,
                    value,
                });
            }
        }
        self.actor =
            self.actor_optimizer
                .step(self.config.actor_learning_rate, self.actor.clone(), actor);
        self.critic = self.critic_optimizer.step(
            self.config.critic_learning_rate,
            self.critic.clone(),
            critic,
        );
        self.slow_critic = self
            .slow_critic
            .clone()
            .toward(&self.critic, self.config.slow_critic_rate);
        self.return_scale = return_scale;
        self.updates += 1;
        self.last = Some(stats);
        Ok(stats)
    }
}

/// What one update computed, before any weight moves.
struct Computed {
    stats: UpdateStats,
    actor: GradientsParams,
    critic: GradientsParams,
    /// The returns' scale with this batch taken in.
    return_scale: ReturnScale,
}

/// What [`PolicyTrainer::imagine`] keeps of the rollouts, step by step.
#[derive(Default)]
struct Imagined {
    /// `horizon + 1` of `[B, 17]`.
    observations: Vec<Tensor<2>>,
    /// `[B, 1]` each.
    rewards: Vec<Tensor<2>>,
    entropy: Vec<Tensor<2>>,
    /// How far the actor's mean presses past `saturation_from`, squared, `[B, 1]` each.
    saturation: Vec<Tensor<2>>,
    disagreement: Vec<Tensor<2>>,
}

fn scalar<const D: usize>(t: Tensor<D>) -> f64 {
    f64::from(t.into_scalar::<f32>())
}

mod fused;

#[cfg(test)]
mod tests;
