//! The actor and the critic: small MLPs (SiLU, as DreamerV3's), the actor's head a bounded
//! normal over the four outputs in `[-1, 1]` (mean tanh-squashed, standard deviation in
//! `[0.1, 1]`, DreamerV3's), and the actor as plain `f64` for the control loop.

use burn::module::Module;
use burn::optim::GradientsParams;
use burn::tensor::activation::sigmoid;
use burn::tensor::{Device, Tensor, TensorData};
use rand_chacha::ChaCha8Rng;

use super::task::{ActionScale, OBSERVATION};
use crate::model::ACTION;
use crate::model::kernel::Layer;
use crate::model::layers::Dense;
use crate::model::ops::{silu, unit_clamp};

/// The bounds of the actor's standard deviation (DreamerV3's `minstd`, `maxstd`).
pub(super) const MIN_STD: f64 = 0.1;
pub(super) const MAX_STD: f64 = 1.0;
/// What the standard deviation's output is shifted by before its sigmoid: an untrained
/// actor's spread starts near the top of its range.
pub(super) const STD_SHIFT: f64 = 2.0;
/// A unit normal's entropy, `ln(2 pi e) / 2` nats; a normal of spread `s` has `ln s` more.
const NORMAL_ENTROPY: f64 = 1.418_938_533_204_672_7;

/// `hidden` layers of `width` with SiLU, then a linear head of `outputs`.
#[derive(Module, Debug)]
pub struct Mlp {
    layers: Vec<Dense>,
}

impl Mlp {
    fn new(
        inputs: usize,
        width: usize,
        hidden: usize,
        outputs: usize,
        head_gain: f64,
        rng: &mut ChaCha8Rng,
        device: &Device,
    ) -> Self {
        let mut layers = Vec::with_capacity(hidden + 1);
        let mut from = inputs;
        for _ in 0..hidden {
            layers.push(Dense::new(from, width, 1.0, &[], rng, device));
            from = width;
        }
        layers.push(Dense::new(from, outputs, head_gain, &[], rng, device));
        Self { layers }
    }

    fn forward(&self, x: Tensor<2>) -> Tensor<2> {
        let last = self.layers.len() - 1;
        self.layers.iter().enumerate().fold(x, |h, (i, layer)| {
            let y = layer.forward(h);
            if i == last { y } else { silu(y) }
        })
    }

    /// Each layer's weights `[in][out]` row-major and bias, as numbers.
    fn values(&self) -> Vec<(Vec<f64>, Vec<f64>)> {
        let numbers = |t: Tensor<2>| -> Vec<f64> {
            crate::model::numbers(t)
                .into_iter()
                .map(f64::from)
                .collect()
        };
        self.layers
            .iter()
            .map(|layer| {
                let (w, b) = layer.parts();
                (numbers(w), numbers(b))
            })
            .collect()
    }

    /// The layers as numbers, for the update written out by hand.
    pub(super) fn kernel(&self) -> Vec<Layer> {
        self.layers.iter().map(Layer::from_dense).collect()
    }

    /// Each layer's weight and bias gradient (as [`Layer`] holds them), keyed for an
    /// optimizer.
    pub(super) fn gradients(&self, layers: Vec<(Vec<f32>, Vec<f32>)>) -> GradientsParams {
        let device = crate::model::device();
        let mut grads = GradientsParams::new();
        for (layer, (weight, bias)) in self.layers.iter().zip(layers) {
            let (weight_id, bias_id) = layer.ids();
            let outputs = bias.len();
            let shape = [weight.len() / outputs.max(1), outputs];
            grads.register(
                weight_id,
                Tensor::<2>::from_data(TensorData::new(weight, shape), &device),
            );
            grads.register(
                bias_id,
                Tensor::<1>::from_data(TensorData::new(bias, [outputs]), &device),
            );
        }
        grads
    }

    /// Each layer's weight and bias parameter ids.
    #[cfg(test)]
    pub(super) fn ids(&self) -> Vec<(burn::module::ParamId, burn::module::ParamId)> {
        self.layers.iter().map(Dense::ids).collect()
    }

    /// `self` moved toward `other` by `rate` (an exponential moving average of weights).
    fn toward(self, other: &Self, rate: f64) -> Self {
        Self {
            layers: self
                .layers
                .into_iter()
                .zip(&other.layers)
                .map(|(mine, theirs)| mine.toward(theirs, rate))
                .collect(),
        }
    }
}

/// The actor's distribution over the outputs for a batch of observations.
#[derive(Debug, Clone)]
pub struct Bounded {
    /// `[B, 4]`, in `(-1, 1)`.
    pub mean: Tensor<2>,
    /// `[B, 4]`, in `[0.1, 1]`.
    pub std: Tensor<2>,
    /// The mean before the tanh `[B, 4]` (what the flight judges saturation by).
    pub raw: Tensor<2>,
}

