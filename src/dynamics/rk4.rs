//! Fixed-step integrators, generic over the state.
//!
//! A state only has to say how to take a step along a derivative of its own type
//! ([`Integrable::add_scaled`]); everything else (quaternion renormalisation, ground
//! contact) belongs to the caller, after the step.

use nalgebra::SVector;

/// A state that can be advanced along a derivative expressed in the same type.
pub trait Integrable: Copy {
    /// `self + h * derivative`.
    fn add_scaled(&self, derivative: &Self, h: f64) -> Self;
}

impl<const N: usize> Integrable for SVector<f64, N> {
    fn add_scaled(&self, derivative: &Self, h: f64) -> Self {
        self + derivative * h
    }
}

/// One classic fourth-order Runge-Kutta step of `x' = f(t, x)` from `t` to `t + h`.
pub fn rk4_step<S, F>(x: &S, t: f64, h: f64, mut f: F) -> S
where
    S: Integrable,
    F: FnMut(f64, &S) -> S,
{
    let k1 = f(t, x);
    let k2 = f(t + 0.5 * h, &x.add_scaled(&k1, 0.5 * h));
    let k3 = f(t + 0.5 * h, &x.add_scaled(&k2, 0.5 * h));
    let k4 = f(t + h, &x.add_scaled(&k3, h));
    // x + h/6 (k1 + 2 k2 + 2 k3 + k4), written as four scaled additions so that a state
    // type needs nothing but `add_scaled`.
    x.add_scaled(&k1, h / 6.0)
        .add_scaled(&k2, h / 3.0)
        .add_scaled(&k3, h / 3.0)
        .add_scaled(&k4, h / 6.0)
}

/// One explicit (forward) Euler step: first order, kept as the benchmark's baseline and
/// for the convergence tests that show what RK4 buys.
pub fn euler_step<S, F>(x: &S, t: f64, h: f64, mut f: F) -> S
where
    S: Integrable,
    F: FnMut(f64, &S) -> S,
{
    x.add_scaled(&f(t, x), h)
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::Vector2;

    type Field = fn(f64, &Vector2<f64>) -> Vector2<f64>;
    type Stepper = fn(&Vector2<f64>, f64, f64, Field) -> Vector2<f64>;

    /// Harmonic oscillator x'' = -x from (1, 0): exact solution (cos t, -sin t).
    fn oscillator_error(h: f64, stepper: Stepper) -> f64 {
        let f: Field = |_, x| Vector2::new(x[1], -x[0]);
        let t_end = 2.0;
        let steps = (t_end / h).round() as usize;
        let mut x = Vector2::new(1.0, 0.0);
        for i in 0..steps {
            x = stepper(&x, i as f64 * h, h, f);
        }
        (x - Vector2::new(t_end.cos(), -t_end.sin())).norm()
    }

    fn observed_order(stepper: Stepper) -> f64 {
        let coarse = oscillator_error(0.02, stepper);
        let fine = oscillator_error(0.01, stepper);
        (coarse / fine).log2()
    }

    #[test]
    fn rk4_converges_with_order_four() {
        let order = observed_order(rk4_step);
        assert!((order - 4.0).abs() < 0.1, "observed order {order}");
    }

    #[test]
    fn euler_converges_with_order_one() {
        let order = observed_order(euler_step);
        assert!((order - 1.0).abs() < 0.1, "observed order {order}");
    }

    #[test]
    fn rk4_uses_the_time_argument() {
        // x' = t, x(0) = 0 -> x(1) = 1/2, exact for RK4 (a polynomial of degree < 4).
        let x = rk4_step(&Vector2::new(0.0, 0.0), 0.0, 1.0, |t, _| {
            Vector2::new(t, 0.0)
        });
        assert!((x[0] - 0.5).abs() < 1e-15);
    }
}
