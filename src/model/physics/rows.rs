//! One row's physics, forward and backward: the nominal model's wrench, the rigid-body
//! derivative (the term table of [`crate::model::rigid_body`]) and an RK4 step. It is the
//! one implementation of the model's physics that flies: the fused training pass
//! ([`super::fused`]) and the step of imagination ([`super::step`]) are made of it in
//! `f32`, the control loop's per-state query ([`crate::model::query`]) and the
//! evaluation's references ([`crate::eval::reference`]) in `f64`. The tensor rollout of
//! [`super::PhysicsModel`] is the reference the tests hold it to.

use crate::model::rigid_body::{feature, terms};
use crate::model::{ACTION, STATE};

/// The float a row is computed in.
pub trait Real:
    num_traits::Float
    + std::iter::Sum
    + std::iter::Product
    + std::ops::AddAssign
    + std::ops::SubAssign
    + std::fmt::Debug
{
    /// `x` in this type (rounded where it is narrower).
    fn of(x: f64) -> Self;
}

impl Real for f32 {
    fn of(x: f64) -> Self {
        x as f32
    }
}

impl Real for f64 {
    fn of(x: f64) -> Self {
        x
    }
}

/// A row of the derivative's features.
type Features<F> = [F; feature::COUNT];

/// The nominal model's constants, per axis.
#[derive(Debug, Clone)]
pub(crate) struct Constants<F> {
    pub thrust_n: F,
    pub drag_linear: [F; 3],
    pub drag_quadratic: [F; 3],
    /// The rate loop's gain on the period's setpoint, and on the one before.
    pub rate_gain_now: [F; 3],
    pub rate_lag_gain: [F; 3],
    /// `1 / tau`.
    pub rate_bandwidth: [F; 3],
    /// The steady disturbance: a body force, and a rate beside each setpoint.
    pub force_offset: [F; 3],
    pub rate_offset: [F; 3],
    /// Row-major.
    pub inertia: [[F; 3]; 3],
}

/// The nominal model and the equations of motion of a [`super::PhysicsModel`].
#[derive(Debug, Clone)]
pub(crate) struct RowPhysics<F> {
    pub nominal: Constants<F>,
    pub terms: Terms<F>,
}

impl<F: Real> RowPhysics<F> {
    /// The physics of `nominal` on a body of `mass_kg` and `inertia`.
    pub(crate) fn new(
        nominal: &crate::model::nominal::Nominal,
        mass_kg: f64,
        inertia: &nalgebra::Matrix3<f64>,
    ) -> Self {
        let f = |v: [f64; 3]| v.map(F::of);
        Self {
            nominal: Constants {
                thrust_n: F::of(nominal.thrust_n),
                drag_linear: f(nominal.drag_linear_n_s_m),
                drag_quadratic: f(nominal.drag_quadratic_n_s2_m2),
                rate_gain_now: f(nominal.rate_gain_now()),
                rate_lag_gain: f(nominal.rate_lag_gain),
                rate_bandwidth: f(nominal.rate_time_constant_s.map(|tau| 1.0 / tau)),
                force_offset: f(nominal.force_offset_n),
                rate_offset: f(nominal.rate_offset_rad_s),
                inertia: std::array::from_fn(|r| std::array::from_fn(|c| F::of(inertia[(r, c)]))),
            },
            terms: Terms::new(&terms(mass_kg, inertia)),
        }
    }

    /// The mass properties' moment of `acceleration` (angular, per body axis).
    pub(crate) fn moment(&self, acceleration: &[F; 3]) -> [F; 3] {
        self.nominal
            .inertia
            .map(|row| (0..3).map(|j| row[j] * acceleration[j]).sum())
    }

    /// The nominal wrench at `x` under `action` held over `dt` after `before` (the
    /// period before's action), and each axis's `settled` factor (see
    /// `NominalTensors::wrench`).
    pub(crate) fn prior(
        &self,
        x: &[F; STATE],
        action: &[F],
        before: &[F],
        dt: F,
    ) -> ([F; 6], [F; 3]) {
        let c = &self.nominal;
        let zero = F::zero();
        let mut wrench = [zero; 6];
        let mut settled = [zero; 3];
        let mut acceleration = [zero; 3];
        for i in 0..3 {
            let v = x[3 + i];
            wrench[i] =
                c.force_offset[i] - v * c.drag_linear[i] - v * v.abs() * c.drag_quadratic[i];
            settled[i] = (F::one() - (-(dt * c.rate_bandwidth[i])).exp()) / dt;
            let setpoint =
                action[i] * c.rate_gain_now[i] + before[i] * c.rate_lag_gain[i] + c.rate_offset[i];
            acceleration[i] = (setpoint - x[9 + i]) * settled[i];
        }
        wrench[2] += action[3] * -c.thrust_n;
        let moment = self.moment(&acceleration);
        wrench[3..].copy_from_slice(&moment);
        (wrench, settled)
    }

    /// Adds the gradient through [`RowPhysics::prior`] with respect to `x` to `grad_x`.
    pub(super) fn prior_backward(
        &self,
        x: &[F; STATE],
        settled: &[F; 3],
        grad: &[F; 6],
        grad_x: &mut [F; STATE],
    ) {
        let unused = || [F::zero(); ACTION];
        self.prior_backward_with_action(x, settled, grad, grad_x, &mut unused(), &mut unused());
    }

