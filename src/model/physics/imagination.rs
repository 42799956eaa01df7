//! The physics ensemble as a step function for a policy's imagination (the rollout's
//! network and nominal model, stepped on states the policy chooses rather than on
//! recorded actions).

use burn::tensor::{Device, Tensor};

use super::fused::Fused;
use super::step::ImaginationStep;
use super::{Net, PhysicsModel};
use crate::model::RigidBodyTensors;
use crate::model::ops::{Rows, row_op};

impl PhysicsModel {
    /// The model as a step function for imagination: every member answers every state,
    /// the step applies their mean residual, and their disagreement comes with it (see
    /// [`Imagination`]).
    pub fn imagination(&self, device: &Device) -> Imagination<'_> {
        Imagination {
            model: self,
            net: self.prepare(device),
            rigid: RigidBodyTensors::new(self.body.mass_kg, &self.body.inertia_kg_m2, device),
            step: self.step_rows(),
        }
    }

    /// [`Imagination::step`] as a row-wise operation on plain numbers, forward and
    /// backward: a row `[x (12) | action (4) | previous actions (4 each) | dt]`, out
    /// `[next state (12) | disagreement]`.
    pub fn step_rows(&self) -> Rows {
        std::sync::Arc::new(ImaginationStep {
            fused: Fused::new(self),
        })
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
    /// [`Imagination::step`] as one operation with its backward written out
    /// ([`ImaginationStep`]); the tensor ops above are the baseline's.
    step: Rows,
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
        let mut row = vec![x, action.clone()];
        row.extend(previous.iter().cloned());
        row.push(dt.clone());
        let out = row_op(Tensor::cat(row, 1), &self.step);
        (out.clone().narrow(1, 0, 12), out.narrow(1, 12, 1))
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
        let prior = self
            .net
            .nominal
            .wrench(x, action, previous.first().unwrap_or(action), dt);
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

#[cfg(test)]
mod tests {
    use burn::tensor::TensorData;
    use rand::{RngExt, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    use super::super::testing::saturating_ensemble;
    use super::*;
    use crate::model::STATE;
    use crate::model::train::tests::values;

    impl Imagination<'_> {
        /// The step in burn's tensor ops: what the fused one computes.
        fn step_in_tensors(
            &self,
            x: Tensor<2>,
            action: &Tensor<2>,
            previous: &[Tensor<2>],
            dt: &Tensor<2>,
        ) -> (Tensor<2>, Tensor<2>) {
            let [b, _] = x.dims();
            let (prior, input) = self.prior_and_input(&x, action, previous, dt);
            let n = self.model.members;
            let residual = self.net.residual(input.unsqueeze::<3>().repeat_dim(0, n));
            let (mean, disagreement) = spread(&residual);
            let next = self.integrate(x, prior, mean.reshape([b, 6]), dt);
            (next, disagreement.reshape([b, 1]))
        }
    }

    #[test]
    fn the_fused_step_is_the_tensor_step_and_so_is_its_gradient() {
        let device = crate::model::training_device();
        let (model, _, _) = saturating_ensemble(3, 9, &device);
        let mut rng = ChaCha8Rng::seed_from_u64(9);
        let imagination = model.imagination(&device);
        let rows = 40;
        let mut random = |width: usize, scale: &[f32]| -> Vec<f32> {
            (0..rows * width)
                .map(|k| scale[k % width] * (2.0 * rng.random::<f32>() - 1.0))
                .collect()
        };
        let x = random(
            STATE,
            &[3.0, 3.0, 3.0, 4.0, 4.0, 2.0, 1.0, 1.1, 3.0, 3.0, 3.0, 1.5],
        );
        let actions: Vec<Vec<f32>> = (0..3).map(|_| random(4, &[2.0, 2.0, 1.0, 0.8])).collect();
        let tensor = |v: &[f32], width: usize| {
            Tensor::<2>::from_data(TensorData::new(v.to_vec(), [rows, width]), &device)
                .require_grad()
        };
        let dt = Tensor::<2>::full([rows, 1], 0.05, &device);
        let weights = Tensor::<2>::from_data(
            TensorData::new(
                (0..rows * STATE)
                    .map(|k| 1.0 + (k as f32 * 0.37).sin())
                    .collect(),
                [rows, STATE],
            ),
            &device,
        );
        let run = |fused: bool| {
            let (x, a, p0, p1) = (
                tensor(&x, STATE),
                tensor(&actions[0], 4),
                tensor(&actions[1], 4),
                tensor(&actions[2], 4),
            );
            let previous = [p0.clone(), p1.clone()];
            let (next, disagreement) = if fused {
                imagination.step(x.clone(), &a, &previous, &dt)
            } else {
                imagination.step_in_tensors(x.clone(), &a, &previous, &dt)
            };
            let loss = (next.clone() * weights.clone()).sum() + disagreement.clone().sum() * 7.0;
            let grads = loss.backward();
            let grad = |t: &Tensor<2>| values(t.grad(&grads).unwrap());
            (
                [values(next), values(disagreement)],
                [grad(&x), grad(&a), grad(&p0), grad(&p1)],
            )
        };
        let (ours, our_grads) = run(true);
        let (theirs, their_grads) = run(false);
        for (name, (have, want)) in ["next", "disagreement"]
            .iter()
            .zip(ours.iter().zip(&theirs))
        {
            for (i, (h, w)) in have.iter().zip(want).enumerate() {
                assert!(
                    (h - w).abs() <= 1e-4 * w.abs().max(1.0),
                    "{name}[{i}]: fused {h} vs tensors {w}"
                );
            }
        }
        for (name, (have, want)) in ["x", "action", "previous 1", "previous 2"]
            .iter()
            .zip(our_grads.iter().zip(&their_grads))
        {
            let largest = want.iter().fold(0.0f32, |m, v| m.max(v.abs()));
            assert!(largest > 0.0, "{name}: no gradient");
            for (i, (h, w)) in have.iter().zip(want).enumerate() {
                assert!(
                    (h - w).abs() <= 1e-3 * largest,
                    "d/d{name}[{i}]: fused {h} vs tensors {w}"
                );
            }
        }
    }
}
