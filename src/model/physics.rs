//! The physics-informed world model: a nominal model (thrust, drag and the rate loop's
//! first-order response, identified by least squares from the replay: `model::identify`)
//! gives the net body force and moment, an MLP adds a bounded residual to them, and the
//! known 6-DOF equations and an RK4 step turn them into the next state, all in tensor
//! ops, so the rollout loss trains the MLP through the integrator (NeuroBEM and KNODE's
//! structure). With the residual at zero it is the nominal model.

use burn::module::Module;
use burn::tensor::{Device, Tensor};
use rand_chacha::ChaCha8Rng;

use super::layers::EnsembleDense;
use super::nominal::Nominal;
use super::start::Observer;
use super::{ACTION, ModelConfig, RigidBodyTensors, STATE, Scaling, Window};
use crate::dynamics::STANDARD_GRAVITY_M_S2;
use crate::replay::Sequence;

mod fused;
mod imagination;
pub(crate) mod rows;
mod step;
#[cfg(test)]
mod testing;
pub(super) use fused::Fused;
pub use imagination::Imagination;

/// Angular acceleration the residual moment may add at most [rad/s^2].
const MOMENT_UNIT_RAD_S2: f64 = 20.0;
/// Force the residual may add at most, per axis, as a share of the weight.
const FORCE_UNIT_WEIGHTS: f64 = 0.5;

/// Mass properties, the model's known physics.
#[derive(Debug, Clone, PartialEq)]
pub struct Body {
    pub mass_kg: f64,
    pub inertia_kg_m2: nalgebra::Matrix3<f64>,
}

impl Body {
    /// The rigid body the f64 paths (the per-state query, `eval`'s reference) fly.
    ///
    /// # Errors
    /// If the mass properties are not a rigid body's (a validated model's always are).
    pub fn rigid_body(&self) -> Result<crate::dynamics::RigidBody, crate::dynamics::DynamicsError> {
        crate::dynamics::RigidBody::new(self.mass_kg, self.inertia_kg_m2)
    }
}

/// An ensemble of `members` such models that share the nominal part and differ in their
/// residual networks (weights drawn apart, each trained on its own batches): one batched
/// network with a member dimension. A rollout's batch is member-major, `members` blocks
/// of equal size, block `m` flown by member `m`.
#[derive(Module, Debug)]
pub struct PhysicsModel {
    layers: Vec<EnsembleDense>,
    #[module(skip)]
    scaling: Scaling,
    #[module(skip)]
    body: Body,
    #[module(skip)]
    nominal: Nominal,
    action_memory: usize,
    members: usize,
    #[module(skip)]
    spread_scale: f64,
    #[module(skip)]
    residual_scale: f64,
}

impl PhysicsModel {
    pub fn new(
        config: &ModelConfig,
        scaling: &Scaling,
        rng: &mut ChaCha8Rng,
        device: &Device,
    ) -> Self {
        let h = config.hidden;
        // The last layer starts small: an untrained model is nearly the nominal one.
        let n = config.members;
        let layers = vec![
            EnsembleDense::new(
                n,
                STATE + ACTION * (1 + config.action_memory),
                h,
                1.0,
                rng,
                device,
            ),
            EnsembleDense::new(n, h, h, 1.0, rng, device),
            EnsembleDense::new(n, h, 6, 0.1, rng, device),
        ];
        Self {
            layers,
            members: n,
            spread_scale: config.spread_scale,
            residual_scale: config.residual_scale,
            action_memory: config.action_memory,
            scaling: scaling.clone(),
            body: Body {
                mass_kg: config.mass_kg,
                inertia_kg_m2: nalgebra::Matrix3::from_fn(|r, c| config.inertia_kg_m2[r][c]),
            },
            nominal: config
                .nominal
                .clone()
                .unwrap_or_else(|| Nominal::hover_only(config.mass_kg, scaling)),
        }
    }

    /// Members of the ensemble (1: a single model).
    pub fn members(&self) -> usize {
        self.members
    }

