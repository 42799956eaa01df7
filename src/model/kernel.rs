//! Row-major `f32` matrix products on one core, for the passes written out by hand
//! ([`super::physics`]'s fused training rollout): the `gemm` crate that burn's CPU
//! backend multiplies with, called directly, without a tensor's per-op bookkeeping.

/// How an operand is read: as stored, or transposed.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Op {
    /// As stored.
    N,
    /// Transposed.
    T,
}

/// `c = op(a) op(b)`, or `c += op(a) op(b)` when `accumulate`; `op(a)` is `m x k`,
/// `op(b)` is `k x n`, `c` is `m x n`, every matrix stored row-major (a transposed operand
/// is stored as its transpose: `a` as `k x m` under [`Op::T`]).
///
/// # Panics
/// If a slice's length is not its matrix's size.
#[allow(clippy::too_many_arguments)]
pub fn matmul(
    c: &mut [f32],
    a: &[f32],
    op_a: Op,
    b: &[f32],
    op_b: Op,
    (m, k, n): (usize, usize, usize),
    accumulate: bool,
) {
    assert_eq!(c.len(), m * n, "c is {m} x {n}");
    assert_eq!(a.len(), m * k, "a is {m} x {k}");
    assert_eq!(b.len(), k * n, "b is {k} x {n}");
    if m == 0 || n == 0 {
        return;
    }
    if k == 0 {
        if !accumulate {
            c.fill(0.0);
        }
        return;
    }
    // Row and column strides of op(a) and op(b) in their storage.
    let (a_rs, a_cs) = match op_a {
        Op::N => (k, 1),
        Op::T => (1, m),
    };
    let (b_rs, b_cs) = match op_b {
        Op::N => (n, 1),
        Op::T => (1, k),
    };
    let stride = |s: usize| isize::try_from(s).expect("a matrix fits in memory");
    // SAFETY: the lengths asserted above are the matrices' sizes, so every element that
    // the strides address lies inside its slice; `c` is borrowed mutably and `a`, `b`
    // shared, so the destination overlaps neither operand.
    unsafe {
        gemm::gemm(
            m,
            n,
            k,
            c.as_mut_ptr(),
            1,
            stride(n),
            accumulate,
            a.as_ptr(),
            stride(a_cs),
            stride(a_rs),
            b.as_ptr(),
            stride(b_cs),
            stride(b_rs),
            1.0,
            1.0,
            false,
            false,
            false,
            gemm::Parallelism::None,
        );
    }
}

/// One layer's numbers: weights row-major `[in][out]`, bias `[out]`.
#[derive(Debug, Clone)]
pub struct Layer {
    pub weight: Vec<f32>,
    pub bias: Vec<f32>,
}

impl Layer {
    pub fn from_dense(dense: &super::layers::Dense) -> Self {
        let (weight, bias) = dense.values();
        Self { weight, bias }
    }

    pub fn outputs(&self) -> usize {
        self.bias.len()
    }

    pub fn inputs(&self) -> usize {
        self.weight.len() / self.bias.len()
    }

    /// `input W + b` for `rows` rows, in a new buffer (written once, not zeroed first).
    pub fn forward(&self, input: &[f32], rows: usize) -> Vec<f32> {
        let mut out = Vec::with_capacity(rows * self.outputs());
        for _ in 0..rows {
            out.extend_from_slice(&self.bias);
        }
        let shape = (rows, self.inputs(), self.outputs());
        matmul(&mut out, input, Op::N, &self.weight, Op::N, shape, true);
        out
    }

    /// `out = input W + b` for `rows` rows.
    pub fn apply(&self, input: &[f32], rows: usize, out: &mut [f32]) {
        for chunk in out.chunks_exact_mut(self.outputs()) {
            chunk.copy_from_slice(&self.bias);
        }
        let shape = (rows, self.inputs(), self.outputs());
        matmul(out, input, Op::N, &self.weight, Op::N, shape, true);
    }

