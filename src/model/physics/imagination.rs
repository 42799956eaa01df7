//! The physics ensemble as a step function for a policy's imagination (the rollout's
//! network and nominal model, stepped on states the policy chooses rather than on
//! recorded actions).

use burn::tensor::{Device, Tensor};

use super::{Net, PhysicsModel};
use crate::model::RigidBodyTensors;

impl PhysicsModel {
    /// The model as a step function for imagination: every member answers every state,
    /// the step applies their mean residual, and their disagreement comes with it (see
    /// [`Imagination`]).
    pub fn imagination(&self, device: &Device) -> Imagination<'_> {
        Imagination {
            model: self,
            net: self.prepare(device),
            rigid: RigidBodyTensors::new(self.body.mass_kg, &self.body.inertia_kg_m2, device),
        }
    }
}

/// The physics ensemble as a differentiable step for a policy's imagination. All members
/// see the same state and action; the step applies the members' mean residual wrench (one
/// RK4 step for the batch rather than one per member: the networks are cheap, the
/// integrator is most of a step), and reports how far the members disagree, measured as
/// [`crate::model::query::OneStep::disagreement`] is, so that the penalty a policy learns under
/// is the quantity the supervisor hands back on.
pub struct Imagination<'a> {
    model: &'a PhysicsModel,
    net: Net,
    rigid: RigidBodyTensors,
}

impl Imagination<'_> {
    /// Previous actions a step reads beside the current one.
    pub fn action_memory(&self) -> usize {
        self.model.action_memory
    }

    /// The next states `[B, 12]` after `dt` `[B, 1]` seconds from `x` `[B, 12]` under
    /// `action` `[B, 4]`, `previous` the actions before it (newest first, exactly
    /// [`Imagination::action_memory`] of them); and the members' disagreement `[B, 1]`.
    pub fn step(
        &self,
        x: Tensor<2>,
        action: &Tensor<2>,
        previous: &[Tensor<2>],
        dt: &Tensor<2>,
    ) -> (Tensor<2>, Tensor<2>) {
        let [b, _] = x.dims();
        let n = self.model.members;
        let (prior, input) = self.prior_and_input(&x, action, previous, dt);
        let residual = self.net.residual(input.unsqueeze::<3>().repeat_dim(0, n));
        let (mean, disagreement) = spread(&residual);
        let disagreement: Tensor<2> = disagreement.reshape([b, 1]);
        (
            self.integrate(x, prior, mean.reshape([b, 6]), dt),
            disagreement,
        )
    }

    /// The straightforward ensemble rollout, for the benchmark's baseline: `x` is every
    /// member's own copy of the batch, member-major `[N * B, 12]`, and each member
    /// integrates its own wrench. The disagreement is [`Imagination::step`]'s, per row.
    pub fn step_each_member(
        &self,
        x: Tensor<2>,
        action: &Tensor<2>,
        previous: &[Tensor<2>],
        dt: &Tensor<2>,
    ) -> (Tensor<2>, Tensor<2>) {
        let [rows, _] = x.dims();
        let n = self.model.members;
        let (prior, input) = self.prior_and_input(&x, action, previous, dt);
        let width = input.dims()[1];
        let residual = self.net.residual(input.reshape([n, rows / n, width]));
        let (_, disagreement) = spread(&residual);
        let disagreement = disagreement.repeat_dim(0, n).reshape([rows, 1]);
        (
            self.integrate(x, prior, residual.reshape([rows, 6]), dt),
            disagreement,
        )
    }

    /// The nominal model's wrench and the residual network's input for one step.
    fn prior_and_input(
        &self,
        x: &Tensor<2>,
        action: &Tensor<2>,
        previous: &[Tensor<2>],
        dt: &Tensor<2>,
    ) -> (Tensor<2>, Tensor<2>) {
        let prior = self.net.nominal.wrench(x, action, dt);
        (prior, self.net.input(x, action, previous.iter()))
    }

    /// One RK4 step of `x` under the prior plus the bounded `residual` `[rows, 6]`.
    fn integrate(
        &self,
        x: Tensor<2>,
        prior: Tensor<2>,
        residual: Tensor<2>,
        dt: &Tensor<2>,
    ) -> Tensor<2> {
        let [rows, _] = x.dims();
        let wrench = prior + residual * self.net.bound.clone();
        let one = Tensor::ones([rows, 1], &x.device());
        self.rigid.rk4_step(x, &wrench, dt, &one)
    }

    /// Members of the ensemble.
    pub fn members(&self) -> usize {
        self.model.members
    }
}

/// The members' mean residual `[1, B, 6]` and their disagreement `[1, B, 1]` (the RMS over
/// the axes of their standard deviation) from each member's `[N, B, 6]`.
fn spread(residual: &Tensor<3>) -> (Tensor<3>, Tensor<3>) {
    let mean = residual.clone().mean_dim(0);
    let variance = (residual.clone() - mean.clone()).square().mean_dim(0);
    // The square root's gradient is unbounded at zero: one member, or members in perfect
    // agreement, would make it NaN.
    (mean, (variance.mean_dim(2) + 1e-12).sqrt())
}