    /// What the members' spread is multiplied by ([`ModelConfig::spread_scale`]).
    pub fn spread_scale(&self) -> f64 {
        self.spread_scale
    }

    pub(super) fn set_spread_scale(&mut self, scale: f64) {
        self.spread_scale = scale;
    }

    /// The share of its bound the residual flies at ([`ModelConfig::residual_scale`]).
    pub fn residual_scale(&self) -> f64 {
        self.residual_scale
    }

    pub(super) fn set_residual_scale(&mut self, scale: f64) {
        self.residual_scale = scale;
    }

    pub(super) fn set_nominal(&mut self, nominal: Nominal) {
        self.nominal = nominal;
    }

    /// The nominal model under the residual.
    pub fn nominal(&self) -> &Nominal {
        &self.nominal
    }

    /// The network's input normalisation as rows (`(raw - mean) / std` is
    /// `raw * scale - offset`) for the state, the action and the remembered actions.
    ///
    /// The residual sees the body rates and the commands only; position, velocity and
    /// attitude are masked out (scale 0). The body wrench of a multirotor in still air
    /// does not depend on where it is or how it is tilted (gravity is the equations'),
    /// and its dependence on airspeed is the nominal model's drag: a residual that sees
    /// the velocity learns correlations of the hover-heavy replay that it then
    /// extrapolates in forward flight (the guide's `design` page has the figures).
    fn input_normalisation(&self, device: &Device) -> (Tensor<2>, Tensor<2>) {
        let (scale, offset) = self.input_normalisation_values();
        (Scaling::row(&scale, device), Scaling::row(&offset, device))
    }

    /// [`PhysicsModel::input_normalisation`]'s rows as numbers: the scale, the offset.
    pub(super) fn input_normalisation_values(&self) -> (Vec<f32>, Vec<f32>) {
        let mut scale: Vec<f32> = self
            .scaling
            .std
            .iter()
            .enumerate()
            .map(|(i, s)| if i < 9 { 0.0 } else { 1.0 / s })
            .collect();
        let mut mean = self.scaling.mean.clone();
        for _ in 0..self.action_memory {
            scale.extend_from_within(STATE..STATE + ACTION);
            mean.extend_from_slice(&self.scaling.mean[STATE..STATE + ACTION]);
        }
        let offset: Vec<f32> = mean.iter().zip(&scale).map(|(m, s)| m * s).collect();
        (scale, offset)
    }

    /// The most the residual adds: a share of the weight on each force axis, an angular
    /// acceleration's worth of moment on each moment axis.
    fn residual_bound(&self, device: &Device) -> Tensor<2> {
        Scaling::row(&self.residual_bound_values().map(|v| v as f32), device)
    }

    /// [`PhysicsModel::residual_bound`] per axis: force F, R, D \[N], moment [N m], at the
    /// [`PhysicsModel::residual_scale`] it flies at.
    pub(super) fn residual_bound_values(&self) -> [f64; 6] {
        let share = self.residual_scale;
        let weight = self.body.mass_kg * STANDARD_GRAVITY_M_S2 * FORCE_UNIT_WEIGHTS * share;
        let j = self.body.inertia_kg_m2 * share;
        [
            weight,
            weight,
            weight,
            j[(0, 0)] * MOMENT_UNIT_RAD_S2,
            j[(1, 1)] * MOMENT_UNIT_RAD_S2,
            j[(2, 2)] * MOMENT_UNIT_RAD_S2,
        ]
    }

    /// The residual network's layers, each member's weights `[in, out]` and bias `[out]`
    /// as numbers, `[member][layer]`.
    pub(super) fn layer_values(&self) -> Vec<Vec<(Vec<f32>, Vec<f32>)>> {
        let layers: Vec<(Vec<f32>, Vec<f32>, [usize; 3])> = self
            .layers
            .iter()
            .map(|layer| {
                let (w, b) = layer.parts();
                let dims = w.dims();
                (super::numbers(w), super::numbers(b), dims)
            })
            .collect();
        (0..self.members)
            .map(|m| {
                layers
                    .iter()
                    .map(|(w, b, [_, inputs, outputs])| {
                        let n = inputs * outputs;
                        (
                            w[m * n..(m + 1) * n].to_vec(),
                            b[m * outputs..(m + 1) * outputs].to_vec(),
                        )
                    })
                    .collect()
            })
            .collect()
    }

