//! The baseline world model (Mohajerin & Waslander 2018): an MLP initializer maps a short
//! history of (state, action) to the LSTM's initial hidden and cell state; the LSTM then
//! rolls forward on the actions and its own predictions.
//!
//! The LSTM cell is written out with its four gates in one matmul (burn's `Lstm` keeps
//! eight separate linears per step; at batch 32 the per-op cost dominates, so one wide
//! matmul is what makes the 10 ms update target reachable). It predicts the change of the
//! normalised state, so an untrained model starts as "nothing changes".

use burn::module::Module;
use burn::tensor::activation::sigmoid;
use burn::tensor::{Device, Tensor};
use rand_chacha::ChaCha8Rng;

use super::layers::Dense;

mod fused;
use super::{ACTION, ModelConfig, STATE, Scaling, Window};
pub(super) use fused::Fused;

#[derive(Module, Debug)]
pub struct RnnModel {
    init_hidden: Dense,
    init_state: Dense,
    cell: Dense,
    head: Dense,
    hidden: usize,
    history: usize,
    #[module(skip)]
    scaling: Scaling,
}

impl RnnModel {
    pub fn new(
        config: &ModelConfig,
        scaling: &Scaling,
        rng: &mut ChaCha8Rng,
        device: &Device,
    ) -> Self {
        let h = config.hidden;
        let width = STATE + ACTION;
        // Forget gates start open (bias 1), the usual LSTM initialisation.
        let mut gate_bias = vec![0.0; 4 * h];
        gate_bias[h..2 * h].fill(1.0);
        Self {
            init_hidden: Dense::new(config.history * width, h, 1.0, &[], rng, device),
            init_state: Dense::new(h, 2 * h, 1.0, &[], rng, device),
            cell: Dense::new(width + h, 4 * h, 1.0, &gate_bias, rng, device),
            head: Dense::new(h, STATE, 0.1, &[], rng, device),
            hidden: h,
            history: config.history,
            scaling: scaling.clone(),
        }
    }

    pub fn rollout(&self, window: &Window) -> Tensor<3> {
        let device = window.start.device();
        let (b, h) = (window.batch(), self.hidden);
        let mean = &self.scaling.mean;
        let inverse: Vec<f32> = self.scaling.std.iter().map(|s| 1.0 / s).collect();
        let row3 = |values: &[f32]| -> Tensor<3> { Scaling::row(values, &device).unsqueeze() };
        let past = ((window.history.clone() - row3(mean)) * row3(&inverse))
            .reshape([b, self.history * (STATE + ACTION)]);
        let initial = self
            .init_state
            .forward(self.init_hidden.forward(past).tanh());
        let mut hidden = initial.clone().narrow(1, 0, h).tanh();
        let mut cell = initial.narrow(1, h, h);
        let actions =
            ((window.actions.clone() - row3(&mean[STATE..])) * row3(&inverse[STATE..])).split(1, 1);
        let mut state = (window.start.clone() - Scaling::row(&mean[..STATE], &device))
            * Scaling::row(&inverse[..STATE], &device);
        let mut states = Vec::with_capacity(actions.len());
        // One sigmoid over the whole gate row: the candidate gate is read as 2 s - 1,
        // which is tanh(z / 2), an LSTM whose candidate pre-activations are scaled by one
        // half (the same function class). Per step that is one activation instead of
        // four; the cell's bias rides in the matmul on a column of ones. Every tensor op
        // costs a few microseconds of autodiff bookkeeping at this size, so ops per step
        // are what a training update's time is made of.
        let (weight, bias) = self.cell.parts();
        let weight = Tensor::cat(vec![weight, bias], 0);
        let one = Tensor::ones([b, 1], &device);
        for action in actions {
            let action: Tensor<2> = action.reshape([b, ACTION]);
            let gates = sigmoid(
                Tensor::cat(vec![state.clone(), action, hidden, one.clone()], 1)
                    .matmul(weight.clone()),
            );
            let input = gates.clone().narrow(1, 0, h);
            let forget = gates.clone().narrow(1, h, h);
            let candidate = gates.clone().narrow(1, 2 * h, h) * 2.0 - 1.0;
            let output = gates.narrow(1, 3 * h, h);
            cell = forget * cell + input * candidate;
            hidden = output * cell.clone().tanh();
            state = state + self.head.forward(hidden.clone());
            states.push(state.clone());
        }
        Tensor::stack::<3>(states, 1) * row3(&self.scaling.std[..STATE]) + row3(&mean[..STATE])
    }
}
