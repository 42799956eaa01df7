//! One row's physics, forward and backward, on plain `f32`: the nominal model's wrench,
//! the rigid-body derivative (the term table of [`crate::model::rigid_body`]) and an RK4
//! step. The fused training pass ([`super::fused`]) and the step of imagination
//! ([`super::step`]) are both made of these.

use crate::model::rigid_body::feature;
use crate::model::{ACTION, STATE};

/// A row of the derivative's features.
type Features = [f32; feature::COUNT];

/// The nominal model's constants, per axis.
#[derive(Debug, Clone)]
pub(super) struct Nominal {
    pub thrust_n: f32,
    pub drag_linear: [f32; 3],
    pub drag_quadratic: [f32; 3],
    /// The rate loop's gain on the period's setpoint, and on the one before.
    pub rate_gain_now: [f32; 3],
    pub rate_lag_gain: [f32; 3],
    /// `1 / tau`.
    pub rate_bandwidth: [f32; 3],
    /// Row-major.
    pub inertia: [[f32; 3]; 3],
}

/// The nominal model and the equations of motion of a [`super::PhysicsModel`], in `f32`:
/// what the fused training pass and the imagination step both step with.
#[derive(Debug, Clone)]
pub(super) struct RowPhysics {
    pub nominal: Nominal,
    pub terms: Terms,
}

impl RowPhysics {
    /// The nominal wrench at `x` under `action` held over `dt` after `before` (the
    /// period before's action), and each axis's `settled` factor (see
    /// `NominalTensors::wrench`).
    pub(super) fn prior(
        &self,
        x: &[f32; STATE],
        action: &[f32],
        before: &[f32],
        dt: f32,
    ) -> ([f32; 6], [f32; 3]) {
        let c = &self.nominal;
        let mut wrench = [0.0; 6];
        let mut settled = [0.0; 3];
        let mut acceleration = [0.0; 3];
        for i in 0..3 {
            let v = x[3 + i];
            wrench[i] = -v * c.drag_linear[i] - v * v.abs() * c.drag_quadratic[i];
            settled[i] = (1.0 - (-(dt * c.rate_bandwidth[i])).exp()) / dt;
            let setpoint = action[i] * c.rate_gain_now[i] + before[i] * c.rate_lag_gain[i];
            acceleration[i] = (setpoint - x[9 + i]) * settled[i];
        }
        wrench[2] += action[3] * -c.thrust_n;
        for (i, row) in c.inertia.iter().enumerate() {
            wrench[3 + i] = (0..3).map(|j| row[j] * acceleration[j]).sum();
        }
        (wrench, settled)
    }

    /// Adds the gradient through [`RowPhysics::prior`] with respect to `x` to `grad_x`.
    pub(super) fn prior_backward(
        &self,
        x: &[f32; STATE],
        settled: &[f32; 3],
        grad: &[f32; 6],
        grad_x: &mut [f32; STATE],
    ) {
        let unused = || [0.0; ACTION];
        self.prior_backward_with_action(x, settled, grad, grad_x, &mut unused(), &mut unused());
    }

    /// [`RowPhysics::prior_backward`], and the gradient with respect to the action and to the
    /// one before added to `grad_action` and `grad_before`.
    pub(super) fn prior_backward_with_action(
        &self,
        x: &[f32; STATE],
        settled: &[f32; 3],
        grad: &[f32; 6],
        grad_x: &mut [f32; STATE],
        grad_action: &mut [f32; ACTION],
        grad_before: &mut [f32; ACTION],
    ) {
        let c = &self.nominal;
        for i in 0..3 {
            let v = x[3 + i];
            grad_x[3 + i] -= grad[i] * (c.drag_linear[i] + 2.0 * v.abs() * c.drag_quadratic[i]);
            let acceleration: f32 = (0..3).map(|r| c.inertia[r][i] * grad[3 + r]).sum();
            grad_x[9 + i] -= acceleration * settled[i];
            grad_action[i] += acceleration * settled[i] * c.rate_gain_now[i];
            grad_before[i] += acceleration * settled[i] * c.rate_lag_gain[i];
        }
        grad_action[3] -= grad[2] * c.thrust_n;
    }

    /// `dx/dt` from a row's features.
    fn derivative(&self, phi: &Features) -> [f32; STATE] {
        let mut out = [0.0; STATE];
        let t = &self.terms;
        forward(&t.one, phi, &mut out);
        forward(&t.two, phi, &mut out);
        forward(&t.three, phi, &mut out);
        forward(&t.four, phi, &mut out);
        out
    }

