//! The task the policy learns and flies: follow a commanded velocity (NED) and heading. What
//! it sees ([`observe`]) is one implementation ([`rows::observe`]) in the hand-written
//! update (`f32`) and on the vehicle (`f64`); the tensor version is the reference a test
//! holds it to.
//!
//! The observation is in the heading frame (the NED frame turned by the vehicle's yaw), so
//! that a policy that learnt to fly north flies east as well.

use burn::tensor::Tensor;
use nalgebra::{UnitQuaternion, Vector3};

use crate::dynamics::EulerState;
use crate::model::ACTION;

pub mod rows;

/// Width of an observation.
pub const OBSERVATION: usize = 17;

/// Fixed scales that bring each part of an observation near unit size.
const VELOCITY_ERROR_M_S: f64 = 2.0;
const COMMAND_M_S: f64 = 5.0;
const RATE_RAD_S: f64 = 2.0;

/// What the policy is asked to fly.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Command {
    pub velocity_ned_m_s: Vector3<f64>,
    pub yaw_rad: f64,
}

/// How the actor's outputs in `[-1, 1]` become a body-rate and thrust command: the rates
/// span the envelope's command limit, the thrust the envelope's range, split at hover.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct ActionScale {
    pub max_rate_rad_s: f64,
    pub min_thrust: f64,
    pub hover_thrust: f64,
    pub max_thrust: f64,
}

impl ActionScale {
    /// A round scale, 3 rad/s and thrust 0.1..0.9 split at 0.5, for benchmarks and tests.
    pub const ROUND: Self = Self {
        max_rate_rad_s: 3.0,
        min_thrust: 0.1,
        hover_thrust: 0.5,
        max_thrust: 0.9,
    };

    /// Spanning `envelope`'s command limits, split at its mid-thrust until a world model
    /// identifies the hover thrust.
    pub fn spanning(envelope: &crate::safety::Envelope) -> Self {
        Self {
            max_rate_rad_s: envelope.max_rate_rad_s,
            min_thrust: envelope.min_thrust,
            hover_thrust: 0.5 * (envelope.min_thrust + envelope.max_thrust),
            max_thrust: envelope.max_thrust,
        }
    }

    /// The command `[p, q, r, thrust]` for outputs `u` in `[-1, 1]`.
    pub fn command(&self, u: &[f64; ACTION]) -> [f64; ACTION] {
        let thrust = if u[3] >= 0.0 {
            self.hover_thrust + u[3] * (self.max_thrust - self.hover_thrust)
        } else {
            self.hover_thrust + u[3] * (self.hover_thrust - self.min_thrust)
        };
        [
            u[0] * self.max_rate_rad_s,
            u[1] * self.max_rate_rad_s,
            u[2] * self.max_rate_rad_s,
            thrust,
        ]
    }

    /// [`ActionScale::command`] for a batch `[B, 4]`.
    pub fn command_t(&self, u: &Tensor<2>) -> Tensor<2> {
        let rates = u.clone().narrow(1, 0, 3) * self.max_rate_rad_s;
        let t = u.clone().narrow(1, 3, 1);
        let up = t.clone().clamp_min(0.0) * (self.max_thrust - self.hover_thrust);
        let down = t.clamp_max(0.0) * (self.hover_thrust - self.min_thrust);
        Tensor::cat(vec![rates, up + down + self.hover_thrust], 1)
    }

    /// The outputs in `[-1, 1]` that give `command` (the inverse of [`ActionScale::command`]).
    pub fn outputs(&self, command: &[f64; ACTION]) -> [f64; ACTION] {
        let t = command[3] - self.hover_thrust;
        let thrust = if t >= 0.0 {
            t / (self.max_thrust - self.hover_thrust)
        } else {
            t / (self.hover_thrust - self.min_thrust)
        };
        [
            command[0] / self.max_rate_rad_s,
            command[1] / self.max_rate_rad_s,
            command[2] / self.max_rate_rad_s,
            thrust,
        ]
        .map(|v| v.clamp(-1.0, 1.0))
    }
}

