//! The physics model's training update written out by hand: the rollout of
//! [`PhysicsModel::rollout`] and the gradient of [`crate::model::train::Trainer`]'s loss
//! with respect to every weight, on plain `f32` rows and [`matmul`], no autodiff.
//!
//! Why by hand: at a training batch (32 rows a member) a tensor op costs a few
//! microseconds of bookkeeping whatever its size, and a step of the tensor rollout is
//! about a hundred of them forward and as many backward. Here the three layers of a step
//! are three matrix products each way, the nominal model and the RK4 stages are loops
//! over a row's twelve numbers ([`super::rows`]), and the weight gradients are one product
//! per layer over every step at once. The maths is the tensor rollout's, term for term; a test holds the
//! two together, value and gradient.
//!
//! Members train apart (each flies its own block of the batch), so the pass runs member
//! by member.

use super::PhysicsModel;
use super::rows::RowPhysics;
use crate::model::kernel::{self, Layer, Op, matmul};
use crate::model::{ACTION, STATE, WindowValues};

/// A snapshot of a [`PhysicsModel`]'s weights and constants, for one update.
#[derive(Debug, Clone)]
pub(in crate::model) struct Fused {
    /// `[member][layer]`.
    pub(super) members: Vec<Vec<Layer>>,
    pub(super) scale: Vec<f32>,
    pub(super) offset: Vec<f32>,
    pub(super) bound: [f32; 6],
    pub(super) physics: RowPhysics<f32>,
    pub(super) action_memory: usize,
}

/// The loss of one update and its gradient, per layer: the weights' `[N, in, out]` and the
/// biases' `[N, out]`, member-major as the ensemble stores them.
#[derive(Debug, Clone)]
pub(in crate::model) struct Gradient {
    pub loss: f64,
    pub layers: Vec<(Vec<f32>, Vec<f32>)>,
}

impl Fused {
    pub fn new(model: &PhysicsModel) -> Self {
        let (scale, offset) = model.input_normalisation_values();
        let members = model
            .layer_values()
            .into_iter()
            .map(|layers| {
                layers
                    .into_iter()
                    .map(|(weight, bias)| Layer { weight, bias })
                    .collect()
            })
            .collect();
        Self {
            members,
            scale,
            offset,
            bound: model.residual_bound_values().map(|v| v as f32),
            physics: RowPhysics::new(
                model.nominal(),
                model.body().mass_kg,
                &model.body().inertia_kg_m2,
            ),
            action_memory: model.action_memory(),
        }
    }

    /// The loss `sum over members of mean over rows and steps of sum_i ((x_i - target_i)
    /// factor_i)^2` on `window` (member-major blocks, as [`PhysicsModel::rollout`] flies
    /// them) and its gradient.
    ///
    /// # Panics
    /// If the batch is not the members' equal blocks.
    pub fn loss_and_gradient(&self, window: &WindowValues, factor: &[f32; STATE]) -> Gradient {
        let n = self.members.len();
        assert!(
            window.batch.is_multiple_of(n),
            "a batch ({}) is {n} members' blocks",
            window.batch
        );
        let rows = window.batch / n;
        let mut loss = 0.0;
        let mut layers: Vec<(Vec<f32>, Vec<f32>)> = self.members[0]
            .iter()
            .map(|l| {
                (
                    Vec::with_capacity(n * l.weight.len()),
                    Vec::with_capacity(n * l.outputs()),
                )
            })
            .collect();
        for (m, member) in self.members.iter().enumerate() {
            let pass = Pass::forward(self, member, window, m * rows..(m + 1) * rows, factor);
            loss += pass.loss;
            for ((weight, bias), (w, b)) in layers.iter_mut().zip(pass.backward(self, member)) {
                weight.extend(w);
                bias.extend(b);
            }
        }
        Gradient { loss, layers }
    }
}

