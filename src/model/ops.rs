//! Operations of our own in burn's graph, forward and backward written out over the
//! numbers: two activations, SiLU (the policy's networks) and the clamp to `[-1, 1]` (the
//! physics model's residual layers), and row-wise operations ([`RowOp`]: the physics
//! ensemble's step of imagination).
//!
//! Why: burn composes these from its primitives. SiLU is `x * sigmoid(x)`, a libm `exp`
//! per element forward and another when autodiff recomputes the sigmoid backward, plus a
//! pass per product; the clamp is two masked fills forward and two comparisons and fills
//! backward; an ensemble's RK4 step is hundreds of ops on `[1024, k]` tensors, each a trip
//! through memory. In a policy update (1024 imagined starts, every step through the
//! actor, the critic and five residual networks) those trips were most of the time. Each
//! is a backend extension (`#[backend_extension]`) with its backward written out.

use burn::backend::autodiff::checkpoint::base::Checkpointer;
use burn::backend::autodiff::checkpoint::strategy::CheckpointStrategy;
use burn::backend::autodiff::grads::Gradients;
use burn::backend::autodiff::ops::{Backward, Ops, OpsKind, unary};
use burn::backend::{Autodiff, Backend, Dispatch, Flex, backend_extension, tensor::FloatTensor};
use burn::tensor::{Tensor, TensorData};

/// The operations, as the dispatch backend routes them.
#[backend_extension(Flex, Autodiff)]
pub trait Operations: Backend {
    /// `x * sigmoid(x)`.
    fn fused_silu(x: FloatTensor<Self>) -> FloatTensor<Self>;
    /// `x` held to `[-1, 1]`.
    fn unit_clamp(x: FloatTensor<Self>) -> FloatTensor<Self>;
    /// `op` on the rows of `x` `[rows, width]`.
    fn row_op(x: FloatTensor<Self>, op: Rows) -> FloatTensor<Self>;
}

/// An operation on the rows of a `[rows, width]` matrix whose forward and backward are
/// plain Rust.
pub trait RowOp: Send + Sync + std::fmt::Debug {
    /// Columns of the output.
    fn outputs(&self) -> usize;
    /// The output `[rows, outputs]` from the input `[rows, width]`, and what the backward
    /// pass will want of the forward one.
    fn forward(&self, input: &[f32], rows: usize) -> (Vec<f32>, Saved);
    /// The input's gradient `[rows, width]` from the output's `grad`.
    fn backward(&self, input: &[f32], rows: usize, saved: &Saved, grad: &[f32]) -> Vec<f32>;
}

/// What a [`RowOp`]'s forward pass keeps for its backward pass.
#[derive(Clone)]
pub struct Saved(pub std::sync::Arc<dyn std::any::Any + Send + Sync>);

impl std::fmt::Debug for Saved {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("Saved")
    }
}

/// A shared [`RowOp`], as the operation takes it.
pub type Rows = std::sync::Arc<dyn RowOp>;

/// The kernels on a backend's own tensors, forward and backward.
pub trait Kernels: Backend {
    /// `f(x, out)` element by element: `out` the result.
    fn map(x: FloatTensor<Self>, f: fn(&[f32], &mut [f32])) -> FloatTensor<Self>;
    /// `g(x, grad)` element by element, written over `grad`.
    fn map_backward(
        x: FloatTensor<Self>,
        grad: FloatTensor<Self>,
        g: fn(&[f32], &mut [f32]),
    ) -> FloatTensor<Self>;
    /// `op`'s forward on the rows of `x`.
    fn rows(x: FloatTensor<Self>, op: &Rows) -> (FloatTensor<Self>, Saved);
    /// `op`'s backward: the gradient of `x` from the output's.
    fn rows_backward(
        x: FloatTensor<Self>,
        grad: FloatTensor<Self>,
        op: &Rows,
        saved: &Saved,
    ) -> FloatTensor<Self>;
}

type FlexTensor = burn::backend::flex::FlexTensor;

/// `x` laid out from its first element, copied only where it is not.
fn contiguous(x: FlexTensor) -> FlexTensor {
    if x.as_slice::<f32>().is_some() {
        x
    } else {
        x.to_contiguous()
    }
}

impl Kernels for Flex {
    fn map(x: FloatTensor<Self>, f: fn(&[f32], &mut [f32])) -> FloatTensor<Self> {
        let x = contiguous(x);
        let input = x.as_slice::<f32>().expect("contiguous f32");
        let mut out = vec![0.0; input.len()];
        f(input, &mut out);
        FlexTensor::from_data(TensorData::new(out, x.layout().shape().clone()))
    }