    /// [`RowPhysics::prior_backward`], and the gradient with respect to the action and to the
    /// one before added to `grad_action` and `grad_before`.
    pub(super) fn prior_backward_with_action(
        &self,
        x: &[F; STATE],
        settled: &[F; 3],
        grad: &[F; 6],
        grad_x: &mut [F; STATE],
        grad_action: &mut [F; ACTION],
        grad_before: &mut [F; ACTION],
    ) {
        let c = &self.nominal;
        let two = F::of(2.0);
        for i in 0..3 {
            let v = x[3 + i];
            grad_x[3 + i] -= grad[i] * (c.drag_linear[i] + two * v.abs() * c.drag_quadratic[i]);
            let acceleration: F = (0..3).map(|r| c.inertia[r][i] * grad[3 + r]).sum();
            grad_x[9 + i] -= acceleration * settled[i];
            grad_action[i] += acceleration * settled[i] * c.rate_gain_now[i];
            grad_before[i] += acceleration * settled[i] * c.rate_lag_gain[i];
        }
        grad_action[3] -= grad[2] * c.thrust_n;
    }

    /// `dx/dt` from a row's features.
    fn derivative(&self, phi: &Features<F>) -> [F; STATE] {
        let mut out = [F::zero(); STATE];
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
        y: &[F; STATE],
        wrench: &[F; 6],
        grad: &[F; STATE],
        grad_y: &mut [F; STATE],
        grad_wrench: &mut [F; 6],
    ) {
        let phi = features(y, wrench);
        let mut g = [F::zero(); feature::COUNT];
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
    pub(crate) fn rk4(
        &self,
        x: &[F; STATE],
        wrench: &[F; 6],
        dt: F,
        stages: &mut [[F; STATE]; 3],
    ) -> [F; STATE] {
        let half = dt * F::of(0.5);
        let shift =
            |k: &[F; STATE], by: F| -> [F; STATE] { std::array::from_fn(|i| x[i] + k[i] * by) };
        let k1 = self.derivative(&features(x, wrench));
        stages[0] = shift(&k1, half);
        let k2 = self.derivative(&features(&stages[0], wrench));
        stages[1] = shift(&k2, half);
        let k3 = self.derivative(&features(&stages[1], wrench));
        stages[2] = shift(&k3, dt);
        let k4 = self.derivative(&features(&stages[2], wrench));
        let (two, sixth) = (F::of(2.0), dt / F::of(6.0));
        std::array::from_fn(|i| x[i] + (k1[i] + (k2[i] + k3[i]) * two + k4[i]) * sixth)
    }

    /// The gradient through [`RowPhysics::rk4`]: from the next state's `grad`, the gradient
    /// with respect to `x` (returned) and to the wrench (added to `grad_wrench`).
    pub(super) fn rk4_backward(
        &self,
        x: &[F; STATE],
        stages: &[[F; STATE]; 3],
        wrench: &[F; 6],
        dt: F,
        grad: &[F; STATE],
        grad_wrench: &mut [F; 6],
    ) -> [F; STATE] {
        let sixth = dt / F::of(6.0);
        let double = F::of(2.0) * sixth;
        let mut grad_x = *grad;
        let mut grad_k: [[F; STATE]; 4] = [
            grad.map(|g| g * sixth),
            grad.map(|g| g * double),
            grad.map(|g| g * double),
            grad.map(|g| g * sixth),
        ];
        // Stage s + 1's state is x + k_s * by[s].
        let half = dt * F::of(0.5);
        let by = [half, half, dt];
        for s in (0..4).rev() {
            let y = if s == 0 { x } else { &stages[s - 1] };
            let mut grad_y = [F::zero(); STATE];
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
type Term<F, const N: usize> = (usize, F, [usize; N]);

/// [`crate::model::rigid_body::terms`] grouped by how many factors each term has, the
/// padding ones left out. A padded term's backward added to the constant's gradient
/// again and again, a chain of stores to one address that was most of the step's
/// backward.
#[derive(Debug, Clone)]
pub(crate) struct Terms<F> {
    one: Vec<Term<F, 1>>,
    two: Vec<Term<F, 2>>,
    three: Vec<Term<F, 3>>,
    four: Vec<Term<F, 4>>,
}

impl<F: Real> Terms<F> {
    fn new(table: &[crate::model::rigid_body::Term]) -> Self {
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
            let (output, coefficient) = (term.output, F::of(term.coefficient));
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

fn forward<F: Real, const N: usize>(terms: &[Term<F, N>], phi: &Features<F>, out: &mut [F; STATE]) {
    for &(output, coefficient, factors) in terms {
        out[output] += coefficient * factors.iter().map(|&f| phi[f]).product::<F>();
    }
}

fn backward<F: Real, const N: usize>(
    terms: &[Term<F, N>],
    phi: &Features<F>,
    grad: &[F; STATE],
    g: &mut Features<F>,
) {
    for &(output, coefficient, factors) in terms {
        let upstream = grad[output] * coefficient;
        for k in 0..N {
            let others: F = (0..N)
                .filter(|&j| j != k)
                .map(|j| phi[factors[j]])
                .product();
            g[factors[k]] += upstream * others;
        }
    }
}

/// A row's features: 1, the angles' sines, cosines and secants, the state, the wrench.
fn features<F: Real>(y: &[F; STATE], wrench: &[F; 6]) -> Features<F> {
    let mut phi = [F::zero(); feature::COUNT];
    phi[feature::ONE] = F::one();
    for j in 0..3 {
        let (sin, cos) = y[6 + j].sin_cos();
        phi[feature::SIN + j] = sin;
        phi[feature::COS + j] = cos;
        phi[feature::SEC + j] = F::one() / cos;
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