impl Bounded {
    /// A sample `mean + std * noise`, clipped to `[-1, 1]` (reparameterised: the gradient
    /// reaches the mean and the spread).
    pub fn sample(&self, noise: Tensor<2>) -> Tensor<2> {
        unit_clamp(self.mean.clone() + self.std.clone() * noise)
    }

    /// How far the mean presses past `from` before the tanh, squared and summed over the
    /// outputs `[B, 1]`: zero inside, and a gradient that pulls a saturated mean back,
    /// where the tanh's own has vanished.
    pub fn pressing(&self, from: f64) -> Tensor<2> {
        (self.raw.clone().abs() - from)
            .clamp_min(0.0)
            .square()
            .sum_dim(1)
    }

    /// The normal's entropy summed over the outputs `[B, 1]` (nats).
    pub fn entropy(&self) -> Tensor<2> {
        (self.std.clone().log() + NORMAL_ENTROPY).sum_dim(1)
    }
}

#[derive(Module, Debug)]
pub struct Actor {
    net: Mlp,
}

impl Actor {
    /// Weights from `rng`; the head starts small (DreamerV3 zero-initialises its output
    /// layers), so an untrained actor asks for little.
    pub fn new(width: usize, hidden: usize, rng: &mut ChaCha8Rng, device: &Device) -> Self {
        Self {
            net: Mlp::new(OBSERVATION, width, hidden, 2 * ACTION, 0.01, rng, device),
        }
    }

    pub fn forward(&self, observation: Tensor<2>) -> Bounded {
        let out = self.net.forward(observation);
        let raw = out.clone().narrow(1, 0, ACTION);
        let mean = raw.clone().tanh();
        let std =
            sigmoid(out.narrow(1, ACTION, ACTION) + STD_SHIFT) * (MAX_STD - MIN_STD) + MIN_STD;
        Bounded { mean, std, raw }
    }

    /// The network, for the update written out by hand.
    pub(super) fn net(&self) -> &Mlp {
        &self.net
    }

    /// The actor as numbers, for the control loop, its outputs scaled by `scale`.
    pub fn snapshot(&self, scale: ActionScale) -> ActorSnapshot {
        ActorSnapshot {
            layers: self.net.values(),
            scale,
        }
    }
}

/// The actor's distribution over one row's outputs, from its head's eight numbers (as
/// [`Actor::forward`] reads it), for the update written out by hand.
pub(super) struct Head {
    raw: [f32; ACTION],
    /// The spread's sigmoid, before it is scaled into `[MIN_STD, MAX_STD]`.
    spread: [f32; ACTION],
    std: [f32; ACTION],
}

/// What a drawn sample costs beside the returns: its entropy (nats, summed over the
/// outputs) and the raw means, for the saturation's cost.
pub(super) struct Drawn {
    pub entropy: f64,
    raw: [f32; ACTION],
}

impl Drawn {
    /// How far the means press past `from`, squared and summed.
    pub(super) fn pressing(&self, from: f32) -> f64 {
        self.raw
            .iter()
            .map(|r| f64::from((r.abs() - from).max(0.0).powi(2)))
            .sum()
    }
}

/// The weights of the entropy's and the saturation's terms in the actor's loss, per row
/// and step, and where the saturation's begins.
pub(super) struct Weights {
    pub entropy: f32,
    pub pressing: f32,
    pub from: f32,
}

const STD_SPAN: f32 = (MAX_STD - MIN_STD) as f32;

impl Head {
    pub(super) fn of(head: &[f32]) -> Self {
        let spread: [f32; ACTION] =
            std::array::from_fn(|k| 1.0 / (1.0 + (-(head[ACTION + k] + STD_SHIFT as f32)).exp()));
        Self {
            raw: std::array::from_fn(|k| head[k]),
            spread,
            std: spread.map(|s| s * STD_SPAN + MIN_STD as f32),
        }
    }

    /// `mean + std * noise` into `sample` (before its clamp to `[-1, 1]`).
    pub(super) fn sample(&self, noise: &[f32], sample: &mut [f32]) -> Drawn {
        let mut entropy = 0.0;
        for k in 0..ACTION {
            sample[k] = self.raw[k].tanh() + self.std[k] * noise[k];
            entropy += f64::from(self.std[k].ln() + NORMAL_ENTROPY as f32);
        }
        Drawn {
            entropy,
            raw: self.raw,
        }
    }

    /// The gradient of the head's eight numbers into `into`, from the gradient of the
    /// clamped outputs `grad` (none passes where `sample` was clamped) and the loss's
    /// entropy and saturation terms.
    pub(super) fn backward(
        &self,
        sample: &[f32],
        noise: &[f32],
        grad: &[f32],
        weights: Weights,
        into: &mut [f32],
    ) {
        for k in 0..ACTION {
            let inside = (-1.0..=1.0).contains(&sample[k]);
            let g_sample = if inside { grad[k] } else { 0.0 };
            let raw = self.raw[k];
            let mean = raw.tanh();
            let pressing = (raw.abs() - weights.from).max(0.0) * raw.signum();
            into[k] = g_sample * (1.0 - mean * mean) + 2.0 * weights.pressing * pressing;
            let g_std = g_sample * noise[k] - weights.entropy / self.std[k];
            into[ACTION + k] = g_std * STD_SPAN * self.spread[k] * (1.0 - self.spread[k]);
        }
    }
}