    fn map_backward(
        x: FloatTensor<Self>,
        grad: FloatTensor<Self>,
        g: fn(&[f32], &mut [f32]),
    ) -> FloatTensor<Self> {
        let x = contiguous(x);
        let mut grad = contiguous(grad);
        let input = x.as_slice::<f32>().expect("contiguous f32");
        // The upstream gradient is usually this op's alone: written over where it lies.
        let unique = grad.layout().start_offset() == 0
            && grad.layout().num_elements() == input.len()
            && grad.try_storage_mut::<f32>().is_some();
        if unique {
            let values = grad.try_storage_mut::<f32>().expect("checked unique");
            g(input, &mut values[..input.len()]);
            grad
        } else {
            let mut values = grad.as_slice::<f32>().expect("contiguous f32").to_vec();
            g(input, &mut values);
            FlexTensor::from_data(TensorData::new(values, grad.layout().shape().clone()))
        }
    }

    fn rows(x: FloatTensor<Self>, op: &Rows) -> (FloatTensor<Self>, Saved) {
        let x = contiguous(x);
        let rows = x.layout().shape()[0];
        let (out, saved) = op.forward(x.as_slice::<f32>().expect("contiguous f32"), rows);
        let out = FlexTensor::from_data(TensorData::new(out, [rows, op.outputs()]));
        (out, saved)
    }

    fn rows_backward(
        x: FloatTensor<Self>,
        grad: FloatTensor<Self>,
        op: &Rows,
        saved: &Saved,
    ) -> FloatTensor<Self> {
        let (x, grad) = (contiguous(x), contiguous(grad));
        let shape = x.layout().shape().clone();
        let input = x.as_slice::<f32>().expect("contiguous f32");
        let grad = grad.as_slice::<f32>().expect("contiguous f32");
        let values = op.backward(input, shape[0], saved, grad);
        FlexTensor::from_data(TensorData::new(values, shape))
    }
}

impl Operations for Flex {
    fn fused_silu(x: FloatTensor<Self>) -> FloatTensor<Self> {
        Self::map(x, silu_values)
    }

    fn unit_clamp(x: FloatTensor<Self>) -> FloatTensor<Self> {
        Self::map(x, unit_clamp_values)
    }

    fn row_op(x: FloatTensor<Self>, op: Rows) -> FloatTensor<Self> {
        Self::rows(x, &op).0
    }
}

fn silu_values(x: &[f32], out: &mut [f32]) {
    super::kernel::silu(x, out);
}

fn silu_backward_values(x: &[f32], grad: &mut [f32]) {
    super::kernel::silu_backward(x, grad);
}

fn unit_clamp_values(x: &[f32], out: &mut [f32]) {
    for (o, x) in out.iter_mut().zip(x) {
        *o = x.clamp(-1.0, 1.0);
    }
}

fn unit_clamp_backward_values(x: &[f32], grad: &mut [f32]) {
    super::kernel::unit_clamp_backward(x, grad);
}

/// The backward step of an element-wise operation: the input is kept.
#[derive(Debug)]
struct ElementWise(fn(&[f32], &mut [f32]));

impl<B: Kernels> Backward<B, 1> for ElementWise {
    type State = FloatTensor<B>;

    fn backward(self, ops: Ops<Self::State, 1>, grads: &mut Gradients, _: &mut Checkpointer) {
        let input = ops.state;
        unary::<B, _>(ops.parents, ops.node, grads, |grad| {
            B::map_backward(input, grad, self.0)
        });
    }
}

/// `forward` recorded for autodiff, with `backward` as its gradient.
fn tracked<B: Kernels, C: CheckpointStrategy>(
    x: FloatTensor<Autodiff<B, C>>,
    forward: fn(&[f32], &mut [f32]),
    backward: fn(&[f32], &mut [f32]),
) -> FloatTensor<Autodiff<B, C>> {
    let (input, node) = x.into_parts();
    match ElementWise(backward)
        .prepare::<C>([node])
        .compute_bound()
        .stateful()
    {
        OpsKind::Tracked(prep) => {
            let output = B::map(input.clone(), forward);
            prep.finish(input, output)
        }
        OpsKind::UnTracked(prep) => prep.finish(B::map(input, forward)),
    }
}

impl<B: Kernels, C: CheckpointStrategy> Operations for Autodiff<B, C> {
    fn fused_silu(x: FloatTensor<Self>) -> FloatTensor<Self> {
        tracked::<B, C>(x, silu_values, silu_backward_values)
    }