    /// The gradient through [`RowPhysics::derivative`] at `y` under `wrench`, added to `grad_y`
    /// and `grad_wrench`.
    fn derivative_backward(
        &self,
        y: &[f32; STATE],
        wrench: &[f32; 6],
        grad: &[f32; STATE],
        grad_y: &mut [f32; STATE],
        grad_wrench: &mut [f32; 6],
    ) {
        let phi = features(y, wrench);
        let mut g = [0.0f32; feature::COUNT];
        let t = &self.terms;
        backward(&t.one, &phi, grad, &mut g);
        backward(&t.two, &phi, grad, &mut g);
        backward(&t.three, &phi, grad, &mut g);
        backward(&t.four, &phi, grad, &mut g);
        for i in 0..STATE {
            grad_y[i] += g[feature::STATE + i];
        }
        for j in 0..3 {
            let (sin, cos, sec) = (
                phi[feature::SIN + j],
                phi[feature::COS + j],
                phi[feature::SEC + j],
            );
            grad_y[6 + j] += g[feature::SIN + j] * cos - g[feature::COS + j] * sin
                + g[feature::SEC + j] * sec * sec * sin;
        }
        for j in 0..3 {
            grad_wrench[j] += g[feature::FORCE + j];
            grad_wrench[3 + j] += g[feature::MOMENT + j];
        }
    }

    /// One RK4 step of `dt` from `x` under `wrench`; the stages' states after the first
    /// (`x` itself) go to `stages`.
    pub(super) fn rk4(
        &self,
        x: &[f32; STATE],
        wrench: &[f32; 6],
        dt: f32,
        stages: &mut [[f32; STATE]; 3],
    ) -> [f32; STATE] {
        let half = dt * 0.5;
        let shift = |k: &[f32; STATE], by: f32| -> [f32; STATE] {
            std::array::from_fn(|i| x[i] + k[i] * by)
        };
        let k1 = self.derivative(&features(x, wrench));
        stages[0] = shift(&k1, half);
        let k2 = self.derivative(&features(&stages[0], wrench));
        stages[1] = shift(&k2, half);
        let k3 = self.derivative(&features(&stages[1], wrench));
        stages[2] = shift(&k3, dt);
        let k4 = self.derivative(&features(&stages[2], wrench));
        std::array::from_fn(|i| x[i] + (k1[i] + (k2[i] + k3[i]) * 2.0 + k4[i]) * (dt / 6.0))
    }

    /// The gradient through [`RowPhysics::rk4`]: from the next state's `grad`, the gradient
    /// with respect to `x` (returned) and to the wrench (added to `grad_wrench`).
    pub(super) fn rk4_backward(
        &self,
        x: &[f32; STATE],
        stages: &[[f32; STATE]; 3],
        wrench: &[f32; 6],
        dt: f32,
        grad: &[f32; STATE],
        grad_wrench: &mut [f32; 6],
    ) -> [f32; STATE] {
        let sixth = dt / 6.0;
        let mut grad_x = *grad;
        let mut grad_k: [[f32; STATE]; 4] = [
            grad.map(|g| g * sixth),
            grad.map(|g| g * 2.0 * sixth),
            grad.map(|g| g * 2.0 * sixth),
            grad.map(|g| g * sixth),
        ];
        // Stage s + 1's state is x + k_s * by[s].
        let by = [dt * 0.5, dt * 0.5, dt];
        for s in (0..4).rev() {
            let y = if s == 0 { x } else { &stages[s - 1] };
            let mut grad_y = [0.0; STATE];
            self.derivative_backward(y, wrench, &grad_k[s], &mut grad_y, grad_wrench);
            for i in 0..STATE {
                grad_x[i] += grad_y[i];
                if s > 0 {
                    grad_k[s - 1][i] += grad_y[i] * by[s - 1];
                }
            }
        }
        grad_x
    }
}

/// One term of the derivative: its output, coefficient and `N` factors (features).
type Term<const N: usize> = (usize, f32, [usize; N]);

/// [`crate::model::rigid_body::terms`] grouped by how many factors each term has, the
/// padding ones left out. A padded term's backward added to the constant's gradient
/// again and again, a chain of stores to one address that was most of the step's
/// backward.
#[derive(Debug, Clone)]
pub(super) struct Terms {
    one: Vec<Term<1>>,
    two: Vec<Term<2>>,
    three: Vec<Term<3>>,
    four: Vec<Term<4>>,
}

