//! The one layer both models are built from, initialised from a seeded ChaCha stream so
//! that a model is the same on every machine and thread (burn's own initialisers draw from
//! a process-wide generator).

use burn::module::{Module, Param, ParamId};
use burn::tensor::{Device, Tensor, TensorData};
use rand::RngExt;
use rand_chacha::ChaCha8Rng;

/// `count` weights uniform in +-`gain`/sqrt(`inputs`), drawn in turn from `rng`.
fn uniform(count: usize, inputs: usize, gain: f64, rng: &mut ChaCha8Rng) -> Vec<f32> {
    let bound = gain / (inputs as f64).sqrt();
    (0..count)
        .map(|_| (bound * (2.0 * rng.random::<f64>() - 1.0)) as f32)
        .collect()
}

/// `y = x W + b`.
#[derive(Module, Debug)]
pub struct Dense {
    weight: Param<Tensor<2>>,
    bias: Param<Tensor<1>>,
}

impl Dense {
    /// Uniform in +-`gain`/sqrt(fan_in) (the LeCun/PyTorch default at gain 1), bias `bias`.
    pub fn new(
        inputs: usize,
        outputs: usize,
        gain: f64,
        bias: &[f32],
        rng: &mut ChaCha8Rng,
        device: &Device,
    ) -> Self {
        let weights = uniform(inputs * outputs, inputs, gain, rng);
        let bias: Vec<f32> = (0..outputs)
            .map(|i| bias.get(i).copied().unwrap_or(0.0))
            .collect();
        Self {
            weight: Param::from_tensor(Tensor::from_data(
                TensorData::new(weights, [inputs, outputs]),
                device,
            )),
            bias: Param::from_tensor(Tensor::from_data(TensorData::new(bias, [outputs]), device)),
        }
    }

    /// The weights `[in, out]` and bias `[1, out]`.
    pub fn parts(&self) -> (Tensor<2>, Tensor<2>) {
        (self.weight.val(), self.bias.val().unsqueeze())
    }

    /// The weights `[in * out]` row-major and the bias `[out]`, as numbers.
    pub fn values(&self) -> (Vec<f32>, Vec<f32>) {
        (
            super::numbers(self.weight.val()),
            super::numbers(self.bias.val()),
        )
    }

    /// The weights' and the bias's parameter ids (an optimizer's keys for their gradients).
    pub fn ids(&self) -> (ParamId, ParamId) {
        (self.weight.id, self.bias.id)
    }

    pub fn forward(&self, x: Tensor<2>) -> Tensor<2> {
        x.matmul(self.weight.val()) + self.bias.val().unsqueeze()
    }

    /// `self` moved toward `other` by `rate`: `(1 - rate) self + rate other`, outside any
    /// gradient (a slow copy of a network, updated by a moving average).
    pub fn toward(&self, other: &Self, rate: f64) -> Self {
        let mix =
            |mine: Tensor<2>, theirs: Tensor<2>| (mine * (1.0 - rate) + theirs * rate).detach();
        let (w, b) = (mix(self.weight.val(), other.weight.val()), {
            let b: Tensor<2> = self.bias.val().unsqueeze();
            mix(b, other.bias.val().unsqueeze())
        });
        Self {
            weight: Param::from_tensor(w),
            bias: Param::from_tensor(b.squeeze_dim(0)),
        }
    }
}

/// `N` independent layers applied as one: `y[m] = x[m] W[m] + b[m]` for each member `m` of
/// an ensemble, a batched matmul over `[N, B, in]` rather than `N` small ones.
#[derive(Module, Debug)]
pub struct EnsembleDense {
    /// `[N, in, out]`.
    weight: Param<Tensor<3>>,
    /// `[N, 1, out]`.
    bias: Param<Tensor<3>>,
}

impl EnsembleDense {
    /// `members` layers initialised as [`Dense::new`] would, one after another from `rng`
    /// (so a one-member ensemble is exactly the plain layer), each from its own draws.
    pub fn new(
        members: usize,
        inputs: usize,
        outputs: usize,
        gain: f64,
        rng: &mut ChaCha8Rng,
        device: &Device,
    ) -> Self {
        let weights = uniform(members * inputs * outputs, inputs, gain, rng);
        Self {
            weight: Param::from_tensor(Tensor::from_data(
                TensorData::new(weights, [members, inputs, outputs]),
                device,
            )),
            bias: Param::from_tensor(Tensor::zeros([members, 1, outputs], device)),
        }
    }

    /// The weights `[N, in, out]` and bias `[N, 1, out]`.
    pub fn parts(&self) -> (Tensor<3>, Tensor<3>) {
        (self.weight.val(), self.bias.val())
    }

    /// The weights' and the bias's parameter ids (an optimizer's keys for their gradients).
    pub fn ids(&self) -> (ParamId, ParamId) {
        (self.weight.id, self.bias.id)
    }
}