    fn unit_clamp(x: FloatTensor<Self>) -> FloatTensor<Self> {
        tracked::<B, C>(x, unit_clamp_values, unit_clamp_backward_values)
    }

    fn row_op(x: FloatTensor<Self>, op: Rows) -> FloatTensor<Self> {
        let (input, node) = x.into_parts();
        match RowWise.prepare::<C>([node]).compute_bound().stateful() {
            OpsKind::Tracked(prep) => {
                let (output, saved) = B::rows(input.clone(), &op);
                prep.finish((input, op, saved), output)
            }
            OpsKind::UnTracked(prep) => prep.finish(B::rows(input, &op).0),
        }
    }
}

/// The backward step of a [`RowOp`]: the input, the operation and what its forward pass
/// saved are kept.
#[derive(Debug)]
struct RowWise;

impl<B: Kernels> Backward<B, 1> for RowWise {
    type State = (FloatTensor<B>, Rows, Saved);

    fn backward(self, ops: Ops<Self::State, 1>, grads: &mut Gradients, _: &mut Checkpointer) {
        let (input, op, saved) = ops.state;
        unary::<B, _>(ops.parents, ops.node, grads, |grad| {
            B::rows_backward(input, grad, &op, &saved)
        });
    }
}

/// SiLU, `x * sigmoid(x)`, in one pass each way.
pub fn silu<const D: usize>(x: Tensor<D>) -> Tensor<D> {
    Tensor::from_dispatch(<Dispatch as Operations>::fused_silu(x.into_dispatch()))
}

/// `op` on the rows of `x`, differentiable through `op`'s own backward.
pub fn row_op(x: Tensor<2>, op: &Rows) -> Tensor<2> {
    Tensor::from_dispatch(<Dispatch as Operations>::row_op(
        x.into_dispatch(),
        op.clone(),
    ))
}

/// `x.clamp(-1, 1)` in one pass each way.
pub fn unit_clamp<const D: usize>(x: Tensor<D>) -> Tensor<D> {
    Tensor::from_dispatch(<Dispatch as Operations>::unit_clamp(x.into_dispatch()))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn values<const D: usize>(t: Tensor<D>) -> Vec<f32> {
        t.into_data().try_to_vec::<f32>().unwrap()
    }

    /// Each op against burn's composition of it, value and gradient, on and off autodiff.
    #[test]
    fn the_fused_activations_are_burn_s() {
        let device = crate::model::training_device();
        let data: Vec<f32> = (0..300).map(|i| (i as f32 - 150.0) * 0.023).collect();
        let input = || Tensor::<2>::from_data(TensorData::new(data.clone(), [20, 15]), &device);
        type Op = fn(Tensor<2>) -> Tensor<2>;
        let pairs: [(&str, Op, Op); 2] = [
            ("silu", silu, burn::tensor::activation::silu),
            ("clamp", unit_clamp, |x| x.clamp(-1.0, 1.0)),
        ];
        let weights = Tensor::<2>::from_data(
            TensorData::new(
                (0..300)
                    .map(|i| 1.0 + 0.5 * (i as f32 * 0.7).sin())
                    .collect(),
                [20, 15],
            ),
            &device,
        );
        for (name, ours, theirs) in pairs {
            let (x, y) = (input().require_grad(), input().require_grad());
            let (a, b) = (ours(x.clone()), theirs(y.clone()));
            let (va, vb) = (values(a.clone()), values(b.clone()));
            let ga = (a * weights.clone()).sum().backward();
            let gb = (b * weights.clone()).sum().backward();
            let (ga, gb) = (values(x.grad(&ga).unwrap()), values(y.grad(&gb).unwrap()));
            for i in 0..300 {
                assert!(
                    (va[i] - vb[i]).abs() <= 1e-6,
                    "{name}({}): {} vs {}",
                    data[i],
                    va[i],
                    vb[i]
                );
                assert!(
                    (ga[i] - gb[i]).abs() <= 1e-5,
                    "{name}'({}): {} vs {}",
                    data[i],
                    ga[i],
                    gb[i]
                );
            }
            assert!(
                ga.contains(&0.0) == (name == "clamp"),
                "{name}: the cut-off"
            );
            let plain = ours(Tensor::from_data(
                TensorData::new(data.clone(), [20, 15]),
                &crate::model::device(),
            ));
            assert_eq!(values(plain), va, "{name} without autodiff");
        }
    }
}