/// What the policy sees of `state` while asked for `command`, its previous outputs
/// `previous` (in `[-1, 1]`): the velocity error and the command in the heading frame,
/// roll and pitch, the heading error as sine and cosine, the body rates, the previous
/// outputs.
pub fn observe(
    state: &EulerState,
    command: &Command,
    previous: &[f64; ACTION],
) -> [f64; OBSERVATION] {
    let v = command.velocity_ned_m_s;
    let mut out = [0.0; OBSERVATION];
    rows::observe(
        &state.to_array(),
        &[v.x, v.y, v.z, command.yaw_rad],
        previous,
        &mut out,
    );
    out
}

/// The velocity of states `x` `[B, 12]` in the frame turned by roll and pitch only (the
/// heading frame) `[B, 3]`: `Ry(pitch) Rx(roll) v_body`.
fn heading_velocity(x: &Tensor<2>) -> Tensor<2> {
    let v = |i: usize| x.clone().narrow(1, 3 + i, 1);
    let (vx, vy, vz) = (v(0), v(1), v(2));
    let roll = x.clone().narrow(1, 6, 1);
    let pitch = x.clone().narrow(1, 7, 1);
    let (sr, cr) = (roll.clone().sin(), roll.cos());
    let (sp, cp) = (pitch.clone().sin(), pitch.cos());
    // Rx(roll): (vx, cr vy - sr vz, sr vy + cr vz); then Ry(pitch).
    let uy = cr.clone() * vy.clone() - sr.clone() * vz.clone();
    let uz = sr * vy + cr * vz;
    let hx = cp.clone() * vx.clone() + sp.clone() * uz.clone();
    let hz = cp * uz - sp * vx;
    Tensor::cat(vec![hx, uy, hz], 1)
}

/// Commands as a batch: NED velocity then yaw `[B, 4]`, held over an imagined rollout.
pub fn command_rows(commands: &[Command]) -> Vec<f32> {
    commands
        .iter()
        .flat_map(|c| {
            let v = c.velocity_ned_m_s;
            [v.x, v.y, v.z, c.yaw_rad].map(|x| x as f32)
        })
        .collect()
}

/// [`observe`] for a batch: states `[B, 12]`, commands `[B, 4]` (NED velocity, yaw),
/// previous outputs `[B, 4]`.
pub fn observe_t(x: &Tensor<2>, command: &Tensor<2>, previous: &Tensor<2>) -> Tensor<2> {
    let yaw = x.clone().narrow(1, 8, 1);
    let (s, c) = (yaw.clone().sin(), yaw.clone().cos());
    let cn = command.clone().narrow(1, 0, 1);
    let ce = command.clone().narrow(1, 1, 1);
    let cd = command.clone().narrow(1, 2, 1);
    // Rz(-yaw) of the command.
    let wanted = Tensor::cat(
        vec![
            c.clone() * cn.clone() + s.clone() * ce.clone(),
            c * ce - s * cn,
            cd,
        ],
        1,
    );
    let error = (heading_velocity(x) - wanted.clone()) / VELOCITY_ERROR_M_S;
    let yaw_error = yaw - command.clone().narrow(1, 3, 1);
    Tensor::cat(
        vec![
            error,
            wanted / COMMAND_M_S,
            x.clone().narrow(1, 6, 2),
            yaw_error.clone().sin(),
            yaw_error.cos(),
            x.clone().narrow(1, 9, 3) / RATE_RAD_S,
            previous.clone(),
        ],
        1,
    )
}

/// Where the envelope's cost begins: this share of each limit (the supervisor re-engages
/// inside 0.6 of it, so an actor kept below 0.7 flies where it is handed the vehicle).
pub const ENVELOPE_MARGIN: f64 = 0.7;

/// The envelope's limits on the state, which the supervisor hands back at: imagination
/// charges for nearing them ([`CostWeights::envelope`]).
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(default)]
pub struct Bounds {
    /// Largest roll or pitch \[rad].
    pub max_tilt_rad: f64,
    /// Largest body rate measured, per axis [rad/s].
    pub max_rate_rad_s: f64,
    /// Largest speed [m/s]: charged like tilt and rates, or the policy overshoots its
    /// steps past it.
    pub max_speed_m_s: f64,
}

