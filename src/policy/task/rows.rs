//! The task on plain rows, forward and backward, for the update written out by hand
//! (`crate::policy::train`'s fused pass): [`super::observe_t`], [`super::reward_t`] and
//! [`super::ActionScale::command_t`] row by row, each with its gradient. A test holds each
//! to the tensor version and to burn's autodiff of it.

use super::{
    ActionScale, COMMAND_M_S, CostWeights, ENVELOPE_MARGIN, OBSERVATION, RATE_RAD_S,
    VELOCITY_ERROR_M_S,
};
use crate::model::ACTION;
use crate::model::physics::rows::Real;

/// The velocity error, the command's velocity and the body rates are these shares of the
/// observation: what the backward pass scales their gradients by.
const ERROR_SCALE: f32 = 1.0 / VELOCITY_ERROR_M_S as f32;
const COMMAND_SCALE: f32 = 1.0 / COMMAND_M_S as f32;
const RATE_SCALE: f32 = 1.0 / RATE_RAD_S as f32;

/// The command's velocity turned into the heading frame of yaw `(sin, cos)`.
fn wanted<F: Real>(command: &[F], (s, c): (F, F)) -> [F; 3] {
    let (n, e, d) = (command[0], command[1], command[2]);
    [c * n + s * e, c * e - s * n, d]
}

/// The velocity `x[3..6]` turned by roll and pitch only, and the roll-turned vertical
/// component the pitch turn reads (`Ry(pitch) Rx(roll) v`).
struct Heading<F> {
    h: [F; 3],
    uz: F,
    roll: (F, F),
    pitch: (F, F),
}

impl<F: Real> Heading<F> {
    fn of(x: &[F]) -> Self {
        let (vx, vy, vz) = (x[3], x[4], x[5]);
        let (sr, cr) = x[6].sin_cos();
        let (sp, cp) = x[7].sin_cos();
        let uy = cr * vy - sr * vz;
        let uz = sr * vy + cr * vz;
        Self {
            h: [cp * vx + sp * uz, uy, cp * uz - sp * vx],
            uz,
            roll: (sr, cr),
            pitch: (sp, cp),
        }
    }
}

/// [`super::observe`] of one row: state `x` (12), command (NED velocity, yaw), previous
/// outputs (4), into `out` (17). In `f32` for the policy's training, in `f64` on the
/// vehicle.
pub fn observe<F: Real>(x: &[F], command: &[F], previous: &[F], out: &mut [F]) {
    let yaw = x[8].sin_cos();
    let wanted = wanted(command, yaw);
    let heading = Heading::of(x);
    let (error, speed, rate) = (
        F::of(1.0 / VELOCITY_ERROR_M_S),
        F::of(1.0 / COMMAND_M_S),
        F::of(1.0 / RATE_RAD_S),
    );
    for i in 0..3 {
        out[i] = (heading.h[i] - wanted[i]) * error;
        out[3 + i] = wanted[i] * speed;
        out[10 + i] = x[9 + i] * rate;
    }
    out[6] = x[6];
    out[7] = x[7];
    let (s, c) = (x[8] - command[3]).sin_cos();
    out[8] = s;
    out[9] = c;
    out[13..OBSERVATION].copy_from_slice(&previous[..ACTION]);
}

/// The gradient of the state of one row from the gradient `grad` of its observation,
/// added to `into` (12). The previous outputs' gradient is `grad[13..]` as it stands.
pub fn observe_backward(x: &[f32], command: &[f32], grad: &[f32], into: &mut [f32]) {
    let (s, c) = x[8].sin_cos();
    let wanted = wanted(command, (s, c));
    let heading = Heading::of(x);
    let g_h: [f32; 3] = std::array::from_fn(|i| grad[i] * ERROR_SCALE);
    let g_wanted: [f32; 3] = std::array::from_fn(|i| grad[3 + i] * COMMAND_SCALE - g_h[i]);
    // d wanted / d yaw = (wanted_y, -wanted_x, 0).
    let (ys, yc) = (x[8] - command[3]).sin_cos();
    into[8] += g_wanted[0] * wanted[1] - g_wanted[1] * wanted[0] + grad[8] * yc - grad[9] * ys;
    let [hx, uy, hz] = heading.h;
    let (sp, cp) = heading.pitch;
    let (sr, cr) = heading.roll;
    let g_uz = g_h[0] * sp + g_h[2] * cp;
    let g_uy = g_h[1];
    into[3] += g_h[0] * cp - g_h[2] * sp;
    into[4] += g_uy * cr + g_uz * sr;
    into[5] += g_uz * cr - g_uy * sr;
    into[6] += grad[6] + g_uz * uy - g_uy * heading.uz;
    into[7] += grad[7] + g_h[0] * hz - g_h[2] * hx;
    for i in 0..3 {
        into[9 + i] += grad[10 + i] * RATE_SCALE;
    }
}