/// One member's forward pass over its rows, kept for the backward pass. Arrays are
/// step-major: row `r` of step `t` is `t * rows + r`.
struct Pass {
    rows: usize,
    steps: usize,
    dt: Vec<f32>,
    /// The states, `[T + 1][rows]`.
    states: Vec<[f32; STATE]>,
    stages: Vec<[[f32; STATE]; 3]>,
    wrench: Vec<[f32; 6]>,
    settled: Vec<[f32; 3]>,
    /// Each layer's input `[T * rows, in]` (the first: the normalised input).
    inputs: Vec<Vec<f32>>,
    /// Each layer's output before its activation `[T * rows, out]`.
    before: Vec<Vec<f32>>,
    /// The residual, after the last layer's tanh `[T * rows, 6]`.
    residual: Vec<f32>,
    /// The loss's gradient with respect to each step's state `[T][rows]`.
    grad_loss: Vec<[f32; STATE]>,
    loss: f64,
}

impl Pass {
    fn forward(
        fused: &Fused,
        layers: &[Layer],
        window: &WindowValues,
        rows: std::ops::Range<usize>,
        factor: &[f32; STATE],
    ) -> Self {
        let (r_count, t_count, h) = (rows.len(), window.horizon, window.history);
        let width = STATE + ACTION;
        let action = |row: usize, step: isize| -> &[f32] {
            if step >= 0 {
                let at = (row * t_count + step as usize) * ACTION;
                &window.actions[at..at + ACTION]
            } else {
                let at = (row * h + (h as isize + step) as usize) * width + STATE;
                &window.past[at..at + ACTION]
            }
        };
        let in0 = layers[0].inputs();
        let mut pass = Self {
            rows: r_count,
            steps: t_count,
            dt: Vec::with_capacity(t_count * r_count),
            states: Vec::with_capacity((t_count + 1) * r_count),
            stages: Vec::with_capacity(t_count * r_count),
            wrench: Vec::with_capacity(t_count * r_count),
            settled: Vec::with_capacity(t_count * r_count),
            inputs: layers
                .iter()
                .map(|l| vec![0.0; t_count * r_count * l.inputs()])
                .collect(),
            before: layers
                .iter()
                .map(|l| vec![0.0; t_count * r_count * l.outputs()])
                .collect(),
            residual: vec![0.0; t_count * r_count * 6],
            grad_loss: Vec::with_capacity(t_count * r_count),
            loss: 0.0,
        };
        for row in rows.clone() {
            pass.states
                .push(std::array::from_fn(|i| window.start[row * STATE + i]));
        }
        let mean = 1.0 / (r_count * t_count) as f32;
        for t in 0..t_count {
            let block = t * r_count..(t + 1) * r_count;
            let mut prior = Vec::with_capacity(r_count);
            for (r, row) in rows.clone().enumerate() {
                let x = pass.states[t * r_count + r];
                let dt = window.dt[row * t_count + t];
                let now = action(row, t as isize);
                let input =
                    &mut pass.inputs[0][(t * r_count + r) * in0..(t * r_count + r + 1) * in0];
                let raw = x.iter().chain(now).chain(
                    (0..fused.action_memory).flat_map(|k| action(row, t as isize - 1 - k as isize)),
                );
                for (((u, raw), scale), offset) in input
                    .iter_mut()
                    .zip(raw)
                    .zip(&fused.scale)
                    .zip(&fused.offset)
                {
                    *u = raw * scale - offset;
                }
                let before = match fused.action_memory {
                    0 => now,
                    _ => action(row, t as isize - 1),
                };
                let (wrench, settled) = fused.physics.prior(&x, now, before, dt);
                prior.push(wrench);
                pass.settled.push(settled);
                pass.dt.push(dt);
            }
            for (l, layer) in layers.iter().enumerate() {
                let (out, last) = (layer.outputs(), l + 1 == layers.len());
                let z = &mut pass.before[l][block.start * out..block.end * out];
                let width = layer.inputs();
                layer.apply(
                    &pass.inputs[l][block.start * width..block.end * width],
                    r_count,
                    z,
                );
                let z = &pass.before[l][block.start * out..block.end * out];
                let target = if last {
                    &mut pass.residual[block.start * 6..block.end * 6]
                } else {
                    let next = &mut pass.inputs[l + 1];
                    &mut next[block.start * out..block.end * out]
                };
                for (a, &z) in target.iter_mut().zip(z) {
                    *a = if last { z.tanh() } else { z.clamp(-1.0, 1.0) };
                }
            }
            for (r, row) in rows.clone().enumerate() {
                let at = t * r_count + r;
                let residual = &pass.residual[at * 6..at * 6 + 6];
                let wrench: [f32; 6] =
                    std::array::from_fn(|i| prior[r][i] + residual[i] * fused.bound[i]);
                let mut stages = [[0.0; STATE]; 3];
                let next = fused
                    .physics
                    .rk4(&pass.states[at], &wrench, pass.dt[at], &mut stages);
                let at_target = (row * t_count + t) * STATE..(row * t_count + t + 1) * STATE;
                let target = &window.targets[at_target.clone()];
                let weight = &window.weights[at_target];
                let mut grad = [0.0; STATE];
                for i in 0..STATE {
                    let error = (next[i] - target[i]) * factor[i];
                    pass.loss += f64::from(weight[i] * error * error);
                    grad[i] = 2.0 * weight[i] * error * factor[i] * mean;
                }
                pass.grad_loss.push(grad);
                pass.stages.push(stages);
                pass.wrench.push(wrench);
                pass.states.push(next);
            }
        }
        pass.loss *= f64::from(mean);
        pass
    }