impl Bounds {
    pub fn of(limits: &crate::safety::Limits) -> Self {
        Self {
            max_tilt_rad: limits.max_tilt_rad,
            max_rate_rad_s: limits.max_measured_rate_rad_s,
            max_speed_m_s: limits.max_speed_m_s,
        }
    }
}

impl Default for Bounds {
    /// The default envelope's.
    fn default() -> Self {
        Self::of(&crate::safety::Limits::default())
    }
}

/// What the task costs, term by term; the reward is minus their weighted sum.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CostWeights {
    /// Per (m/s)^2 of velocity error.
    pub velocity: f64,
    /// Per unit of `1 - cos(heading error)`.
    pub heading: f64,
    /// Per unit of squared output (the outputs are in `[-1, 1]`): control effort.
    pub effort: f64,
    /// Per unit of squared change of the outputs from one step to the next: roughness.
    pub roughness: f64,
    /// Per unit of the world model's disagreement (0..1): what keeps the actor where the
    /// model knows the vehicle.
    pub disagreement: f64,
    /// Per unit of the squared share by which roll, pitch, each body rate and the speed
    /// pass [`ENVELOPE_MARGIN`] of `bounds` (1 at the limit), summed.
    pub envelope: f64,
    pub bounds: Bounds,
}

/// The reward `[B, 1]` of stepping to the state observed as `observed` `[B, 17]` (what
/// [`observe_t`] makes of it and of its command) with outputs `u` `[B, 4]` after
/// `previous` `[B, 4]`, the model disagreeing by `disagreement` `[B, 1]`.
pub fn reward_t(
    weights: &CostWeights,
    observed: &Tensor<2>,
    u: &Tensor<2>,
    previous: &Tensor<2>,
    disagreement: &Tensor<2>,
) -> Tensor<2> {
    let error = observed.clone().narrow(1, 0, 3) * VELOCITY_ERROR_M_S;
    let heading = observed.clone().narrow(1, 9, 1).neg() + 1.0;
    let past = |values: Tensor<2>, limit: f64| {
        let begins = ENVELOPE_MARGIN * limit;
        ((values.abs() - begins).clamp_min(0.0) / (limit - begins))
            .square()
            .sum_dim(1)
    };
    let velocity = error.clone() + observed.clone().narrow(1, 3, 3) * COMMAND_M_S;
    // The square root's gradient is unbounded at zero (a hover): kept off it.
    let speed = (velocity.square().sum_dim(1) + 1e-6).sqrt();
    let envelope = past(
        observed.clone().narrow(1, 6, 2),
        weights.bounds.max_tilt_rad,
    ) + past(
        observed.clone().narrow(1, 10, 3) * RATE_RAD_S,
        weights.bounds.max_rate_rad_s,
    ) + past(speed, weights.bounds.max_speed_m_s);
    let cost = error.square().sum_dim(1) * weights.velocity
        + heading * weights.heading
        + u.clone().square().sum_dim(1) * weights.effort
        + (u.clone() - previous.clone()).square().sum_dim(1) * weights.roughness
        + disagreement.clone() * weights.disagreement
        + envelope * weights.envelope;
    cost.neg()
}

/// The NED velocity of `state`.
pub fn velocity_ned(state: &EulerState) -> Vector3<f64> {
    let e = state.euler_rad;
    UnitQuaternion::from_euler_angles(e.x, e.y, e.z) * state.velocity_body_m_s
}

#[cfg(test)]
mod tests {
    use super::*;
    use burn::tensor::TensorData;

    fn row(values: &[f32]) -> Tensor<2> {
        Tensor::from_data(
            TensorData::new(values.to_vec(), [1, values.len()]),
            &crate::model::device(),
        )
    }

    /// A state as the row the world model reads.
    fn state_row(state: &EulerState) -> [f32; crate::model::STATE] {
        state.to_array().map(|v| v as f32)
    }