/// The envelope's cost of `values` nearing `limit` (as [`super::reward_t`]'s): the squared
/// share past the margin, summed; and each value's derivative of it into `slope`.
fn past(values: &[f32], limit: f64, slope: &mut [f32]) -> f32 {
    let begins = (ENVELOPE_MARGIN * limit) as f32;
    let span = (limit as f32) - begins;
    let mut cost = 0.0;
    for (v, d) in values.iter().zip(slope) {
        let over = (v.abs() - begins).max(0.0) / span;
        cost += over * over;
        *d = 2.0 * over / span * v.signum();
    }
    cost
}

/// What [`reward`] computes of a row, kept for its gradient.
pub struct Reward {
    pub reward: f32,
    velocity: [f32; 3],
    speed: f32,
    tilt_slope: [f32; 2],
    rate_slope: [f32; 3],
    speed_slope: f32,
}

/// [`super::reward_t`] of one row: the observation reached (17), the outputs `u` (4)
/// after `previous` (4), the model's disagreement.
pub fn reward(
    weights: &CostWeights,
    observed: &[f32],
    u: &[f32],
    previous: &[f32],
    disagreement: f32,
) -> Reward {
    let error: [f32; 3] = std::array::from_fn(|i| observed[i] * VELOCITY_ERROR_M_S as f32);
    let velocity: [f32; 3] =
        std::array::from_fn(|i| error[i] + observed[3 + i] * COMMAND_M_S as f32);
    let speed = (velocity.iter().map(|v| v * v).sum::<f32>() + 1e-6).sqrt();
    let rates: [f32; 3] = std::array::from_fn(|i| observed[10 + i] * RATE_RAD_S as f32);
    let bounds = weights.bounds;
    let (mut tilt_slope, mut rate_slope, mut speed_slope) = ([0.0; 2], [0.0; 3], [0.0]);
    let envelope = past(&observed[6..8], bounds.max_tilt_rad, &mut tilt_slope)
        + past(&rates, bounds.max_rate_rad_s, &mut rate_slope)
        + past(&[speed], bounds.max_speed_m_s, &mut speed_slope);
    let (u, previous) = (&u[..ACTION], &previous[..ACTION]);
    let squares = |v: &mut dyn Iterator<Item = f32>| v.map(|v| v * v).sum::<f32>();
    let cost = squares(&mut error.iter().copied()) * weights.velocity as f32
        + (1.0 - observed[9]) * weights.heading as f32
        + squares(&mut u.iter().copied()) * weights.effort as f32
        + squares(&mut u.iter().zip(previous).map(|(a, b)| a - b)) * weights.roughness as f32
        + disagreement * weights.disagreement as f32
        + envelope * weights.envelope as f32;
    Reward {
        reward: -cost,
        velocity,
        speed,
        tilt_slope,
        rate_slope,
        speed_slope: speed_slope[0],
    }
}

/// Where [`reward_backward`] adds its gradients.
pub struct RewardGradient<'a> {
    pub observed: &'a mut [f32],
    pub u: &'a mut [f32],
    /// `None` where the previous outputs are the start's, which nothing learns.
    pub previous: Option<&'a mut [f32]>,
    pub disagreement: &'a mut f32,
}

