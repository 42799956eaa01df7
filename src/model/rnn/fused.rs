//! The LSTM's training update written out by hand: [`RnnModel::rollout`] and the
//! gradient of the trainer's loss (backpropagation through time) on plain `f32` rows, one
//! matrix product per step each way and one per weight over every step at once, the
//! gates' activations in vectorised loops. Why: see [`crate::model::physics`]'s fused
//! pass; at batch 32 the tensor rollout's time is its ops' bookkeeping, not their
//! arithmetic. A test holds it to the tensor rollout's loss and autodiff gradient.

use burn::optim::GradientsParams;
use burn::tensor::{Tensor, TensorData};

use super::RnnModel;
use crate::model::kernel::{Layer, Op, matmul, sigmoid, tanh};
use crate::model::{ACTION, STATE, WindowValues};

/// A snapshot of an [`RnnModel`]'s weights, for one update.
#[derive(Debug, Clone)]
pub(in crate::model) struct Fused {
    init_hidden: Layer,
    init_state: Layer,
    cell: Layer,
    head: Layer,
    hidden: usize,
    mean: Vec<f32>,
    std: Vec<f32>,
}

/// The loss of one update and the gradient of each layer (weights, bias), in the order
/// init_hidden, init_state, cell, head.
#[derive(Debug, Clone)]
pub(in crate::model) struct Gradient {
    pub loss: f64,
    layers: [(Vec<f32>, Vec<f32>); 4],
}

impl Fused {
    pub fn new(model: &RnnModel) -> Self {
        Self {
            init_hidden: Layer::from_dense(&model.init_hidden),
            init_state: Layer::from_dense(&model.init_state),
            cell: Layer::from_dense(&model.cell),
            head: Layer::from_dense(&model.head),
            hidden: model.hidden,
            mean: model.scaling.mean.clone(),
            std: model.scaling.std.clone(),
        }
    }