    /// Where each of `sequences`' rollouts starts `[B, 12]`: the observer's estimate from
    /// the `history` before it ([`super::start`]). `None` for a body that is not a rigid
    /// body's (a validated model's always is).
    pub fn starts(&self, sequences: &[Sequence], history: usize) -> Option<Vec<f32>> {
        let body = self.body.rigid_body().ok()?;
        let observer = Observer::new(&self.nominal, &body);
        Some(
            sequences
                .iter()
                .flat_map(|s| observer.estimate(&s[..=history]).map(|v| v as f32))
                .collect(),
        )
    }

    pub fn action_memory(&self) -> usize {
        self.action_memory
    }

    pub fn body(&self) -> &Body {
        &self.body
    }

    pub fn rollout(&self, window: &Window) -> Tensor<3> {
        let device = window.start.device();
        let (b, t) = (window.batch(), window.horizon());
        assert!(
            b.is_multiple_of(self.members),
            "a rollout's batch ({b}) is {} members' blocks",
            self.members
        );
        let net = self.prepare(&device);
        let actions = window.actions.clone().split(1, 1);
        let dts = window.dt.clone().split(1, 1);
        // The previous actions, newest first, from the window's history.
        let h = window.history.dims()[1];
        let mut previous: std::collections::VecDeque<Tensor<2>> = (0..self.action_memory)
            .map(|k| {
                window
                    .history
                    .clone()
                    .narrow(1, h - 1 - k, 1)
                    .narrow(2, STATE, ACTION)
                    .reshape([b, ACTION])
            })
            .collect();
        let rigid = RigidBodyTensors::new(self.body.mass_kg, &self.body.inertia_kg_m2, &device);
        let one = Tensor::ones([b, 1], &device);
        let mut x = window.start.clone();
        let mut states = Vec::with_capacity(t);
        for (action, dt) in actions.into_iter().zip(dts) {
            let action: Tensor<2> = action.reshape([b, ACTION]);
            let dt: Tensor<2> = dt.reshape([b, 1]);
            let before = previous.front().unwrap_or(&action);
            let prior = net.nominal.wrench(&x, &action, before, &dt);
            let input = net.input(&x, &action, previous.iter());
            if self.action_memory > 0 {
                previous.pop_back();
                previous.push_front(action);
            }
            let width = input.dims()[1];
            let input: Tensor<3> = input.reshape([self.members, b / self.members, width]);
            let residual: Tensor<2> = net.residual(input).reshape([b, 6]);
            let wrench = prior + residual * net.bound.clone();
            x = rigid.rk4_step(x, &wrench, &dt, &one);
            states.push(x.clone());
        }
        Tensor::stack(states, 1)
    }
}

impl PhysicsModel {
    /// The network's parts as tensors on `device`, once per rollout.
    fn prepare(&self, device: &Device) -> Net {
        let (scale, offset) = self.input_normalisation(device);
        Net {
            layers: self.layers.iter().map(EnsembleDense::parts).collect(),
            scale,
            offset,
            bound: self.residual_bound(device),
            nominal: NominalTensors::new(&self.nominal, &self.body, device),
        }
    }
}

/// The residual network and the nominal model as tensors.
struct Net {
    layers: Vec<(Tensor<3>, Tensor<3>)>,
    scale: Tensor<2>,
    offset: Tensor<2>,
    bound: Tensor<2>,
    nominal: NominalTensors,
}

