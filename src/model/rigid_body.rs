//! The 6-DOF rigid-body equations of motion and RK4, in burn tensor ops, so that gradients
//! flow from a rollout's loss back through the integrator into the force network.
//!
//! The state is the paper's 12-D Euler state `[n e d | u v w | roll pitch yaw | p q r]`
//! (position NED, velocity body FRD, ZYX Euler angles, body rates); the wrench is the net
//! non-gravitational body force and moment; gravity is known physics and is added here.
//!
//! Why a polynomial: every term of the Euler-form equations is a coefficient times a product
//! of at most four "features" (1, sines and cosines of the angles, sec of pitch, the
//! velocity and rate components, the wrench). Written out term by term on `[B, 1]` columns,
//! one derivative is ~100 tensor ops; at batch 32 each op is tiny, so a rollout's cost is
//! the autodiff bookkeeping per op, not the arithmetic. Here one derivative is one feature
//! row `[B, F]`, two one-hot matmuls that pick each term's factors in pairs, two products
//! and one matmul that sums the terms into the 12 outputs with their coefficients: 12 ops
//! instead of ~100, identical maths. The term table is built once from mass and inertia (the full
//! tensor, products of inertia included).

use burn::tensor::{Device, Int, Tensor, TensorData};
use nalgebra::Matrix3;

use crate::dynamics::STANDARD_GRAVITY_M_S2;

/// Feature columns of one derivative evaluation.
pub(super) mod feature {
    pub const ONE: usize = 0;
    /// sin of roll, pitch, yaw.
    pub const SIN: usize = 1;
    /// cos of roll, pitch, yaw.
    pub const COS: usize = 4;
    /// sec of the three angles (only pitch's is used: computing all three is one op,
    /// picking the pitch column out first would be another).
    pub const SEC: usize = 7;
    /// The state, all 12 columns.
    pub const STATE: usize = 10;
    pub const VELOCITY: usize = STATE + 3;
    pub const RATES: usize = STATE + 9;
    pub const FORCE: usize = 22;
    pub const MOMENT: usize = 25;
    pub const SEC_PITCH: usize = SEC + 1;
    /// Columns in all.
    pub const COUNT: usize = MOMENT + 3;
}

/// Factors of a term (feature indices; [`feature::ONE`] pads).
const FACTORS: usize = 4;

/// One term: `coefficient * product(features)` added to derivative `output`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(super) struct Term {
    pub output: usize,
    pub coefficient: f64,
    pub factors: [usize; FACTORS],
}