#[derive(Module, Debug)]
pub struct Critic {
    net: Mlp,
}

impl Critic {
    pub fn new(width: usize, hidden: usize, rng: &mut ChaCha8Rng, device: &Device) -> Self {
        Self {
            net: Mlp::new(OBSERVATION, width, hidden, 1, 0.01, rng, device),
        }
    }

    /// Values `[B, 1]`.
    pub fn forward(&self, observation: Tensor<2>) -> Tensor<2> {
        self.net.forward(observation)
    }

    /// The network, for the update written out by hand.
    pub(super) fn net(&self) -> &Mlp {
        &self.net
    }

    /// `self` (a slow copy) moved toward `fast` by `rate`.
    pub fn toward(self, fast: &Self, rate: f64) -> Self {
        Self {
            net: self.net.toward(&fast.net, rate),
        }
    }
}

/// The actor's mean in plain `f64`: what the flight asks each control period (a handful
/// of microseconds, where burn's per-op bookkeeping would cost more than the arithmetic).
#[derive(Debug, Clone, PartialEq)]
pub struct ActorSnapshot {
    layers: Vec<(Vec<f64>, Vec<f64>)>,
    /// What its outputs mean as commands.
    pub scale: ActionScale,
}

/// What the actor says for one observation.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Act {
    /// The mean outputs in `(-1, 1)`.
    pub outputs: [f64; ACTION],
    /// Before the tanh: how hard the actor pushes against each bound.
    pub raw: [f64; ACTION],
}

impl ActorSnapshot {
    /// An actor that says `raw` (before the tanh) whatever it sees: a test's stand-in for
    /// one that diverged or saturates.
    #[cfg(test)]
    pub(crate) fn constant(raw: [f64; ACTION], scale: ActionScale) -> Self {
        Self {
            layers: vec![(vec![0.0; OBSERVATION * ACTION], raw.to_vec())],
            scale,
        }
    }

    pub fn act(&self, observation: &[f64; OBSERVATION]) -> Act {
        let mut h: Vec<f64> = observation.to_vec();
        let last = self.layers.len() - 1;
        for (i, (weight, bias)) in self.layers.iter().enumerate() {
            let width = bias.len();
            let mut next = bias.clone();
            for (k, x) in h.iter().enumerate() {
                for (o, w) in next.iter_mut().zip(&weight[k * width..(k + 1) * width]) {
                    *o += x * w;
                }
            }
            if i != last {
                for v in &mut next {
                    *v /= 1.0 + (-*v).exp();
                }
            }
            h = next;
        }
        let raw: [f64; ACTION] = std::array::from_fn(|k| h.get(k).copied().unwrap_or(f64::NAN));
        Act {
            outputs: raw.map(f64::tanh),
            raw,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    #[test]
    fn the_normal_entropy_is_its_formula() {
        let formula = 0.5 * (2.0 * std::f64::consts::PI * std::f64::consts::E).ln();
        assert!((NORMAL_ENTROPY - formula).abs() < 1e-15);
    }

    #[test]
    fn pressing_is_zero_inside_and_the_squared_excess_outside() {
        let device = crate::model::device();
        let row = |v: [f32; ACTION]| {
            Tensor::<2>::from_data(TensorData::new(v.to_vec(), [1, ACTION]), &device)
        };
        let raw = row([0.0, 2.4, -3.0, 4.5]);
        let bounded = Bounded {
            mean: raw.clone().tanh(),
            std: row([0.5; ACTION]),
            raw,
        };
        let pressing = bounded.pressing(2.5).into_scalar::<f32>();
        assert!((pressing - (0.25 + 4.0)).abs() < 1e-5, "{pressing}");
        assert_eq!(bounded.pressing(5.0).into_scalar::<f32>(), 0.0);
    }

    #[test]
    fn the_snapshot_is_the_actor_s_mean() {
        let device = crate::model::device();
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        let actor = Actor::new(32, 2, &mut rng, &device);
        let observation: [f64; OBSERVATION] = std::array::from_fn(|i| (i as f64 * 0.37).sin());
        let tensor = Tensor::<2>::from_data(
            TensorData::new(observation.map(|v| v as f32).to_vec(), [1, OBSERVATION]),
            &device,
        );
        let Bounded { mean, std, .. } = actor.forward(tensor);
        let mean = mean.into_data().try_to_vec::<f32>().unwrap();
        let std = std.into_data().try_to_vec::<f32>().unwrap();
        let scale = ActionScale::ROUND;
        let act = actor.snapshot(scale).act(&observation);
        for k in 0..ACTION {
            assert!((act.outputs[k] - f64::from(mean[k])).abs() < 1e-5);
            assert!((MIN_STD..=MAX_STD).contains(&f64::from(std[k])));
        }
    }
}