    /// The loss `mean over rows and steps of sum_i ((x_i - target_i) factor_i)^2` on
    /// `window` and its gradient.
    pub fn loss_and_gradient(&self, window: &WindowValues, factor: &[f32; STATE]) -> Gradient {
        let (b, t_count, h) = (window.batch, window.horizon, self.hidden);
        let width = STATE + ACTION;
        let gates = 4 * h;
        // The cell's input row: the state, the action, the hidden state.
        let row = width + h;
        let inverse: Vec<f32> = self.std.iter().map(|s| 1.0 / s).collect();
        let normalise = |value: f32, i: usize| (value - self.mean[i]) * inverse[i];
        let past: Vec<f32> = window
            .past
            .iter()
            .enumerate()
            .map(|(k, &v)| normalise(v, k % width))
            .collect();
        // The initial hidden and cell state from the history.
        let mut z0 = vec![0.0; b * h];
        self.init_hidden.apply(&past, b, &mut z0);
        tanh(&mut z0);
        let mut initial = vec![0.0; b * 2 * h];
        self.init_state.apply(&z0, b, &mut initial);
        let mut hidden0: Vec<f32> = Vec::with_capacity(b * h);
        let mut cells = Vec::with_capacity((t_count + 1) * b * h);
        for r in 0..b {
            hidden0.extend_from_slice(&initial[r * 2 * h..r * 2 * h + h]);
            cells.extend_from_slice(&initial[r * 2 * h + h..(r + 1) * 2 * h]);
        }
        tanh(&mut hidden0);

        // Step-major: row r of step t is t * b + r.
        let mut inputs = vec![0.0; t_count * b * row];
        let mut activations = vec![0.0; t_count * b * gates];
        let mut cell_tanh = vec![0.0; t_count * b * h];
        let mut hiddens = vec![0.0; t_count * b * h];
        let mut grad_loss = vec![0.0; t_count * b * STATE];
        let mut state: Vec<f32> = window
            .start
            .iter()
            .enumerate()
            .map(|(k, &v)| normalise(v, k % STATE))
            .collect();
        let mut delta = vec![0.0; b * STATE];
        let mut loss = 0.0f64;
        let mean_weight = 1.0 / (b * t_count) as f32;
        for t in 0..t_count {
            let steps = t * b..(t + 1) * b;
            let input = &mut inputs[steps.start * row..steps.end * row];
            for r in 0..b {
                let into = &mut input[r * row..(r + 1) * row];
                into[..STATE].copy_from_slice(&state[r * STATE..(r + 1) * STATE]);
                let action = &window.actions[(r * t_count + t) * ACTION..][..ACTION];
                for (j, a) in action.iter().enumerate() {
                    into[STATE + j] = normalise(*a, STATE + j);
                }
                let previous = if t == 0 {
                    &hidden0[r * h..(r + 1) * h]
                } else {
                    &hiddens[((t - 1) * b + r) * h..][..h]
                };
                into[width..].copy_from_slice(previous);
            }
            let gate = &mut activations[steps.start * gates..steps.end * gates];
            self.cell.apply(input, b, gate);
            sigmoid(gate);
            let before = &cells[t * b * h..];
            let mut cell = vec![0.0; b * h];
            for r in 0..b {
                let g = &gate[r * gates..(r + 1) * gates];
                for k in 0..h {
                    let candidate = 2.0 * g[2 * h + k] - 1.0;
                    cell[r * h + k] = g[h + k] * before[r * h + k] + g[k] * candidate;
                }
            }
            cells.extend_from_slice(&cell);
            let squashed = &mut cell_tanh[steps.start * h..steps.end * h];
            squashed.copy_from_slice(&cell);
            tanh(squashed);
            let hidden = &mut hiddens[steps.start * h..steps.end * h];
            for r in 0..b {
                for k in 0..h {
                    hidden[r * h + k] = gate[r * gates + 3 * h + k] * squashed[r * h + k];
                }
            }
            self.head.apply(hidden, b, &mut delta);
            for r in 0..b {
                for i in 0..STATE {
                    let s = &mut state[r * STATE + i];
                    *s += delta[r * STATE + i];
                    let at = (r * t_count + t) * STATE + i;
                    let (target, weight) = (window.targets[at], window.weights[at]);
                    let error = (*s * self.std[i] + self.mean[i] - target) * factor[i];
                    loss += f64::from(weight * error * error);
                    grad_loss[(steps.start + r) * STATE + i] =
                        2.0 * weight * error * factor[i] * self.std[i] * mean_weight;
                }
            }
        }

        // Back through time.
        let mut grad_state = vec![0.0f32; b * STATE];
        let mut grad_hidden_next = vec![0.0f32; b * h];
        let mut grad_cell = vec![0.0f32; b * h];
        let mut grad_heads = vec![0.0f32; t_count * b * STATE];
        let mut grad_gates = vec![0.0f32; t_count * b * gates];
        let mut grad_hidden = vec![0.0f32; b * h];
        let mut grad_input = vec![0.0f32; b * row];
        for t in (0..t_count).rev() {
            let steps = t * b..(t + 1) * b;
            for (g, l) in grad_state
                .iter_mut()
                .zip(&grad_loss[steps.start * STATE..steps.end * STATE])
            {
                *g += l;
            }
            grad_heads[steps.start * STATE..steps.end * STATE].copy_from_slice(&grad_state);
            matmul(
                &mut grad_hidden,
                &grad_state,
                Op::N,
                &self.head.weight,
                Op::T,
                (b, STATE, h),
                false,
            );
            let gate = &activations[steps.start * gates..steps.end * gates];
            let squashed = &cell_tanh[steps.start * h..steps.end * h];
            let before = &cells[t * b * h..(t + 1) * b * h];
            let grad_gate = &mut grad_gates[steps.start * gates..steps.end * gates];
            for r in 0..b {
                let g = &gate[r * gates..(r + 1) * gates];
                let d = &mut grad_gate[r * gates..(r + 1) * gates];
                for k in 0..h {
                    let at = r * h + k;
                    let grad_h = grad_hidden[at] + grad_hidden_next[at];
                    let (input, forget, candidate, output) =
                        (g[k], g[h + k], 2.0 * g[2 * h + k] - 1.0, g[3 * h + k]);
                    let tc = squashed[at];
                    let grad_c = grad_cell[at] + grad_h * output * (1.0 - tc * tc);
                    let sig = |s: f32| s * (1.0 - s);
                    d[k] = grad_c * candidate * sig(input);
                    d[h + k] = grad_c * before[at] * sig(forget);
                    d[2 * h + k] = 2.0 * grad_c * input * sig(g[2 * h + k]);
                    d[3 * h + k] = grad_h * tc * sig(output);
                    grad_cell[at] = grad_c * forget;
                }
            }
            matmul(
                &mut grad_input,
                grad_gate,
                Op::N,
                &self.cell.weight,
                Op::T,
                (b, gates, row),
                false,
            );
            for r in 0..b {
                let g = &grad_input[r * row..(r + 1) * row];
                for i in 0..STATE {
                    grad_state[r * STATE + i] += g[i];
                }
                grad_hidden_next[r * h..(r + 1) * h].copy_from_slice(&g[width..]);
            }
        }
        // Into the initial state: hidden = tanh(first half), cell = second half.
        let mut grad_initial = vec![0.0f32; b * 2 * h];
        for r in 0..b {
            for k in 0..h {
                let at = r * h + k;
                let hid = hidden0[at];
                grad_initial[r * 2 * h + k] = grad_hidden_next[at] * (1.0 - hid * hid);
                grad_initial[r * 2 * h + h + k] = grad_cell[at];
            }
        }
        let mut grad_z0 = vec![0.0f32; b * h];
        matmul(
            &mut grad_z0,
            &grad_initial,
            Op::N,
            &self.init_state.weight,
            Op::T,
            (b, 2 * h, h),
            false,
        );
        for (g, z) in grad_z0.iter_mut().zip(&z0) {
            *g *= 1.0 - z * z;
        }
        Gradient {
            loss: loss * f64::from(mean_weight),
            layers: [
                self.init_hidden.gradient(&past, &grad_z0, b),
                self.init_state.gradient(&z0, &grad_initial, b),
                self.cell.gradient(&inputs, &grad_gates, t_count * b),
                self.head.gradient(&hiddens, &grad_heads, t_count * b),
            ],
        }
    }
}