/// The term table of the equations of motion for a body of `mass_kg` and `inertia`.
pub(super) fn terms(mass_kg: f64, inertia: &Matrix3<f64>) -> Vec<Term> {
    use feature::*;
    let (sr, sp, sy) = (SIN, SIN + 1, SIN + 2);
    let (cr, cp, cy) = (COS, COS + 1, COS + 2);
    let (u, v, w) = (VELOCITY, VELOCITY + 1, VELOCITY + 2);
    let (p, q, r) = (RATES, RATES + 1, RATES + 2);
    let g = STANDARD_GRAVITY_M_S2;
    let mut out = Vec::new();
    let mut add = |output: usize, coefficient: f64, f: &[usize]| {
        let mut factors = [ONE; FACTORS];
        factors[..f.len()].copy_from_slice(f);
        out.push(Term {
            output,
            coefficient,
            factors,
        });
    };
    // Position: p' = R v, R the ZYX rotation body -> NED.
    add(0, 1.0, &[cp, cy, u]);
    add(0, 1.0, &[sr, sp, cy, v]);
    add(0, -1.0, &[cr, sy, v]);
    add(0, 1.0, &[cr, sp, cy, w]);
    add(0, 1.0, &[sr, sy, w]);
    add(1, 1.0, &[cp, sy, u]);
    add(1, 1.0, &[sr, sp, sy, v]);
    add(1, 1.0, &[cr, cy, v]);
    add(1, 1.0, &[cr, sp, sy, w]);
    add(1, -1.0, &[sr, cy, w]);
    add(2, -1.0, &[sp, u]);
    add(2, 1.0, &[sr, cp, v]);
    add(2, 1.0, &[cr, cp, w]);
    // Velocity: v' = F/m + R^T g e3 - w x v.
    for axis in 0..3 {
        add(3 + axis, 1.0 / mass_kg, &[FORCE + axis]);
    }
    add(3, -g, &[sp]);
    add(4, g, &[sr, cp]);
    add(5, g, &[cr, cp]);
    add(3, -1.0, &[q, w]);
    add(3, 1.0, &[r, v]);
    add(4, -1.0, &[r, u]);
    add(4, 1.0, &[p, w]);
    add(5, -1.0, &[p, v]);
    add(5, 1.0, &[q, u]);
    // Euler angle rates from body rates (ZYX).
    add(6, 1.0, &[p]);
    add(6, 1.0, &[q, sr, sp, SEC_PITCH]);
    add(6, 1.0, &[r, cr, sp, SEC_PITCH]);
    add(7, 1.0, &[q, cr]);
    add(7, -1.0, &[r, sr]);
    add(8, 1.0, &[q, sr, SEC_PITCH]);
    add(8, 1.0, &[r, cr, SEC_PITCH]);
    // Rates: w' = J^-1 M - J^-1 (w x J w).
    let inverse = inertia
        .try_inverse()
        .expect("a RigidBody's inertia is invertible");
    for i in 0..3 {
        for j in 0..3 {
            if inverse[(i, j)] != 0.0 {
                add(9 + i, inverse[(i, j)], &[MOMENT + j]);
            }
        }
    }
    // (w x J w)_k = sum eps_kab J_bc w_a w_c; collect by the pair {a, c}.
    let epsilon = |k: usize, a: usize, b: usize| -> f64 {
        match (k, a, b) {
            (0, 1, 2) | (1, 2, 0) | (2, 0, 1) => 1.0,
            (0, 2, 1) | (1, 0, 2) | (2, 1, 0) => -1.0,
            _ => 0.0,
        }
    };
    let scale = inverse.abs().max() * inertia.abs().max();
    for i in 0..3 {
        for a in 0..3 {
            for c in a..3 {
                let mut coefficient = 0.0;
                for (x, y) in [(a, c), (c, a)]
                    .into_iter()
                    .take(if a == c { 1 } else { 2 })
                {
                    for k in 0..3 {
                        for b in 0..3 {
                            coefficient -= inverse[(i, k)] * epsilon(k, x, b) * inertia[(b, y)];
                        }
                    }
                }
                if coefficient.abs() > 1e-12 * scale {
                    add(9 + i, coefficient, &[RATES + a, RATES + c]);
                }
            }
        }
    }
    out
}

/// The equations of motion as constant tensors on one device.
#[derive(Debug, Clone)]
pub struct RigidBodyTensors {
    /// Feature columns `[2K]` to gather: factors 1 and 3 of every term side by side, and
    /// factors 2 and 4. A gather, not a one-hot matmul: at an ensemble's batch (hundreds
    /// of rows) the matmul's arithmetic was most of a rollout's time (measured: a 5-member
    /// ensemble's update 86 ms with the matmuls).
    pick: [Tensor<1, Int>; 2],
    /// Coefficients `[12, K]`.
    sum: Tensor<2>,
    terms: usize,
}

impl RigidBodyTensors {
    pub fn new(mass_kg: f64, inertia: &Matrix3<f64>, device: &Device) -> Self {
        let terms = terms(mass_kg, inertia);
        let k = terms.len();
        let pick = [[0, 2], [1, 3]].map(|slots| {
            let columns: Vec<i64> = slots
                .into_iter()
                .flat_map(|slot| terms.iter().map(move |term| term.factors[slot] as i64))
                .collect();
            Tensor::from_data(TensorData::new(columns, [2 * k]), device)
        });
        let mut sum = vec![0.0f32; 12 * k];
        for (t, term) in terms.iter().enumerate() {
            sum[term.output * k + t] += term.coefficient as f32;
        }
        Self {
            pick,
            sum: Tensor::from_data(TensorData::new(sum, [12, k]), device),
            terms: k,
        }
    }

    /// `dx/dt` of states `x` `[B, 12]` under the body wrench `[B, 6]` (force then moment);
    /// `one` is a `[B, 1]` column of ones.
    pub fn derivative(&self, x: &Tensor<2>, wrench: &Tensor<2>, one: &Tensor<2>) -> Tensor<2> {
        self.derivative_t(
            &x.clone().transpose(),
            &wrench.clone().transpose(),
            &one.clone().transpose(),
        )
        .transpose()
    }