    /// The gradient of the member's loss, per layer: weights `[in * out]`, bias `[out]`.
    fn backward(&self, fused: &Fused, layers: &[Layer]) -> Vec<(Vec<f32>, Vec<f32>)> {
        let (r_count, t_count) = (self.rows, self.steps);
        let last = layers.len() - 1;
        // Each layer's gradient before its activation, every step `[T * rows, out]`.
        let mut grad_before: Vec<Vec<f32>> = layers
            .iter()
            .map(|l| vec![0.0; t_count * r_count * l.outputs()])
            .collect();
        let mut grad_next = vec![[0.0f32; STATE]; r_count];
        let mut grad_prior = vec![[0.0f32; 6]; r_count];
        let mut grad_hidden: Vec<f32> = Vec::new();
        let mut grad_input = vec![0.0f32; r_count * STATE];
        for t in (0..t_count).rev() {
            let block = t * r_count..(t + 1) * r_count;
            for r in 0..r_count {
                let at = t * r_count + r;
                let grad: [f32; STATE] =
                    std::array::from_fn(|i| grad_next[r][i] + self.grad_loss[at][i]);
                let mut grad_wrench = [0.0; 6];
                grad_next[r] = fused.physics.rk4_backward(
                    &self.states[at],
                    &self.stages[at],
                    &self.wrench[at],
                    self.dt[at],
                    &grad,
                    &mut grad_wrench,
                );
                grad_prior[r] = grad_wrench;
                let out = &mut grad_before[last][at * 6..at * 6 + 6];
                for i in 0..6 {
                    let residual = self.residual[at * 6 + i];
                    out[i] = grad_wrench[i] * fused.bound[i] * (1.0 - residual * residual);
                }
            }
            for l in (1..layers.len()).rev() {
                let layer = &layers[l];
                let (inputs, outputs) = (layer.inputs(), layer.outputs());
                grad_hidden.resize(r_count * inputs, 0.0);
                let (below, above) = grad_before.split_at_mut(l);
                matmul(
                    &mut grad_hidden,
                    &above[0][block.start * outputs..block.end * outputs],
                    Op::N,
                    &layer.weight,
                    Op::T,
                    (r_count, outputs, inputs),
                    false,
                );
                let z = &self.before[l - 1][block.start * inputs..block.end * inputs];
                let into = &mut below[l - 1][block.start * inputs..block.end * inputs];
                into.copy_from_slice(&grad_hidden);
                kernel::unit_clamp_backward(z, into);
            }
            // The first layer's input: only the state's part flows on (the actions are
            // data), through the rows of the weights that the state feeds.
            let first = &layers[0];
            matmul(
                &mut grad_input,
                &grad_before[0][block.start * first.outputs()..block.end * first.outputs()],
                Op::N,
                &first.weight[..STATE * first.outputs()],
                Op::T,
                (r_count, first.outputs(), STATE),
                false,
            );
            for r in 0..r_count {
                let at = t * r_count + r;
                for i in 0..STATE {
                    grad_next[r][i] += grad_input[r * STATE + i] * fused.scale[i];
                }
                fused.physics.prior_backward(
                    &self.states[at],
                    &self.settled[at],
                    &grad_prior[r],
                    &mut grad_next[r],
                );
            }
        }
        layers
            .iter()
            .zip(&grad_before)
            .zip(&self.inputs)
            .map(|((layer, grad), input)| layer.gradient(input, grad, t_count * r_count))
            .collect()
    }
}