/// The gradients of [`reward`]'s inputs from the reward's gradient `grad`, added to
/// `into`.
pub fn reward_backward(
    weights: &CostWeights,
    kept: &Reward,
    observed: &[f32],
    u: &[f32],
    previous: &[f32],
    grad: f32,
    into: RewardGradient<'_>,
) {
    let g = -grad;
    let envelope = g * weights.envelope as f32;
    let error_scale = VELOCITY_ERROR_M_S as f32;
    let speed = envelope * kept.speed_slope / kept.speed;
    for (i, seen) in observed[..3].iter().enumerate() {
        let error = seen * error_scale;
        let g_velocity = speed * kept.velocity[i];
        into.observed[i] += (2.0 * error * g * weights.velocity as f32 + g_velocity) * error_scale;
        into.observed[3 + i] += g_velocity * COMMAND_M_S as f32;
        into.observed[10 + i] += envelope * kept.rate_slope[i] * RATE_RAD_S as f32;
    }
    into.observed[6] += envelope * kept.tilt_slope[0];
    into.observed[7] += envelope * kept.tilt_slope[1];
    into.observed[9] -= g * weights.heading as f32;
    let roughness = 2.0 * g * weights.roughness as f32;
    let effort = 2.0 * g * weights.effort as f32;
    let mut previous_grad = into.previous;
    for k in 0..ACTION {
        let change = u[k] - previous[k];
        into.u[k] += effort * u[k] + roughness * change;
        if let Some(p) = previous_grad.as_deref_mut() {
            p[k] -= roughness * change;
        }
    }
    *into.disagreement += g * weights.disagreement as f32;
}

impl ActionScale {
    /// [`ActionScale::command`] of one row of outputs, into `out`.
    pub fn command_row(&self, u: &[f32], out: &mut [f32]) {
        for k in 0..3 {
            out[k] = u[k] * self.max_rate_rad_s as f32;
        }
        out[3] = self.hover_thrust as f32 + u[3] * self.thrust_slope(u[3]);
    }

    /// The gradient of the outputs `u` from the command's `grad`, added to `into`.
    pub fn command_backward(&self, u: &[f32], grad: &[f32], into: &mut [f32]) {
        for k in 0..3 {
            into[k] += grad[k] * self.max_rate_rad_s as f32;
        }
        into[3] += grad[3] * self.thrust_slope(u[3]);
    }

    /// Thrust per unit of output above hover and below it.
    fn thrust_slope(&self, u: f32) -> f32 {
        if u >= 0.0 {
            (self.max_thrust - self.hover_thrust) as f32
        } else {
            (self.hover_thrust - self.min_thrust) as f32
        }
    }
}

#[cfg(test)]
mod tests {
    use burn::tensor::{Tensor, TensorData};

    use super::super::{Bounds, observe_t, reward_t};
    use super::*;
    use crate::model::STATE;

    fn rows(values: &[f32], width: usize) -> Tensor<2> {
        let device = crate::model::training_device();
        Tensor::from_data(
            TensorData::new(values.to_vec(), [values.len() / width, width]),
            &device,
        )
        .require_grad()
    }

    fn numbers(t: Tensor<2>) -> Vec<f32> {
        t.into_data().try_to_vec::<f32>().unwrap()
    }

    /// States steep and fast enough that every term of the envelope's cost is charged in
    /// some rows, and calm ones that pay none.
    struct Batch {
        x: Vec<f32>,
        command: Vec<f32>,
        u: Vec<f32>,
        previous: Vec<f32>,
        disagreement: Vec<f32>,
    }

    fn batch(n: usize) -> Batch {
        let wave = |k: usize, scale: f32| scale * ((k as f32) * 0.731 + 0.3).sin();
        let x: Vec<f32> = (0..n * STATE)
            .map(|k| {
                let scale = [1.0, 1.0, 1.0, 7.0, 5.0, 3.0, 0.7, 0.7, 3.0, 5.0, 5.0, 3.0];
                // Every other row near hover, inside the envelope's margin.
                let calm = if (k / STATE).is_multiple_of(2) {
                    1.0
                } else {
                    0.1
                };
                calm * wave(k, scale[k % STATE])
            })
            .collect();
        let command: Vec<f32> = (0..n * 4).map(|k| wave(k + 11, 4.0)).collect();
        let u: Vec<f32> = (0..n * ACTION).map(|k| wave(k + 23, 0.9)).collect();
        let previous: Vec<f32> = (0..n * ACTION).map(|k| wave(k + 37, 0.9)).collect();
        let disagreement: Vec<f32> = (0..n).map(|k| wave(k, 0.3).abs()).collect();
        Batch {
            x,
            command,
            u,
            previous,
            disagreement,
        }
    }

    fn weights() -> CostWeights {
        CostWeights {
            velocity: 1.3,
            heading: 0.7,
            effort: 0.2,
            roughness: 0.4,
            disagreement: 2.0,
            envelope: 5.0,
            bounds: Bounds {
                max_tilt_rad: 0.6,
                max_rate_rad_s: 4.0,
                max_speed_m_s: 6.0,
            },
        }
    }

