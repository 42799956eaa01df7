//! The physics ensemble one state at a time, in plain `f64` without burn: what the control
//! loop can afford every period (the supervisor's "model uncertain", a policy's step of
//! imagination). Its physics is the model's own (`physics::rows`, in `f64`),
//! the same maths as the batched rollout in [`super::physics`]: a test holds the two
//! together.
//!
//! A tensor library's per-op cost is the wrong tool for one state: a batched rollout step
//! is hundreds of ops, each microseconds of bookkeeping, while the arithmetic of one state
//! through five small networks and an RK4 step is a few tens of thousands of flops.

use super::physics::rows::RowPhysics;
use super::{ACTION, PhysicsModel, STATE};

/// One layer of one member: weights row-major `[in][out]`, bias `[out]`.
#[derive(Debug, Clone)]
struct Layer {
    weight: Vec<f64>,
    bias: Vec<f64>,
}

impl Layer {
    fn outputs(&self) -> usize {
        self.bias.len()
    }

    fn apply(&self, input: &[f64], output: &mut Vec<f64>) {
        output.clear();
        output.extend_from_slice(&self.bias);
        let width = self.outputs();
        for (i, x) in input.iter().enumerate() {
            let row = &self.weight[i * width..(i + 1) * width];
            for (o, w) in output.iter_mut().zip(row) {
                *o += x * w;
            }
        }
    }
}

/// A snapshot of a physics model (an ensemble or one member) to query state by state.
#[derive(Debug, Clone)]
pub struct Query {
    members: Vec<Vec<Layer>>,
    scale: Vec<f64>,
    offset: Vec<f64>,
    bound: [f64; 6],
    physics: RowPhysics<f64>,
    /// What `physics` flies, and on which body (to fly another nominal model).
    nominal: super::nominal::Nominal,
    body: super::physics::Body,
    action_memory: usize,
    spread_scale: f64,
}

/// What the ensemble says one step ahead.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct OneStep {
    /// The members' mean next state.
    pub mean: [f64; STATE],
    /// Their spread (standard deviation, times the model's calibrated
    /// [`super::ModelConfig::spread_scale`]) per component.
    pub spread: [f64; STATE],
    /// How far the members' residual wrenches disagree: the RMS over the six axes of their
    /// standard deviation, as a share of the most a residual may add (0: one mind; the
    /// residuals are bounded, so at most 1).
    pub disagreement: f64,
}

impl Query {
    pub fn new(model: &PhysicsModel) -> Self {
        let (scale, offset) = model.input_normalisation_values();
        let widen = |v: Vec<f32>| v.into_iter().map(f64::from).collect::<Vec<f64>>();
        let body = model.body();
        Self {
            members: model
                .layer_values()
                .into_iter()
                .map(|layers| {
                    layers
                        .into_iter()
                        .map(|(weight, bias)| Layer {
                            weight: widen(weight),
                            bias: widen(bias),
                        })
                        .collect()
                })
                .collect(),
            scale: widen(scale),
            offset: widen(offset),
            bound: model.residual_bound_values(),
            physics: RowPhysics::new(model.nominal(), body.mass_kg, &body.inertia_kg_m2),
            nominal: model.nominal().clone(),
            body: body.clone(),
            action_memory: model.action_memory(),
            spread_scale: model.spread_scale(),
        }
    }

    /// The nominal model under the residual.
    pub fn nominal(&self) -> &super::nominal::Nominal {
        &self.nominal
    }

    /// The same residual over `nominal` (the online identification's estimate) in place
    /// of the one the model was trained over.
    pub fn with_nominal(&self, nominal: &super::nominal::Nominal) -> Self {
        Self {
            physics: RowPhysics::new(nominal, self.body.mass_kg, &self.body.inertia_kg_m2),
            nominal: nominal.clone(),
            ..self.clone()
        }
    }

    pub fn members(&self) -> usize {
        self.members.len()
    }

    /// Previous actions the model reads beside the current one.
    pub fn action_memory(&self) -> usize {
        self.action_memory
    }

