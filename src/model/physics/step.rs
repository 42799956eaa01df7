//! The ensemble's step of imagination as one operation in burn's graph
//! ([`crate::model::ops::RowOp`]): [`super::Imagination::step`]'s maths on plain rows,
//! forward and backward, the weights those of [`Fused`].
//!
//! A row is `[x (12) | action (4) | previous actions (4 each) | dt]`, its output
//! `[next state (12) | disagreement]`. The gradient flows to the state and to every
//! action (the policy's commands), not to the model's weights: imagination trains the
//! policy in a world model it holds fixed.

use super::fused::Fused;
use crate::model::kernel::{self, Op, matmul};
use crate::model::ops::{RowOp, Saved};
use crate::model::{ACTION, STATE};

/// What the square root of the disagreement is kept off zero by (as the tensor step).
const SPREAD_FLOOR: f32 = 1e-12;

#[derive(Debug)]
pub(super) struct ImaginationStep {
    pub fused: Fused,
}

/// The forward pass over a batch, kept for the backward pass.
struct Pass {
    /// Per member, per layer: the output before the activation `[rows, out]`.
    before: Vec<Vec<Vec<f32>>>,
    /// Per member: the residual, after the tanh `[rows, 6]`.
    residual: Vec<Vec<f32>>,
    mean: Vec<[f32; 6]>,
    disagreement: Vec<f32>,
    settled: Vec<[f32; 3]>,
    wrench: Vec<[f32; 6]>,
    /// The RK4 stages' states after the first, per row.
    stages: Vec<[[f32; STATE]; 3]>,
}

impl ImaginationStep {
    fn width(&self) -> usize {
        STATE + ACTION * (1 + self.fused.action_memory) + 1
    }

    fn state(row: &[f32]) -> [f32; STATE] {
        std::array::from_fn(|i| row[i])
    }

    /// Where a row's action of the period before lies: the newest remembered one, or the
    /// action itself where none is remembered (as the tensor step takes it).
    fn before_at(&self) -> usize {
        match self.fused.action_memory {
            0 => STATE,
            _ => STATE + ACTION,
        }
    }

    fn before<'a>(&self, row: &'a [f32]) -> &'a [f32] {
        &row[self.before_at()..self.before_at() + ACTION]
    }

    fn pass(&self, input: &[f32], rows: usize) -> Pass {
        let fused = &self.fused;
        let width = self.width();
        let raw = width - 1;
        let mut normalised = vec![0.0; rows * raw];
        let mut settled = Vec::with_capacity(rows);
        let mut prior = Vec::with_capacity(rows);
        for (r, row) in input.chunks_exact(width).enumerate() {
            let into = &mut normalised[r * raw..(r + 1) * raw];
            for (i, u) in into.iter_mut().enumerate() {
                *u = row[i] * fused.scale[i] - fused.offset[i];
            }
            let (wrench, s) = fused.physics.prior(
                &Self::state(row),
                &row[STATE..STATE + ACTION],
                self.before(row),
                row[raw],
            );
            prior.push(wrench);
            settled.push(s);
        }
        let n = fused.members.len();
        let (mut before, mut residual) = (Vec::new(), Vec::new());
        for layers in &fused.members {
            // The hidden layers' outputs, each the next layer's input.
            let mut hidden: Vec<Vec<f32>> = Vec::with_capacity(layers.len());
            let mut member_before = Vec::with_capacity(layers.len());
            for (l, layer) in layers.iter().enumerate() {
                let input = if l == 0 { &normalised } else { &hidden[l - 1] };
                let z = layer.forward(input, rows);
                let last = l + 1 == layers.len();
                let a: Vec<f32> = if last {
                    let mut a = z.clone();
                    kernel::tanh(&mut a);
                    a
                } else {
                    z.iter().map(|v| v.clamp(-1.0, 1.0)).collect()
                };
                member_before.push(z);
                if last {
                    residual.push(a);
                } else {
                    hidden.push(a);
                }
            }
            before.push(member_before);
        }
        let mut mean = vec![[0.0f32; 6]; rows];
        let mut disagreement = vec![0.0f32; rows];
        let mut wrench = Vec::with_capacity(rows);
        for r in 0..rows {
            for member in &residual {
                for i in 0..6 {
                    mean[r][i] += member[r * 6 + i] / n as f32;
                }
            }
            let mut variance = 0.0;
            for member in &residual {
                for i in 0..6 {
                    let d = member[r * 6 + i] - mean[r][i];
                    variance += d * d / n as f32;
                }
            }
            disagreement[r] = (variance / 6.0 + SPREAD_FLOOR).sqrt();
            wrench.push(std::array::from_fn(|i| {
                prior[r][i] + mean[r][i] * fused.bound[i]
            }));
        }
        Pass {
            before,
            residual,
            mean,
            disagreement,
            settled,
            wrench,
            stages: Vec::new(),
        }
    }
}