impl PhysicsModel {
    /// The fused pass's `gradient` as an optimizer takes it.
    pub(in crate::model) fn gradients(&self, gradient: Gradient) -> burn::optim::GradientsParams {
        let device = crate::model::device();
        let mut grads = burn::optim::GradientsParams::new();
        for (layer, (weight, bias)) in self.layers.iter().zip(gradient.layers) {
            let (w, b) = layer.parts();
            let (weight_id, bias_id) = layer.ids();
            let tensor = |values: Vec<f32>, shape: [usize; 3]| {
                burn::tensor::Tensor::<3>::from_data(
                    burn::tensor::TensorData::new(values, shape),
                    &device,
                )
            };
            grads.register(weight_id, tensor(weight, w.dims()));
            grads.register(bias_id, tensor(bias, b.dims()));
        }
        grads
    }
}

#[cfg(test)]
mod tests {
    use burn::optim::GradientsParams;
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;

    use super::super::testing::saturating_ensemble;
    use super::*;
    use crate::model::Window;
    use crate::model::train::tests::{
        TEST_FACTOR, assert_gradients_match, partly_measured, values,
    };
    use crate::model::train::weighted_loss;

    #[test]
    fn the_fused_pass_is_the_tensor_rollout_s_loss_and_gradient() {
        let members = 3;
        let device = crate::model::training_device();
        let (model, config, buffer) = saturating_ensemble(members, 4, &device);
        let mut rng = ChaCha8Rng::seed_from_u64(4);
        let sequences = buffer.sample(Window::length(config.history, 12), 4 * members, &mut rng);
        let sequences = partly_measured(sequences);
        let window = WindowValues::from_sequences(&sequences, config.history);
        let factor = TEST_FACTOR;
        let fused = Fused::new(&model).loss_and_gradient(&window, &factor);
        let mut ours = model.gradients(fused.clone());

        let tensors = Window::from_values(&window, &device);
        let loss = weighted_loss(model.rollout(&tensors), &tensors, &factor, members);
        let want = f64::from(loss.clone().into_scalar::<f32>());
        let mut theirs = GradientsParams::from_grads(loss.backward(), &model);
        let mut gradients = Vec::new();
        for (l, layer) in model.layers.iter().enumerate() {
            let (weight, bias) = layer.ids();
            for (name, id) in [("weight", weight), ("bias", bias)] {
                let have = values(ours.remove::<3>(id).unwrap());
                let tape = values(theirs.remove::<3>(id).unwrap());
                gradients.push((format!("layer {l} {name}"), have, tape));
            }
        }
        let saturated = assert_gradients_match(fused.loss, want, gradients);
        assert!(
            saturated > 0,
            "no clamp saturated: the cut-off went untested"
        );
    }
}