    /// [`RigidBodyTensors::derivative`] feature-major: states `[12, B]`, wrench `[6, B]`,
    /// ones `[1, B]`, derivative `[12, B]`. The features are rows, so that building them
    /// and gathering each term's factors copy whole rows.
    fn derivative_t(&self, x: &Tensor<2>, wrench: &Tensor<2>, one: &Tensor<2>) -> Tensor<2> {
        let angles = x.clone().narrow(0, 6, 3);
        let sin = angles.clone().sin();
        let cos = angles.cos();
        let sec = cos.clone().recip();
        let features = Tensor::cat(
            vec![one.clone(), sin, cos, sec, x.clone(), wrench.clone()],
            0,
        );
        let k = self.terms;
        let [odd, even] = self
            .pick
            .clone()
            .map(|pick| features.clone().select(0, pick));
        // (f1 f2 | f3 f4), then (f1 f2) (f3 f4).
        let pairs = odd * even;
        let products = pairs.clone().narrow(0, 0, k) * pairs.narrow(0, k, k);
        self.sum.clone().matmul(products)
    }

    /// One RK4 step of `dt` `[B, 1]` seconds with the wrench held over the step (the
    /// actions are held between grid samples, and one network call per step is what the
    /// speed target allows). The stages run feature-major: two transposes a step rather
    /// than two a stage.
    pub fn rk4_step(
        &self,
        x: Tensor<2>,
        wrench: &Tensor<2>,
        dt: &Tensor<2>,
        one: &Tensor<2>,
    ) -> Tensor<2> {
        let xt = x.clone().transpose();
        let wrench = wrench.clone().transpose();
        let one = one.clone().transpose();
        let dt = dt.clone().transpose();
        let half = dt.clone() * 0.5;
        let k1 = self.derivative_t(&xt, &wrench, &one);
        let k2 = self.derivative_t(&(xt.clone() + k1.clone() * half.clone()), &wrench, &one);
        let k3 = self.derivative_t(&(xt.clone() + k2.clone() * half), &wrench, &one);
        let k4 = self.derivative_t(&(xt + k3.clone() * dt.clone()), &wrench, &one);
        let step = (k1 + (k2 + k3) * 2.0 + k4) * (dt / 6.0);
        x + step.transpose()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::dynamics::{EulerState, RigidBody, RigidBodyState, Wrench, YawUnwrapper};
    use nalgebra::{Quaternion, UnitQuaternion, Vector3};
    use rand::{RngExt, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    fn body() -> RigidBody {
        // The reference airframe with products of inertia, so every term is exercised.
        RigidBody::new(
            2.0,
            Matrix3::new(
                0.0217, 0.0012, -0.0008, 0.0012, 0.0231, 0.0005, -0.0008, 0.0005, 0.040,
            ),
        )
        .unwrap()
    }

    fn to_tensor(rows: &[Vec<f64>], device: &Device) -> Tensor<2> {
        let width = rows[0].len();
        let data: Vec<f32> = rows.iter().flatten().map(|&v| v as f32).collect();
        Tensor::from_data(TensorData::new(data, [rows.len(), width]), device)
    }

    fn values(t: Tensor<2>) -> Vec<f32> {
        t.into_data().try_to_vec::<f32>().unwrap()
    }

    /// Random states and wrenches, and nalgebra's answer in the Euler form: the Euler-angle
    /// rates by differentiating the quaternion derivative numerically.
    #[allow(clippy::type_complexity)]
    fn cases(n: usize) -> (Vec<Vec<f64>>, Vec<Vec<f64>>, Vec<[f64; 12]>) {
        let mut rng = ChaCha8Rng::seed_from_u64(7);
        let body = body();
        let (mut states, mut wrenches, mut expected) = (vec![], vec![], vec![]);
        for _ in 0..n {
            let mut u = |scale: f64| scale * (2.0 * rng.random::<f64>() - 1.0);
            let euler = Vector3::new(u(1.2), u(1.2), u(3.1));
            let x = EulerState {
                position_ned_m: Vector3::new(u(3.0), u(3.0), u(3.0)),
                velocity_body_m_s: Vector3::new(u(5.0), u(5.0), u(3.0)),
                euler_rad: euler,
                rates_body_rad_s: Vector3::new(u(4.0), u(4.0), u(2.0)),
            };
            let wrench = Wrench {
                force_body_n: Vector3::new(u(5.0), u(5.0), -20.0 + u(5.0)),
                moment_body_nm: Vector3::new(u(0.3), u(0.3), u(0.1)),
            };
            let rb = x.to_rigid_body();
            let d = body.derivative(&rb, &wrench);
            let h = 1e-6;
            let euler_at = |sign: f64| {
                let q = UnitQuaternion::new_normalize(Quaternion::from(
                    rb.attitude.coords + d.attitude.coords * (sign * h),
                ));
                let shifted = RigidBodyState {
                    attitude: *q.quaternion(),
                    ..rb
                };
                let mut unwrap = YawUnwrapper::default();
                unwrap.unwrap(euler.z);
                EulerState::from_rigid_body(&shifted, &mut unwrap).euler_rad
            };
            let euler_rate = (euler_at(1.0) - euler_at(-1.0)) / (2.0 * h);
            let mut row = [0.0; 12];
            row[0..3].copy_from_slice(d.position_ned_m.as_slice());
            row[3..6].copy_from_slice(d.velocity_body_m_s.as_slice());
            row[6..9].copy_from_slice(euler_rate.as_slice());
            row[9..12].copy_from_slice(d.rates_body_rad_s.as_slice());
            states.push(x.to_array().to_vec());
            wrenches.push(
                wrench
                    .force_body_n
                    .iter()
                    .chain(wrench.moment_body_nm.iter())
                    .copied()
                    .collect(),
            );
            expected.push(row);
        }
        (states, wrenches, expected)
    }

    #[test]
    fn the_burn_derivative_matches_the_nalgebra_dynamics() {
        let device = crate::model::device();
        let body = body();
        let tensors = RigidBodyTensors::new(body.mass_kg(), body.inertia_kg_m2(), &device);
        let (states, wrenches, expected) = cases(256);
        let n = states.len();
        let got = values(tensors.derivative(
            &to_tensor(&states, &device),
            &to_tensor(&wrenches, &device),
            &Tensor::ones([n, 1], &device),
        ));
        for (i, row) in expected.iter().enumerate() {
            for (j, want) in row.iter().enumerate() {
                let have = f64::from(got[i * 12 + j]);
                assert!(
                    (have - want).abs() <= 1e-5 * want.abs().max(1.0),
                    "state {i} component {j}: burn {have} vs nalgebra {want}"
                );
            }
        }
    }

    #[test]
    fn an_rk4_step_matches_the_nalgebra_integrator() {
        let device = crate::model::device();
        let body = body();
        let tensors = RigidBodyTensors::new(body.mass_kg(), body.inertia_kg_m2(), &device);
        let (states, wrenches, _) = cases(64);
        let dt = 0.01;
        let n = states.len();
        let got = values(tensors.rk4_step(
            to_tensor(&states, &device),
            &to_tensor(&wrenches, &device),
            &Tensor::full([n, 1], dt as f32, &device),
            &Tensor::ones([n, 1], &device),
        ));
        for (i, (s, w)) in states.iter().zip(&wrenches).enumerate() {
            let x = EulerState {
                position_ned_m: Vector3::new(s[0], s[1], s[2]),
                velocity_body_m_s: Vector3::new(s[3], s[4], s[5]),
                euler_rad: Vector3::new(s[6], s[7], s[8]),
                rates_body_rad_s: Vector3::new(s[9], s[10], s[11]),
            };
            let wrench = Wrench {
                force_body_n: Vector3::new(w[0], w[1], w[2]),
                moment_body_nm: Vector3::new(w[3], w[4], w[5]),
            };
            let next = body.step(
                &x.to_rigid_body(),
                &wrench,
                dt,
                crate::dynamics::Integrator::Rk4,
            );
            let mut unwrap = YawUnwrapper::default();
            unwrap.unwrap(s[8]);
            let want = EulerState::from_rigid_body(&next, &mut unwrap).to_array();
            for (j, want) in want.iter().enumerate() {
                let have = f64::from(got[i * 12 + j]);
                assert!(
                    (have - want).abs() <= 1e-5 * want.abs().max(1.0),
                    "state {i} component {j}: burn {have} vs nalgebra {want}"
                );
            }
        }
    }
}