impl RowOp for ImaginationStep {
    fn outputs(&self) -> usize {
        STATE + 1
    }

    fn forward(&self, input: &[f32], rows: usize) -> (Vec<f32>, Saved) {
        let mut pass = self.pass(input, rows);
        let width = self.width();
        let mut out = Vec::with_capacity(rows * (STATE + 1));
        for (r, row) in input.chunks_exact(width).enumerate() {
            let mut stages = [[0.0; STATE]; 3];
            let next = self.fused.physics.rk4(
                &Self::state(row),
                &pass.wrench[r],
                row[width - 1],
                &mut stages,
            );
            out.extend_from_slice(&next);
            out.push(pass.disagreement[r]);
            pass.stages.push(stages);
        }
        (out, Saved(std::sync::Arc::new(pass)))
    }

    fn backward(&self, input: &[f32], rows: usize, saved: &Saved, grad: &[f32]) -> Vec<f32> {
        let fused = &self.fused;
        let pass: &Pass = saved.0.downcast_ref().expect("a step's own forward pass");
        let width = self.width();
        let n = fused.members.len();
        let mut grad_input = vec![0.0f32; rows * width];
        let mut grad_mean = vec![[0.0f32; 6]; rows];
        let mut grad_prior = vec![[0.0f32; 6]; rows];
        for (r, row) in input.chunks_exact(width).enumerate() {
            let x = Self::state(row);
            let dt = row[width - 1];
            let upstream: [f32; STATE] = std::array::from_fn(|i| grad[r * (STATE + 1) + i]);
            let mut grad_wrench = [0.0; 6];
            let grad_x = fused.physics.rk4_backward(
                &x,
                &pass.stages[r],
                &pass.wrench[r],
                dt,
                &upstream,
                &mut grad_wrench,
            );
            grad_input[r * width..r * width + STATE].copy_from_slice(&grad_x);
            grad_prior[r] = grad_wrench;
            grad_mean[r] = std::array::from_fn(|i| grad_wrench[i] * fused.bound[i]);
        }
        // Into each member's network, and from each back to the normalised input.
        let raw = width - 1;
        let mut grad_normalised = vec![0.0f32; rows * raw];
        // Two buffers, each layer's gradient in one from the other's, reused by every
        // member (allocating and zeroing them per layer was a tenth of the step).
        let widest = fused
            .members
            .iter()
            .flatten()
            .map(|layer| layer.inputs().max(layer.outputs()))
            .max()
            .unwrap_or(0);
        let (mut above, mut below) = (vec![0.0f32; rows * widest], vec![0.0f32; rows * widest]);
        for (m, layers) in fused.members.iter().enumerate() {
            let residual = &pass.residual[m];
            for (k, g) in above[..rows * 6].iter_mut().enumerate() {
                let (r, i) = (k / 6, k % 6);
                let d = pass.disagreement[r];
                let share = grad[r * (STATE + 1) + STATE] * (residual[k] - pass.mean[r][i])
                    / (6.0 * n as f32 * d);
                *g = (grad_mean[r][i] / n as f32 + share) * (1.0 - residual[k] * residual[k]);
            }
            for l in (0..layers.len()).rev() {
                let layer = &layers[l];
                let (inputs, outputs) = (layer.inputs(), layer.outputs());
                let grad_z = &above[..rows * outputs];
                let shape = (rows, outputs, inputs);
                let into = if l == 0 {
                    &mut grad_normalised[..]
                } else {
                    &mut below[..rows * inputs]
                };
                matmul(into, grad_z, Op::N, &layer.weight, Op::T, shape, l == 0);
                if l > 0 {
                    kernel::unit_clamp_backward(&pass.before[m][l - 1], into);
                    std::mem::swap(&mut above, &mut below);
                }
            }
        }
        for (r, row) in input.chunks_exact(width).enumerate() {
            let g = &mut grad_input[r * width..(r + 1) * width];
            for i in 0..raw {
                g[i] += grad_normalised[r * raw + i] * fused.scale[i];
            }
            let mut grad_x = Self::state(g);
            let (mut grad_action, mut grad_before) = ([0.0; ACTION], [0.0; ACTION]);
            fused.physics.prior_backward_with_action(
                &Self::state(row),
                &pass.settled[r],
                &grad_prior[r],
                &mut grad_x,
                &mut grad_action,
                &mut grad_before,
            );
            g[..STATE].copy_from_slice(&grad_x);
            let before = self.before_at();
            for j in 0..ACTION {
                g[STATE + j] += grad_action[j];
                g[before + j] += grad_before[j];
            }
        }
        grad_input
    }
}