    /// The gradient of the weights and bias from the layer's inputs and the gradient of
    /// its outputs, every row at once.
    pub fn gradient(&self, input: &[f32], grad: &[f32], rows: usize) -> (Vec<f32>, Vec<f32>) {
        let (inputs, outputs) = (self.inputs(), self.outputs());
        let mut weight = vec![0.0; inputs * outputs];
        matmul(
            &mut weight,
            input,
            Op::T,
            grad,
            Op::N,
            (inputs, rows, outputs),
            false,
        );
        let mut bias = vec![0.0; outputs];
        for row in grad.chunks_exact(outputs) {
            for (b, g) in bias.iter_mut().zip(row) {
                *b += g;
            }
        }
        (weight, bias)
    }
}

/// `e^x` without a libm call, so that a loop of them vectorises: `2^n e^r` with `n` the
/// nearest integer to `x / ln 2` and `e^r`, `|r| <= ln 2 / 2`, by its degree-6 Taylor
/// polynomial (relative error below 3e-7, a few ulps). `x` is held to `[-87, 88]`, where
/// the result is a normal `f32`.
#[inline(always)]
fn exp(x: f32) -> f32 {
    // Adding and taking away 1.5 * 2^23 rounds to the nearest integer.
    const ROUND: f32 = 12_582_912.0;
    const LN2_HI: f32 = 0.693_145_75;
    const LN2_LO: f32 = 1.428_606_8e-6;
    let x = x.clamp(-87.0, 88.0);
    let shifted = x * std::f32::consts::LOG2_E + ROUND;
    let n = shifted - ROUND;
    let r = x - n * LN2_HI - n * LN2_LO;
    let p = 1.0
        + r * (1.0
            + r * (0.5
                + r * (1.0 / 6.0 + r * (1.0 / 24.0 + r * (1.0 / 120.0 + r * (1.0 / 720.0))))));
    // `n` is in [-126, 127]: a normal power of two, built from its exponent bits. It is
    // read off `shifted`'s mantissa, an integer subtraction (a float-to-int cast does
    // not vectorise: Rust's saturates, lane by lane).
    let n = shifted.to_bits().wrapping_sub(ROUND.to_bits());
    p * f32::from_bits(n.wrapping_add(127) << 23)
}