impl Net {
    /// The normalised input `[B, in]`: the state, the action, then the previous actions.
    fn input<'a>(
        &self,
        x: &Tensor<2>,
        action: &Tensor<2>,
        previous: impl Iterator<Item = &'a Tensor<2>>,
    ) -> Tensor<2> {
        let mut parts = vec![x.clone(), action.clone()];
        parts.extend(previous.cloned());
        Tensor::cat(parts, 1) * self.scale.clone() - self.offset.clone()
    }

    /// Each member's residual in `[-1, 1]` `[N, rows, 6]` from its inputs `[N, rows, in]`.
    fn residual(&self, input: Tensor<3>) -> Tensor<3> {
        let last = self.layers.len() - 1;
        self.layers
            .iter()
            .enumerate()
            .fold(input, |h, (i, (w, bias))| {
                let y = h.matmul(w.clone()) + bias.clone();
                if i == last {
                    y.tanh()
                } else {
                    super::ops::unit_clamp(y)
                }
            })
    }
}

/// The nominal model as row tensors, for a batch of states at once.
struct NominalTensors {
    /// `[0, 0, -k]`: the thrust command's body force.
    thrust: Tensor<2>,
    drag_linear: Tensor<2>,
    drag_quadratic: Tensor<2>,
    /// The rate loop's gain on the period's setpoint, and on the one before.
    rate_gain_now: Tensor<2>,
    rate_lag_gain: Tensor<2>,
    /// `1 / tau` per axis.
    rate_bandwidth: Tensor<2>,
    /// The steady disturbance ([`Nominal::force_offset_n`], [`Nominal::rate_offset_rad_s`]).
    force_offset: Tensor<2>,
    rate_offset: Tensor<2>,
    /// The inertia, transposed, so a row of angular accelerations times it is the moment.
    inertia_t: Tensor<2>,
}

impl NominalTensors {
    fn new(nominal: &Nominal, body: &Body, device: &Device) -> Self {
        let row = |v: [f64; 3]| Scaling::row(&v.map(|x| x as f32), device);
        let j = body.inertia_kg_m2.transpose();
        let inertia: Vec<f32> = (0..3)
            .flat_map(|r| (0..3).map(move |c| j[(r, c)] as f32))
            .collect();
        Self {
            thrust: row([0.0, 0.0, -nominal.thrust_n]),
            drag_linear: row(nominal.drag_linear_n_s_m),
            drag_quadratic: row(nominal.drag_quadratic_n_s2_m2),
            rate_gain_now: row(nominal.rate_gain_now()),
            rate_lag_gain: row(nominal.rate_lag_gain),
            rate_bandwidth: row(nominal.rate_time_constant_s.map(|tau| 1.0 / tau)),
            force_offset: row(nominal.force_offset_n),
            rate_offset: row(nominal.rate_offset_rad_s),
            inertia_t: Scaling::row(&inertia, device).reshape([3, 3]),
        }
    }

    /// The nominal force and moment `[B, 6]` at `x` under `action`, held over `dt`, after
    /// `before` (the action of the period before: `action` again where none is kept). The
    /// moment is the one that brings each rate exactly where its first-order response
    /// would be at the end of the step: a moment from the rate at the step's start alone
    /// would overshoot whenever the grid period is longer than the loop's time constant.
    fn wrench(
        &self,
        x: &Tensor<2>,
        action: &Tensor<2>,
        before: &Tensor<2>,
        dt: &Tensor<2>,
    ) -> Tensor<2> {
        let v = x.clone().narrow(1, 3, 3);
        let rates = x.clone().narrow(1, 9, 3);
        let setpoint = action.clone().narrow(1, 0, 3) * self.rate_gain_now.clone()
            + before.clone().narrow(1, 0, 3) * self.rate_lag_gain.clone()
            + self.rate_offset.clone();
        let thrust = action.clone().narrow(1, 3, 1);
        let force = thrust.matmul(self.thrust.clone()) + self.force_offset.clone()
            - v.clone() * self.drag_linear.clone()
            - v.clone() * v.abs() * self.drag_quadratic.clone();
        let settled = (dt
            .clone()
            .matmul(self.rate_bandwidth.clone())
            .neg()
            .exp()
            .neg()
            + 1.0)
            / dt.clone();
        let acceleration = (setpoint - rates) * settled;
        let moment = acceleration.matmul(self.inertia_t.clone());
        Tensor::cat(vec![force, moment], 1)
    }
}

#[cfg(test)]
mod tests;