impl Terms {
    pub(super) fn new(table: &[crate::model::rigid_body::Term]) -> Self {
        let mut terms = Self {
            one: Vec::new(),
            two: Vec::new(),
            three: Vec::new(),
            four: Vec::new(),
        };
        for term in table {
            let factors: Vec<usize> = term
                .factors
                .iter()
                .copied()
                .filter(|&f| f != feature::ONE)
                .collect();
            let (output, coefficient) = (term.output, term.coefficient as f32);
            let factor = |k: usize| factors[k];
            match factors.len() {
                1 => terms.one.push((output, coefficient, [factor(0)])),
                2 => terms
                    .two
                    .push((output, coefficient, std::array::from_fn(factor))),
                3 => terms
                    .three
                    .push((output, coefficient, std::array::from_fn(factor))),
                4 => terms
                    .four
                    .push((output, coefficient, std::array::from_fn(factor))),
                // A constant term: the table has none (a bias would be a feature of its own).
                _ => unreachable!("a term of the equations of motion has factors"),
            }
        }
        terms
    }
}

fn forward<const N: usize>(terms: &[Term<N>], phi: &Features, out: &mut [f32; STATE]) {
    for &(output, coefficient, factors) in terms {
        out[output] += coefficient * factors.iter().map(|&f| phi[f]).product::<f32>();
    }
}

fn backward<const N: usize>(
    terms: &[Term<N>],
    phi: &Features,
    grad: &[f32; STATE],
    g: &mut Features,
) {
    for &(output, coefficient, factors) in terms {
        let upstream = grad[output] * coefficient;
        for k in 0..N {
            let others: f32 = (0..N)
                .filter(|&j| j != k)
                .map(|j| phi[factors[j]])
                .product();
            g[factors[k]] += upstream * others;
        }
    }
}

/// A row's features: 1, the angles' sines, cosines and secants, the state, the wrench.
fn features(y: &[f32; STATE], wrench: &[f32; 6]) -> Features {
    let mut phi = [0.0; feature::COUNT];
    phi[feature::ONE] = 1.0;
    for j in 0..3 {
        let (sin, cos) = y[6 + j].sin_cos();
        phi[feature::SIN + j] = sin;
        phi[feature::COS + j] = cos;
        phi[feature::SEC + j] = 1.0 / cos;
    }
    phi[feature::STATE..feature::STATE + STATE].copy_from_slice(y);
    phi[feature::FORCE..feature::FORCE + 3].copy_from_slice(&wrench[..3]);
    phi[feature::MOMENT..feature::MOMENT + 3].copy_from_slice(&wrench[3..]);
    phi
}

#[cfg(test)]
mod tests {
    use super::super::testing::saturating_ensemble;
    use super::*;

    /// The step's gradient against central differences, at steep angles and fast rates,
    /// where the secant's and the products' terms weigh (a replay's near-hover windows
    /// barely reach them).
    #[test]
    fn the_step_s_gradient_is_its_finite_difference() {
        let (model, _, _) = saturating_ensemble(1, 4, &crate::model::training_device());
        let fused = super::super::fused::Fused::new(&model).physics;
        let x = [
            1.0, -2.0, -5.0, 3.0, -1.5, 0.8, 1.0, 1.1, 2.5, 2.0, -3.0, 1.5,
        ];
        let wrench = [1.5, -2.0, -25.0, 0.2, -0.3, 0.05];
        let dt = 0.05;
        let grad: [f32; STATE] = std::array::from_fn(|i| 0.5 - 0.1 * i as f32);
        let objective = |x: &[f32; STATE], wrench: &[f32; 6]| -> f32 {
            let next = fused.rk4(x, wrench, dt, &mut [[0.0; STATE]; 3]);
            next.iter().zip(&grad).map(|(n, g)| n * g).sum()
        };
        let mut stages = [[0.0; STATE]; 3];
        fused.rk4(&x, &wrench, dt, &mut stages);
        let mut grad_wrench = [0.0; 6];
        let grad_x = fused.rk4_backward(&x, &stages, &wrench, dt, &grad, &mut grad_wrench);
        let h = 1e-2;
        let check = |name: &str, analytic: &[f32], moved: &dyn Fn(usize, f32) -> f32| {
            for (i, have) in analytic.iter().enumerate() {
                let want = (moved(i, h) - moved(i, -h)) / (2.0 * h);
                let bound = 2e-3 * want.abs().max(1.0);
                assert!(
                    (have - want).abs() <= bound,
                    "{name}[{i}]: {have} vs {want}"
                );
            }
        };
        check("x", &grad_x, &|i, by| {
            let mut y = x;
            y[i] += by;
            objective(&y, &wrench)
        });
        check("wrench", &grad_wrench, &|i, by| {
            let mut w = wrench;
            w[i] += by;
            objective(&x, &w)
        });
    }
}