/// Defines `pub fn $name` running `$body` compiled for AVX2 and FMA where the CPU has
/// them (8 lanes and fused multiply-adds), as written elsewhere: a portable binary's loops
/// otherwise vectorise for SSE2 only.
macro_rules! with_avx2 {
    ($(#[$doc:meta])* $name:ident ($($arg:ident: $ty:ty),*) $body:block) => {
        $(#[$doc])*
        pub fn $name($($arg: $ty),*) {
            #[inline(always)]
            fn portable($($arg: $ty),*) $body
            #[cfg(target_arch = "x86_64")]
            {
                #[target_feature(enable = "avx2,fma")]
                fn wide($($arg: $ty),*) {
                    portable($($arg),*)
                }
                if std::arch::is_x86_feature_detected!("avx2")
                    && std::arch::is_x86_feature_detected!("fma")
                {
                    // SAFETY: the CPU has both features, checked just above.
                    return unsafe { wide($($arg),*) };
                }
            }
            portable($($arg),*)
        }
    };
}

with_avx2!(
    /// The logistic function of every element, in place.
    sigmoid(values: &mut [f32]) {
        for v in values {
            *v = 1.0 / (1.0 + exp(-*v));
        }
    }
);

with_avx2!(
    /// `tanh` of every element, in place (as `2 sigmoid(2 x) - 1`).
    tanh(values: &mut [f32]) {
        for v in values {
            *v = 2.0 / (1.0 + exp(-2.0 * *v)) - 1.0;
        }
    }
);

with_avx2!(
    /// SiLU, `x sigmoid(x)`, of every element of `x` into `out`.
    silu(x: &[f32], out: &mut [f32]) {
        for (o, x) in out.iter_mut().zip(x) {
            *o = x / (1.0 + exp(-x));
        }
    }
);

with_avx2!(
    /// SiLU, `x sigmoid(x)`, of every element of `x`, appended to `out` (a buffer written
    /// once, not zeroed first).
    silu_into(x: &[f32], out: &mut Vec<f32>) {
        out.extend(x.iter().map(|x| x / (1.0 + exp(-x))));
    }
);

with_avx2!(
    /// SiLU's derivative at `x`, `s (1 + x (1 - s))` with `s` the sigmoid, times `grad`.
    silu_backward(x: &[f32], grad: &mut [f32]) {
        for (g, x) in grad.iter_mut().zip(x) {
            let s = 1.0 / (1.0 + exp(-x));
            *g *= s * (1.0 + x * (1.0 - s));
        }
    }
);

with_avx2!(
    /// The clamp to `[-1, 1]` backward: `grad` kept where `x` lay inside the bounds, ends
    /// included (as burn's own clamp), and zeroed elsewhere, a NaN `x` included.
    unit_clamp_backward(x: &[f32], grad: &mut [f32]) {
        for (g, x) in grad.iter_mut().zip(x) {
            // A select, not a branch: the loop vectorises.
            *g = if x.abs() <= 1.0 { *g } else { 0.0 };
        }
    }
);

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_activations_are_libm_s_to_a_few_ulps() {
        let xs: Vec<f32> = (-4000..=4000).map(|i| i as f32 * 0.01).collect();
        let mut s = xs.clone();
        sigmoid(&mut s);
        let mut t = xs.clone();
        tanh(&mut t);
        let (mut silu_out, mut appended) = (vec![0.0; xs.len()], Vec::new());
        silu(&xs, &mut silu_out);
        silu_into(&xs, &mut appended);
        assert_eq!(silu_out, appended, "both SiLUs are one function");
        for (i, &x) in xs.iter().enumerate() {
            let (want_s, want_t) = (1.0 / (1.0 + (-f64::from(x)).exp()), f64::from(x).tanh());
            assert!(
                (f64::from(s[i]) - want_s).abs() <= 3e-7,
                "sigmoid({x}): {} vs {want_s}",
                s[i]
            );
            assert!(
                (f64::from(t[i]) - want_t).abs() <= 5e-7,
                "tanh({x}): {} vs {want_t}",
                t[i]
            );
        }
        for x in [-1e4f32, -100.0, -88.5, 88.5, 100.0, 1e4] {
            let want = 1.0 / (1.0 + (-f64::from(x)).exp());
            let mut v = [x];
            sigmoid(&mut v);
            assert!(
                (f64::from(v[0]) - want).abs() <= 1e-7,
                "sigmoid({x}) = {}",
                v[0]
            );
        }
        for x in [-80.0f32, -10.0, -0.3, 0.0, 0.2, 1.0, 10.0, 80.0] {
            let want = f64::from(x).exp();
            let rel = (f64::from(exp(x)) - want).abs() / want;
            assert!(rel <= 3e-7, "exp({x}): relative error {rel}");
        }
    }

    /// The product the definition gives, element by element.
    fn reference(
        a: &[f32],
        op_a: Op,
        b: &[f32],
        op_b: Op,
        (m, k, n): (usize, usize, usize),
    ) -> Vec<f32> {
        let at = |i: usize, p: usize| match op_a {
            Op::N => a[i * k + p],
            Op::T => a[p * m + i],
        };
        let bt = |p: usize, j: usize| match op_b {
            Op::N => b[p * n + j],
            Op::T => b[j * k + p],
        };
        (0..m * n)
            .map(|e| (0..k).map(|p| at(e / n, p) * bt(p, e % n)).sum())
            .collect()
    }

    #[test]
    fn every_transpose_and_accumulation_is_the_definition() {
        let (m, k, n) = (5, 7, 3);
        let a: Vec<f32> = (0..m * k).map(|i| (i as f32 * 0.37).sin()).collect();
        let b: Vec<f32> = (0..k * n).map(|i| (i as f32 * 0.91).cos()).collect();
        for op_a in [Op::N, Op::T] {
            for op_b in [Op::N, Op::T] {
                let want = reference(&a, op_a, &b, op_b, (m, k, n));
                let mut c = vec![f32::NAN; m * n];
                matmul(&mut c, &a, op_a, &b, op_b, (m, k, n), false);
                let mut twice = want.clone();
                matmul(&mut twice, &a, op_a, &b, op_b, (m, k, n), true);
                for e in 0..m * n {
                    assert!((c[e] - want[e]).abs() < 1e-5, "{op_a:?} {op_b:?} [{e}]");
                    assert!(
                        (twice[e] - 2.0 * want[e]).abs() < 1e-5,
                        "{op_a:?} {op_b:?} [{e}] += "
                    );
                }
            }
        }
    }
}