    /// Every member's step of `dt` seconds from `state` under `action`, with `previous`
    /// the actions before it, newest first (missing ones count as `action`).
    pub fn step(
        &self,
        state: &[f64; STATE],
        action: &[f64; ACTION],
        previous: &[[f64; ACTION]],
        dt: f64,
    ) -> OneStep {
        let mut raw = Vec::with_capacity(STATE + ACTION * (1 + self.action_memory));
        raw.extend_from_slice(state);
        raw.extend_from_slice(action);
        for k in 0..self.action_memory {
            raw.extend_from_slice(previous.get(k).unwrap_or(action));
        }
        let input: Vec<f64> = raw
            .iter()
            .zip(self.scale.iter().zip(&self.offset))
            .map(|(x, (s, o))| x * s - o)
            .collect();
        let before = match self.action_memory {
            0 => action,
            _ => previous.first().unwrap_or(action),
        };
        let (prior, _) = self.physics.prior(state, action, before, dt);
        let n = self.members() as f64;
        let (mut sum, mut square) = ([0.0; STATE], [0.0; STATE]);
        let (mut r_sum, mut r_square) = ([0.0; 6], [0.0; 6]);
        let (mut h, mut next) = (Vec::new(), Vec::new());
        for layers in &self.members {
            h.clone_from(&input);
            for (i, layer) in layers.iter().enumerate() {
                layer.apply(&h, &mut next);
                let last = i + 1 == layers.len();
                for v in &mut next {
                    *v = if last { v.tanh() } else { v.clamp(-1.0, 1.0) };
                }
                std::mem::swap(&mut h, &mut next);
            }
            let wrench: [f64; 6] = std::array::from_fn(|a| prior[a] + h[a] * self.bound[a]);
            for (axis, r) in h.iter().enumerate() {
                r_sum[axis] += r;
                r_square[axis] += r * r;
            }
            let after = self.physics.rk4(state, &wrench, dt, &mut [[0.0; STATE]; 3]);
            for c in 0..STATE {
                sum[c] += after[c];
                square[c] += after[c] * after[c];
            }
        }
        let deviation = |sum: f64, square: f64| (square / n - (sum / n).powi(2)).max(0.0).sqrt();
        let disagreement = ((0..6)
            .map(|a| deviation(r_sum[a], r_square[a]).powi(2))
            .sum::<f64>()
            / 6.0)
            .sqrt();
        OneStep {
            mean: sum.map(|s| s / n),
            spread: std::array::from_fn(|c| deviation(sum[c], square[c]) * self.spread_scale),
            disagreement,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::synthetic::synthetic_buffer;
    use crate::model::train::{TrainConfig, Trainer};
    use crate::model::{ModelConfig, ModelKind, Scaling, Window, WorldModel};
    use crate::replay::ReplayBuffer;

    fn values(t: burn::tensor::Tensor<3>) -> Vec<f32> {
        t.into_data().try_to_vec::<f32>().unwrap()
    }

    /// A trainer of a small five-member ensemble on `buffer`, its prior the weight alone
    /// (so that the residual has the rate loop and the drag to learn).
    fn ensemble(buffer: &ReplayBuffer, updates: u64) -> Trainer {
        let model = ModelConfig {
            hidden: 32,
            history: 4,
            action_memory: 2,
            seed: 11,
            ..ModelConfig::new(ModelKind::Physics)
        };
        let train = TrainConfig {
            updates,
            batch: 16,
            horizon: 8,
            horizon_start: 4,
            learning_rate: 3e-3,
            seed: 2,
            ..TrainConfig::default()
        };
        let model = model.identified(buffer);
        Trainer::new(model, train, Scaling::from_normaliser(buffer.normaliser()))
    }

    fn query(model: &WorldModel) -> Query {
        model.query().expect("the physics model has a query")
    }

    #[test]
    fn one_state_at_a_time_is_the_batched_ensemble() {
        let buffer = synthetic_buffer(400);
        let mut trainer = ensemble(&buffer, 30);
        for _ in 0..30 {
            trainer.step(&buffer).unwrap();
        }
        let device = trainer.device().clone();
        let mut rng = <rand_chacha::ChaCha8Rng as rand::SeedableRng>::seed_from_u64(4);
        let sequences = buffer.sample_uniform(Window::length(4, 1), 6, &mut rng);
        let window = Window::from_sequences(&sequences, 4, &device);
        let model = trainer.model();
        let batched = model.predict(&window);
        let (mean, spread) = (values(batched.mean), values(batched.spread.unwrap()));
        let query = query(model);
        assert_eq!(query.members(), 5);
        for (i, s) in sequences.iter().enumerate() {
            let previous: Vec<[f64; ACTION]> = (0..query.action_memory())
                .map(|k| s[3 - k].action)
                .collect();
            let one = query.step(&s[4].state, &s[4].action, &previous, s[4].dt_s);
            for c in 0..STATE {
                let (m, d) = (
                    f64::from(mean[i * STATE + c]),
                    f64::from(spread[i * STATE + c]),
                );
                assert!(
                    (one.mean[c] - m).abs() <= 1e-4 * m.abs().max(1.0),
                    "window {i} component {c}: mean {} vs batched {m}",
                    one.mean[c]
                );
                assert!(
                    (one.spread[c] - d).abs() <= 1e-4 + 1e-2 * d,
                    "window {i} component {c}: spread {} vs batched {d}",
                    one.spread[c]
                );
            }
        }
    }

    #[test]
    fn imagination_steps_on_the_mean_residual_and_disagrees_as_the_query_does() {
        let buffer = synthetic_buffer(400);
        let mut trainer = ensemble(&buffer, 30);
        for _ in 0..30 {
            trainer.step(&buffer).unwrap();
        }
        let device = trainer.device().clone();
        let WorldModel::Physics(model) = trainer.model() else {
            unreachable!("a physics trainer")
        };
        let query = query(trainer.model());
        let row = |v: &[f64]| {
            let values: Vec<f32> = v.iter().map(|&x| x as f32).collect();
            burn::tensor::Tensor::<2>::from_data(
                burn::tensor::TensorData::new(values, [1, v.len()]),
                &device,
            )
        };
        let imagination = model.imagination(&device);
        for t in buffer.iter().step_by(97) {
            let previous = [[0.1, -0.2, 0.05, 0.5], [0.0, 0.1, 0.0, 0.48]];
            let one = query.step(&t.state, &t.action, &previous, 0.05);
            let (next, disagreement) = imagination.step(
                row(&t.state),
                &row(&t.action),
                &previous.map(|p| row(&p)),
                &row(&[0.05]),
            );
            let next = values(next.unsqueeze());
            let disagreement = f64::from(values(disagreement.unsqueeze())[0]);
            assert!(
                (disagreement - one.disagreement).abs() <= 1e-4 + 1e-3 * one.disagreement,
                "imagined {disagreement} vs queried {}",
                one.disagreement
            );
            // The mean residual's step is near the members' mean step (not equal: the
            // members each integrate their own wrench).
            for (c, (&have, &want)) in next.iter().zip(&one.mean).enumerate() {
                let have = f64::from(have);
                assert!(
                    (have - want).abs() <= 1e-3 * want.abs().max(1.0),
                    "component {c}: imagined {have} vs queried {want}"
                );
            }
        }
    }

    /// The claim a supervisor leans on: trained, the members agree where the data was and
    /// part ways where it was not. (The residual's last layer starts small, so that an
    /// untrained model is the nominal one: an untrained ensemble agrees everywhere, and
    /// the spread off the data is what training leaves of the members' differences.)
    #[test]
    fn the_spread_is_small_on_the_training_data_and_grows_off_it() {
        let buffer = synthetic_buffer(1200);
        let mut trainer = ensemble(&buffer, 400);
        while !trainer.done() {
            trainer.step(&buffer).unwrap();
        }
        let trained = query(trainer.model());
        let disagreement =
            |x: &[f64; STATE], a: &[f64; ACTION]| trained.step(x, a, &[*a; 2], 0.05).disagreement;
        let on: Vec<f64> = buffer
            .iter()
            .step_by(40)
            .map(|t| disagreement(&t.state, &t.action))
            .collect();
        let on = on.iter().sum::<f64>() / on.len() as f64;
        // Far outside: body rates and commands several times anything flown (the
        // synthetic flight's rates stay within 1 rad/s, its thrust within 0.45..0.55).
        let mut far = buffer.iter().next().unwrap().state;
        far[9..12].copy_from_slice(&[5.0, -4.0, 3.0]);
        let off = disagreement(&far, &[-4.0, 4.0, -2.5, 0.95]);
        assert!(off > 2.5 * on, "off the data {off:.4}, on it {on:.4}");
    }
}