    #[test]
    fn the_imagined_observation_is_the_flown_one() {
        let state = EulerState::from_array(&[
            1.0, -2.0, -5.0, 3.0, -0.5, 0.4, 0.2, -0.15, 2.5, 0.3, -0.2, 0.1,
        ]);
        let command = Command {
            velocity_ned_m_s: Vector3::new(-1.0, 4.0, 0.5),
            yaw_rad: 2.0,
        };
        let previous = [0.1, -0.2, 0.3, -0.4];
        let flown = observe(&state, &command, &previous);
        let imagined = observe_t(
            &row(&state_row(&state)),
            &row(&command_rows(&[command])),
            &row(&previous.map(|v| v as f32)),
        )
        .into_data()
        .try_to_vec::<f32>()
        .unwrap();
        for (i, (f, m)) in flown.iter().zip(&imagined).enumerate() {
            assert!((f - f64::from(*m)).abs() < 1e-5, "{i}: {f} vs {m}");
        }
        // The error is the NED velocity's, turned: its length is the same.
        let error = (velocity_ned(&state) - command.velocity_ned_m_s).norm();
        let seen = Vector3::new(flown[0], flown[1], flown[2]).norm() * VELOCITY_ERROR_M_S;
        assert!((error - seen).abs() < 1e-9);
    }

    #[test]
    fn the_envelope_costs_nothing_inside_its_margin_and_its_weight_at_the_limit() {
        let bounds = Bounds {
            max_tilt_rad: 0.6,
            max_rate_rad_s: 4.0,
            max_speed_m_s: 6.0,
        };
        let weights = CostWeights {
            velocity: 0.0,
            heading: 0.0,
            effort: 0.0,
            roughness: 0.0,
            disagreement: 0.0,
            envelope: 10.0,
            bounds,
        };
        let hover = Command {
            velocity_ned_m_s: Vector3::zeros(),
            yaw_rad: 0.0,
        };
        let cost_at = |roll: f64, q: f64, forward: f64| {
            let mut x = [0.0; crate::model::STATE];
            x[3] = forward;
            x[6] = roll;
            x[10] = q;
            let state = EulerState::from_array(&x);
            let observed = row(&observe(&state, &hover, &[0.0; ACTION]).map(|v| v as f32));
            let zero = row(&[0.0; ACTION]);
            let reward = reward_t(&weights, &observed, &zero, &zero, &row(&[0.0]));
            -f64::from(reward.into_scalar::<f32>())
        };
        let cost = |roll: f64, q: f64| cost_at(roll, q, 0.0);
        assert_eq!(cost(0.0, 0.0), 0.0);
        assert_eq!(
            cost_at(
                -0.99 * ENVELOPE_MARGIN * 0.6,
                0.99 * ENVELOPE_MARGIN * 4.0,
                0.99 * ENVELOPE_MARGIN * 6.0
            ),
            0.0
        );
        assert!((cost_at(0.0, 0.0, 6.0) - 10.0).abs() < 1e-3);
        assert!((cost(-0.6, 0.0) - 10.0).abs() < 1e-4, "{}", cost(-0.6, 0.0));
        assert!((cost(0.0, 4.0) - 10.0).abs() < 1e-4, "{}", cost(0.0, 4.0));
        // Halfway from the margin to the limit: a quarter.
        let halfway = 0.5 * (1.0 + ENVELOPE_MARGIN) * 0.6;
        assert!((cost(halfway, 0.0) - 2.5).abs() < 1e-4);
    }

    #[test]
    fn outputs_map_to_the_envelope_and_back() {
        let scale = ActionScale::ROUND;
        assert_eq!(scale.command(&[1.0, -1.0, 0.0, 1.0]), [3.0, -3.0, 0.0, 0.9]);
        assert!((scale.command(&[0.0, 0.0, 0.0, -1.0])[3] - 0.1).abs() < 1e-12);
        let u = [0.2, -0.7, 0.9, -0.25];
        let back = scale.outputs(&scale.command(&u));
        for (a, b) in u.iter().zip(back) {
            assert!((a - b).abs() < 1e-12);
        }
        let batch = scale
            .command_t(&row(&u.map(|v| v as f32)))
            .into_data()
            .try_to_vec::<f32>()
            .unwrap();
        for (a, b) in scale.command(&u).iter().zip(batch) {
            assert!((a - f64::from(b)).abs() < 1e-6);
        }
    }
}
