//! The physics-informed world model: an MLP predicts the net body force and moment from the
//! state and action; the known 6-DOF equations and an RK4 step turn them into the next
//! state, all in tensor ops, so the rollout loss trains the MLP through the integrator.

use burn::module::Module;
use burn::tensor::{Device, Tensor};
use rand_chacha::ChaCha8Rng;

use super::layers::Dense;
use super::{ACTION, ModelConfig, RigidBodyTensors, STATE, Scaling, Window};
use crate::dynamics::STANDARD_GRAVITY_M_S2;

/// Angular acceleration one unit of the network's moment output stands for [rad/s^2].
const MOMENT_UNIT_RAD_S2: f64 = 20.0;

/// Mass properties, the model's known physics.
#[derive(Debug, Clone, PartialEq)]
pub struct Body {
    pub mass_kg: f64,
    pub inertia_kg_m2: nalgebra::Matrix3<f64>,
}

#[derive(Module, Debug)]
pub struct PhysicsModel {
    layers: Vec<Dense>,
    #[module(skip)]
    scaling: Scaling,
    #[module(skip)]
    body: Body,
    action_memory: usize,
}

impl PhysicsModel {
    pub fn new(
        config: &ModelConfig,
        scaling: &Scaling,
        rng: &mut ChaCha8Rng,
        device: &Device,
    ) -> Self {
        let h = config.hidden;
        // The last layer starts small with a bias of one weight of thrust up the body:
        // an untrained model hovers instead of falling, which keeps early rollouts in the
        // range the data covers.
        let layers = vec![
            Dense::new(
                STATE + ACTION * (1 + config.action_memory),
                h,
                1.0,
                &[],
                rng,
                device,
            ),
            Dense::new(h, h, 1.0, &[], rng, device),
            Dense::new(h, 6, 0.1, &[0.0, 0.0, -1.0, 0.0, 0.0, 0.0], rng, device),
        ];
        Self {
            layers,
            action_memory: config.action_memory,
            scaling: scaling.clone(),
            body: Body {
                mass_kg: config.mass_kg,
                inertia_kg_m2: nalgebra::Matrix3::from_fn(|r, c| config.inertia_kg_m2[r][c]),
            },
        }
    }

    /// The network's layers for one rollout, as (weight, bias) with the input
    /// normalisation folded into the first and the output units into the last, so each
    /// step pays for neither. Position and yaw are masked out of the input: the forces on
    /// a multirotor in still air do not depend on where it is or which way it points.
    fn folded_layers(&self, device: &Device) -> Vec<(Tensor<2>, Option<Tensor<2>>)> {
        let mut scale: Vec<f32> = self
            .scaling
            .std
            .iter()
            .enumerate()
            .map(|(i, s)| if i < 3 || i == 8 { 0.0 } else { 1.0 / s })
            .collect();
        let mut mean = self.scaling.mean.clone();
        for _ in 0..self.action_memory {
            scale.extend_from_within(STATE..STATE + ACTION);
            mean.extend_from_slice(&self.scaling.mean[STATE..STATE + ACTION]);
        }
        let offset: Vec<f32> = mean.iter().zip(&scale).map(|(m, s)| m * s).collect();
        let weight = self.body.mass_kg * STANDARD_GRAVITY_M_S2;
        let j = self.body.inertia_kg_m2;
        let units = [
            weight,
            weight,
            weight,
            j[(0, 0)] * MOMENT_UNIT_RAD_S2,
            j[(1, 1)] * MOMENT_UNIT_RAD_S2,
            j[(2, 2)] * MOMENT_UNIT_RAD_S2,
        ]
        .map(|v| v as f32);
        let last = self.layers.len() - 1;
        self.layers
            .iter()
            .enumerate()
            .map(|(i, layer)| {
                let (mut w, mut b) = layer.parts();
                if i == 0 {
                    // x W + b on normalised x = (raw - mean) / std.
                    let column: Tensor<2> = Scaling::row(&scale, device).reshape([scale.len(), 1]);
                    b = b - Scaling::row(&offset, device).matmul(w.clone());
                    w = w * column;
                }
                if i == last {
                    let units = Scaling::row(&units, device);
                    w = w * units.clone();
                    b = b * units;
                }
                if i == 0 {
                    // The first layer's bias rides on a column of ones in its input.
                    (Tensor::cat(vec![w, b], 0), None)
                } else {
                    (w, Some(b))
                }
            })
            .collect()
    }

    pub fn body(&self) -> &Body {
        &self.body
    }

    pub fn rollout(&self, window: &Window) -> Tensor<3> {
        let device = window.start.device();
        let rigid = RigidBodyTensors::new(self.body.mass_kg, &self.body.inertia_kg_m2, &device);
        let one = Tensor::ones([window.batch(), 1], &device);
        self.rollout_with(window, |x, wrench, dt, _| {
            rigid.rk4_step(x, wrench, dt, &one)
        })
    }

    /// The rollout with `step(state, wrench, dt, body)` as the integrator (the benchmark
    /// times the term-by-term equations through here).
    pub fn rollout_with(
        &self,
        window: &Window,
        step: impl Fn(Tensor<2>, &Tensor<2>, &Tensor<2>, &Body) -> Tensor<2>,
    ) -> Tensor<3> {
        let device = window.start.device();
        let (b, t) = (window.batch(), window.horizon());
        let layers = self.folded_layers(&device);
        let one = Tensor::ones([b, 1], &device);
        let last = layers.len() - 1;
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
        let mut x = window.start.clone();
        let mut states = Vec::with_capacity(t);
        for (action, dt) in actions.into_iter().zip(dts) {
            let action: Tensor<2> = action.reshape([b, ACTION]);
            let dt: Tensor<2> = dt.reshape([b, 1]);
            let mut parts = vec![x.clone(), action.clone()];
            parts.extend(previous.iter().cloned());
            parts.push(one.clone());
            if self.action_memory > 0 {
                previous.pop_back();
                previous.push_front(action);
            }
            let input = Tensor::cat(parts, 1);
            let wrench = layers.iter().enumerate().fold(input, |h, (i, (w, bias))| {
                let y = match bias {
                    Some(bias) => h.matmul(w.clone()) + bias.clone(),
                    None => h.matmul(w.clone()),
                };
                if i == last { y } else { y.clamp(-1.0, 1.0) }
            });
            x = step(x, &wrench, &dt, &self.body);
            states.push(x.clone());
        }
        Tensor::stack(states, 1)
    }
}
