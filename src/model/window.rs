//! Rollout windows: stretches of the replay as a batch, in tensors ([`Window`]) and as
//! plain numbers ([`WindowValues`], for the passes written out by hand).

use burn::tensor::{Device, Tensor, TensorData};

use super::{ACTION, STATE};
use crate::replay::Sequence;

/// A batch of rollout windows: `history` steps, then `horizon` steps to predict.
#[derive(Debug, Clone)]
pub struct Window {
    /// States and actions before the start, raw `[B, H, 16]`.
    pub history: Tensor<3>,
    /// The true state the rollout starts from `[B, 12]`.
    pub start: Tensor<2>,
    /// Actions applied at each step `[B, T, 4]`.
    pub actions: Tensor<3>,
    /// Step lengths \[s] `[B, T, 1]`.
    pub dt: Tensor<3>,
    /// The true states after each step `[B, T, 12]`.
    pub targets: Tensor<3>,
    /// How much each target counts in a loss `[B, T, 12]` ([`WindowValues::weights`]).
    pub weights: Tensor<3>,
}

impl Window {
    /// Transitions a window of `history` + `horizon` steps needs.
    pub fn length(history: usize, horizon: usize) -> usize {
        history + horizon + 1
    }

    /// From sequences of [`Window::length`] transitions each.
    ///
    /// # Panics
    /// If `sequences` is empty or a sequence is shorter than `history + 2`.
    pub fn from_sequences(sequences: &[Sequence], history: usize, device: &Device) -> Self {
        Self::from_values(&WindowValues::from_sequences(sequences, history), device)
    }

    /// `values` as tensors on `device`.
    pub fn from_values(values: &WindowValues, device: &Device) -> Self {
        let WindowValues {
            batch: b,
            history,
            horizon: t,
            ..
        } = *values;
        let tensor3 = |data: &[f32], shape: [usize; 3]| {
            Tensor::from_data(TensorData::new(data.to_vec(), shape), device)
        };
        Self {
            history: tensor3(&values.past, [b, history, STATE + ACTION]),
            start: Tensor::from_data(TensorData::new(values.start.clone(), [b, STATE]), device),
            actions: tensor3(&values.actions, [b, t, ACTION]),
            dt: tensor3(&values.dt, [b, t, 1]),
            targets: tensor3(&values.targets, [b, t, STATE]),
            weights: tensor3(&values.weights, [b, t, STATE]),
        }
    }

    pub fn batch(&self) -> usize {
        self.start.dims()[0]
    }

    /// The same windows `n` times over, one block after another (each member of an
    /// ensemble flies every window).
    pub fn repeat(&self, n: usize) -> Self {
        fn times<const D: usize>(t: &Tensor<D>, n: usize) -> Tensor<D> {
            Tensor::cat(vec![t.clone(); n], 0)
        }
        Self {
            history: times(&self.history, n),
            start: times(&self.start, n),
            actions: times(&self.actions, n),
            dt: times(&self.dt, n),
            targets: times(&self.targets, n),
            weights: times(&self.weights, n),
        }
    }

    pub fn horizon(&self) -> usize {
        self.actions.dims()[1]
    }
}

/// A [`Window`]'s numbers, row-major in the same shapes, for the passes written out by
/// hand.
#[derive(Debug, Clone, PartialEq)]
pub struct WindowValues {
    pub batch: usize,
    pub history: usize,
    pub horizon: usize,
    /// `[B, H, 16]`.
    pub past: Vec<f32>,
    /// `[B, 12]`.
    pub start: Vec<f32>,
    /// `[B, T, 4]`.
    pub actions: Vec<f32>,
    /// `[B, T]`.
    pub dt: Vec<f32>,
    /// `[B, T, 12]`.
    pub targets: Vec<f32>,
    /// `[B, T, 12]`: 0 for a target that was interpolated, not measured
    /// ([`crate::replay::Transition::measured`]), and the same weight for every measured
    /// one, so that the weights average 1 (all 1 when everything was measured): a loss
    /// keeps its scale whatever share of a window a log measured.
    pub weights: Vec<f32>,
}

impl WindowValues {
    /// See [`Window::from_sequences`].
    ///
    /// # Panics
    /// As [`Window::from_sequences`].
    pub fn from_sequences(sequences: &[Sequence], history: usize) -> Self {
        let b = sequences.len();
        let t = sequences[0].len() - history - 1;
        let mut past = Vec::with_capacity(b * history * (STATE + ACTION));
        let (mut start, mut actions, mut dt, mut targets) = (vec![], vec![], vec![], vec![]);
        let mut weights = Vec::with_capacity(b * t * STATE);
        for s in sequences {
            assert_eq!(
                s.len(),
                history + t + 1,
                "windows of one batch have one length"
            );
            for x in &s[..history] {
                past.extend(x.state.iter().chain(&x.action).map(|&v| v as f32));
            }
            start.extend(s[history].state.iter().map(|&v| v as f32));
            for k in history..history + t {
                actions.extend(s[k].action.iter().map(|&v| v as f32));
                dt.push(s[k].dt_s as f32);
                targets.extend(s[k + 1].state.iter().map(|&v| v as f32));
                let measured = s[k + 1].measured;
                weights.extend((0..STATE).map(|i| f32::from(u8::from(measured.component(i)))));
            }
        }
        let counted = weights.iter().sum::<f32>();
        if counted > 0.0 {
            let scale = weights.len() as f32 / counted;
            weights.iter_mut().for_each(|w| *w *= scale);
        }
        Self {
            batch: b,
            history,
            horizon: t,
            past,
            start,
            actions,
            dt,
            targets,
            weights,
        }
    }
}