impl RnnModel {
    /// The fused pass's `gradient` as an optimizer takes it.
    pub(in crate::model) fn gradients(&self, gradient: Gradient) -> GradientsParams {
        let device = crate::model::device();
        let mut grads = GradientsParams::new();
        let layers = [&self.init_hidden, &self.init_state, &self.cell, &self.head];
        for (layer, (weight, bias)) in layers.into_iter().zip(gradient.layers) {
            let (w, _) = layer.parts();
            let (weight_id, bias_id) = layer.ids();
            let outputs = bias.len();
            let weight = Tensor::<2>::from_data(TensorData::new(weight, w.dims()), &device);
            grads.register(weight_id, weight);
            let bias = Tensor::<1>::from_data(TensorData::new(bias, [outputs]), &device);
            grads.register(bias_id, bias);
        }
        grads
    }
}

#[cfg(test)]
mod tests {
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;

    use super::*;
    use crate::model::synthetic::synthetic_buffer;
    use crate::model::train::tests::{
        TEST_FACTOR, assert_gradients_match, partly_measured, values,
    };
    use crate::model::train::weighted_loss;
    use crate::model::{ModelConfig, ModelKind, Scaling, Window};

    #[test]
    fn the_fused_pass_is_the_tensor_rollout_s_loss_and_gradient() {
        let buffer = synthetic_buffer(800);
        let config = ModelConfig {
            hidden: 16,
            history: 4,
            ..ModelConfig::new(ModelKind::Rnn)
        };
        let scaling = Scaling::from_normaliser(buffer.normaliser());
        let device = crate::model::training_device();
        let mut rng = ChaCha8Rng::seed_from_u64(4);
        let model = RnnModel::new(&config, &scaling, &mut rng, &device);
        let sequences =
            partly_measured(buffer.sample(Window::length(config.history, 12), 6, &mut rng));
        let window = WindowValues::from_sequences(&sequences, config.history);
        let factor = TEST_FACTOR;
        let fused = Fused::new(&model).loss_and_gradient(&window, &factor);
        let mut ours = model.gradients(fused.clone());

        let tensors = Window::from_values(&window, &device);
        let loss = weighted_loss(model.rollout(&tensors), &tensors, &factor, 1);
        let want = f64::from(loss.clone().into_scalar::<f32>());
        let mut theirs = GradientsParams::from_grads(loss.backward(), &model);
        let layers = [
            &model.init_hidden,
            &model.init_state,
            &model.cell,
            &model.head,
        ];
        let mut gradients = Vec::new();
        for (l, layer) in layers.into_iter().enumerate() {
            let (weight, bias) = layer.ids();
            let weights = (
                values(ours.remove::<2>(weight).unwrap()),
                values(theirs.remove::<2>(weight).unwrap()),
            );
            gradients.push((format!("layer {l} weight"), weights.0, weights.1));
            let biases = (
                values(ours.remove::<1>(bias).unwrap()),
                values(theirs.remove::<1>(bias).unwrap()),
            );
            gradients.push((format!("layer {l} bias"), biases.0, biases.1));
        }
        assert_gradients_match(fused.loss, want, gradients);
    }
}