    fn assert_close(name: &str, have: &[f32], want: &[f32]) {
        let largest = want.iter().fold(0.0f32, |m, v| m.max(v.abs()));
        assert!(largest > 0.0, "{name}: all zero");
        for (i, (h, w)) in have.iter().zip(want).enumerate() {
            assert!(
                (h - w).abs() <= 1e-4 * largest,
                "{name}[{i}]: rows {h} vs tensors {w}"
            );
        }
    }

    #[test]
    fn the_rows_are_the_tensors_and_so_are_their_gradients() {
        let n = 64;
        let Batch {
            x,
            command,
            u,
            previous,
            disagreement,
        } = batch(n);
        let costs = weights();
        // Tensors, through burn's autodiff.
        let (tx, tc, tu, tp, td) = (
            rows(&x, STATE),
            rows(&command, 4),
            rows(&u, ACTION),
            rows(&previous, ACTION),
            rows(&disagreement, 1),
        );
        let observed = observe_t(&tx, &tc, &tp);
        let rewarded = reward_t(&costs, &observed, &tu, &tp, &td);
        let loss = observed.clone().sin().sum() + rewarded.clone().sum();
        let grads = loss.backward();
        let grad = |t: &Tensor<2>| numbers(t.grad(&grads).unwrap());
        let (want_x, want_u, want_p, want_d) = (grad(&tx), grad(&tu), grad(&tp), grad(&td));
        // Rows, by hand.
        let mut have = (vec![0.0; n * STATE], vec![0.0; n * ACTION]);
        let mut have_p = vec![0.0; n * ACTION];
        let mut have_d = vec![0.0; n];
        let mut seen = vec![0.0; n * OBSERVATION];
        let mut rewards = vec![0.0; n];
        for r in 0..n {
            let x = &x[r * STATE..(r + 1) * STATE];
            let c = &command[r * 4..(r + 1) * 4];
            let (u, p) = (
                &u[r * ACTION..(r + 1) * ACTION],
                &previous[r * ACTION..(r + 1) * ACTION],
            );
            let o = &mut seen[r * OBSERVATION..(r + 1) * OBSERVATION];
            observe(x, c, p, o);
            let kept = reward(&costs, o, u, p, disagreement[r]);
            rewards[r] = kept.reward;
            let mut g_o: Vec<f32> = o.iter().map(|v| v.cos()).collect();
            reward_backward(
                &costs,
                &kept,
                o,
                u,
                p,
                1.0,
                RewardGradient {
                    observed: &mut g_o,
                    u: &mut have.1[r * ACTION..(r + 1) * ACTION],
                    previous: Some(&mut have_p[r * ACTION..(r + 1) * ACTION]),
                    disagreement: &mut have_d[r],
                },
            );
            observe_backward(x, c, &g_o, &mut have.0[r * STATE..(r + 1) * STATE]);
            for k in 0..ACTION {
                have_p[r * ACTION + k] += g_o[13 + k];
            }
        }
        assert_close("observation", &seen, &numbers(observed));
        assert_close("reward", &rewards, &numbers(rewarded));
        assert_close("d/dx", &have.0, &want_x);
        assert_close("d/du", &have.1, &want_u);
        assert_close("d/dprevious", &have_p, &want_p);
        assert_close("d/ddisagreement", &have_d, &want_d);
        // Some rows pay the envelope and some do not: the test reaches its every term.
        let charged = |r: usize| {
            let o = &seen[r * OBSERVATION..(r + 1) * OBSERVATION];
            let kept = reward(&costs, o, &u[..4], &previous[..4], 0.0);
            kept.tilt_slope
                .iter()
                .chain(&kept.rate_slope)
                .any(|s| *s != 0.0)
                || kept.speed_slope != 0.0
        };
        assert!((0..n).any(charged) && !(0..n).all(charged));
    }

    #[test]
    fn the_command_row_is_the_tensor_command_and_its_slope() {
        let scale = ActionScale::ROUND;
        let u = [0.2, -0.7, 0.9, -0.25, 0.1, 0.3, -0.5, 0.6];
        let want = numbers(scale.command_t(&rows(&u, ACTION)));
        let mut have = [0.0; 8];
        for r in 0..2 {
            scale.command_row(&u[r * 4..r * 4 + 4], &mut have[r * 4..r * 4 + 4]);
        }
        assert_close("command", &have, &want);
        let mut slope = [0.0; 4];
        scale.command_backward(&u[..4], &[1.0; 4], &mut slope);
        assert_eq!(slope, [3.0, 3.0, 3.0, 0.4]);
    }
}
