//! [`PolicyTrainer::update`]'s pass written out by hand, on plain `f32` rows: the imagined
//! rollouts, the returns, the actor's gradient backpropagated through the rewards, the
//! critic's bootstraps and the world model's step, and the critic's regression. An update
//! is a few hundred small operations a step; in burn's graph each pays a few microseconds
//! of bookkeeping whatever its size, which was most of an update's time. The maths is
//! [`PolicyTrainer::update_with`]'s term for term, and a test holds the two together.
//!
//! Time runs forward once, keeping what each step's backward needs, then backward once,
//! newest step first: a step's gradient needs every later step's.

use rand_distr::{Distribution, StandardNormal};

use super::super::nets::{Head, Weights};
use super::super::returns::{lambda_returns_rows, lambda_returns_rows_backward};
use super::super::starts::Starts;
use super::super::task::OBSERVATION;
use super::super::task::rows::{self, Reward, RewardGradient};
use super::{Computed, PolicyTrainer, UpdateStats};
use crate::model::kernel::{self, Layer, Op, matmul};
use crate::model::ops::Saved;
use crate::model::{ACTION, PhysicsModel, STATE};
use crate::telemetry::GRID_HZ;

/// Width of the actor's output: each output's mean, then each one's spread.
const HEAD: usize = 2 * ACTION;

/// One layer's weight and bias gradients, laid out as [`Layer`] holds them.
type LayerGradient = (Vec<f32>, Vec<f32>);

/// A network's layers as numbers, SiLU between them (the actor's and the critic's).
struct Net {
    layers: Vec<Layer>,
}

/// What a forward pass keeps for its backward: each layer's input, and each hidden
/// layer's output before its SiLU.
struct Tape {
    rows: usize,
    inputs: Vec<Vec<f32>>,
    before: Vec<Vec<f32>>,
}

impl Net {
    fn forward(&self, input: Vec<f32>, rows: usize) -> (Vec<f32>, Tape) {
        let (hidden, head) = self.layers.split_at(self.layers.len() - 1);
        let mut tape = Tape {
            rows,
            inputs: vec![input],
            before: Vec::with_capacity(hidden.len()),
        };
        for layer in hidden {
            let z = layer.forward(&tape.inputs[tape.inputs.len() - 1], rows);
            let mut a = Vec::with_capacity(z.len());
            kernel::silu_into(&z, &mut a);
            tape.before.push(z);
            tape.inputs.push(a);
        }
        let out = head[0].forward(&tape.inputs[tape.inputs.len() - 1], rows);
        (out, tape)
    }

    fn zero_gradient(&self) -> Vec<LayerGradient> {
        self.layers
            .iter()
            .map(|l| (vec![0.0; l.weight.len()], vec![0.0; l.bias.len()]))
            .collect()
    }

    /// The gradient of the input from `grad`, the output's (empty unless `to_input`); the
    /// weights' gradient is added to `weights` where given.
    fn backward(
        &self,
        tape: &Tape,
        mut grad: Vec<f32>,
        mut weights: Option<&mut [LayerGradient]>,
        to_input: bool,
    ) -> Vec<f32> {
        let rows = tape.rows;
        for (l, layer) in self.layers.iter().enumerate().rev() {
            if let Some(before) = tape.before.get(l) {
                kernel::silu_backward(before, &mut grad);
            }
            let (inputs, outputs) = (layer.inputs(), layer.outputs());
            if let Some(weights) = weights.as_deref_mut() {
                let (w, b) = &mut weights[l];
                let shape = (inputs, rows, outputs);
                matmul(w, &tape.inputs[l], Op::T, &grad, Op::N, shape, true);
                for row in grad.chunks_exact(outputs) {
                    for (b, g) in b.iter_mut().zip(row) {
                        *b += g;
                    }
                }
            }
            if l == 0 && !to_input {
                return Vec::new();
            }
            let mut input = vec![0.0; rows * inputs];
            let shape = (rows, outputs, inputs);
            matmul(&mut input, &grad, Op::N, &layer.weight, Op::T, shape, false);
            grad = input;
        }
        grad
    }
}

/// What a step of imagination keeps for the backward pass.
struct Step {
    actor: Tape,
    /// The actor's output `[B, 8]`.
    out: Vec<f32>,
    noise: Vec<f32>,
    /// The sample before its clamp to `[-1, 1]`, and after: the outputs flown `[B, 4]`.
    sample: Vec<f32>,
    u: Vec<f32>,
    /// The world model's step: its input rows and what its forward kept.
    input: Vec<f32>,
    saved: Saved,
    rewards: Vec<Reward>,
}

fn symexp(y: f32) -> f32 {
    y.signum() * (y.abs().exp() - 1.0)
}

fn symlog(x: f32) -> f32 {
    x.signum() * x.abs().ln_1p()
}

impl PolicyTrainer {
    /// The losses and gradients of an update, by hand.
    pub(super) fn fused_pass(&mut self, world: &PhysicsModel, starts: &Starts) -> Computed {
        let numbers = |t: &burn::tensor::Tensor<2>| crate::model::numbers(t.clone());
        let (b, horizon) = (starts.batch(), self.config.horizon);
        let n = (b * horizon) as f32;
        let actor = Net {
            layers: self.actor.net().kernel(),
        };
        let critic = Net {
            layers: self.critic.net().kernel(),
        };
        let step = world.step_rows();
        let memory = world.action_memory();
        let width = STATE + ACTION * (1 + memory) + 1;
        let commands = numbers(&starts.commands);
        let remembered: Vec<Vec<f32>> = starts.previous.iter().take(memory).map(numbers).collect();
        let first_previous = numbers(&starts.previous_outputs);
        let costs = self.config.costs(self.bounds);
        let scale = self.scale;
        let dt = (1.0 / GRID_HZ) as f32;
        let from = self.config.saturation_from as f32;

        // Forward.
        let mut states = vec![numbers(&starts.states)];
        let mut observations = vec![vec![0.0; b * OBSERVATION]];
        for r in 0..b {
            rows::observe(
                &states[0][r * STATE..],
                &commands[r * 4..],
                &first_previous[r * ACTION..],
                &mut observations[0][r * OBSERVATION..],
            );
        }
        // The model's commands, step by step (what its action memory reads).
        let mut flown: Vec<Vec<f32>> = Vec::with_capacity(horizon);
        let mut steps: Vec<Step> = Vec::with_capacity(horizon);
        let (mut entropy, mut saturation, mut disagreement) = (0.0f64, 0.0f64, 0.0f64);
        for t in 0..horizon {
            let (out, tape) = actor.forward(observations[t].clone(), b);
            let noise: Vec<f32> = (0..b * ACTION)
                .map(|_| StandardNormal.sample(&mut self.rng))
                .collect();
            let mut sample = vec![0.0; b * ACTION];
            for (r, head) in out.chunks_exact(HEAD).enumerate() {
                let at = r * ACTION..(r + 1) * ACTION;
                let drawn = Head::of(head).sample(&noise[at.clone()], &mut sample[at]);
                entropy += drawn.entropy;
                saturation += drawn.pressing(from);
            }
            let u: Vec<f32> = sample.iter().map(|v| v.clamp(-1.0, 1.0)).collect();
            let mut command = vec![0.0; b * ACTION];
            let mut input = vec![0.0; b * width];
            for r in 0..b {
                let row = &mut input[r * width..(r + 1) * width];
                row[..STATE].copy_from_slice(&states[t][r * STATE..(r + 1) * STATE]);
                let c = &mut command[r * ACTION..(r + 1) * ACTION];
                scale.command_row(&u[r * ACTION..], c);
                row[STATE..STATE + ACTION].copy_from_slice(c);
                for k in 0..memory {
                    let earlier = if t > k {
                        &flown[t - 1 - k]
                    } else {
                        &remembered[k - t]
                    };
                    let at = STATE + ACTION * (1 + k);
                    row[at..at + ACTION].copy_from_slice(&earlier[r * ACTION..(r + 1) * ACTION]);
                }
                row[width - 1] = dt;
            }
            flown.push(command);
            let (output, saved) = step.forward(&input, b);
            let outputs = step.outputs();
            let mut next = vec![0.0; b * STATE];
            let mut reached = vec![0.0; b * OBSERVATION];
            let mut rewards = Vec::with_capacity(b);
            let previous = if t == 0 {
                &first_previous
            } else {
                &steps[t - 1].u
            };
            for r in 0..b {
                let x = &mut next[r * STATE..(r + 1) * STATE];
                x.copy_from_slice(&output[r * outputs..r * outputs + STATE]);
                let o = &mut reached[r * OBSERVATION..(r + 1) * OBSERVATION];
                let (u, p) = (&u[r * ACTION..], &previous[r * ACTION..]);
                rows::observe(x, &commands[r * 4..], u, o);
                let d = output[r * outputs + STATE];
                disagreement += f64::from(d);
                rewards.push(rows::reward(&costs, o, u, p, d));
            }
            states.push(next);
            observations.push(reached);
            steps.push(Step {
                actor: tape,
                out,
                noise,
                sample,
                u,
                input,
                saved,
                rewards,
            });
        }

        // The critic on every observation at once: its value of the states reached
        // bootstraps the returns, and of the states left it is what the critic learns.
        let everything = observations.concat();
        let (values, critic_tape) = critic.forward(everything, (horizon + 1) * b);
        let (slow, _) = Net {
            layers: self.slow_critic.net().kernel(),
        }
        .forward(observations[..horizon].concat(), horizon * b);
        let (discount, lambda) = (self.config.discount as f32, self.config.lambda as f32);
        let rewards: Vec<f32> = steps
            .iter()
            .flat_map(|s| s.rewards.iter().map(|r| r.reward))
            .collect();
        let bootstraps: Vec<f32> = values.iter().map(|&y| symexp(y)).collect();
        let returns = lambda_returns_rows(&rewards, &bootstraps, b, discount, lambda);
        let mut return_scale = self.return_scale;
        return_scale.update(&returns);
        let divisor = return_scale.divisor() as f32;
        let sum = |v: &mut dyn Iterator<Item = f32>| v.map(f64::from).sum::<f64>();
        let total_return = sum(&mut returns.iter().copied());
        let total_reward = sum(&mut rewards.iter().copied());
        let mean = |total: f64| total / f64::from(n);
        let actor_loss = -mean(total_return) / f64::from(divisor)
            - mean(entropy) * self.config.entropy
            + mean(saturation) * self.config.saturation_cost;
        let weight = self.config.slow_critic_weight as f32;
        let mut critic_loss = 0.0f64;
        let mut critic_grad = vec![0.0; (horizon + 1) * b];
        for (i, (target, slow)) in returns.iter().zip(&slow).enumerate() {
            let (error, pull) = (values[i] - symlog(*target), values[i] - slow);
            critic_loss += f64::from(error * error + weight * pull * pull);
            critic_grad[i] = 2.0 * (error + weight * pull) / n;
        }
        let critic_loss = mean(critic_loss);

        // Backward: the returns, newest step last, give each reward's gradient and each
        // bootstrap's; every gradient then flows newest step first.
        let (reward_grad, mut value_grad) =
            lambda_returns_rows_backward(-1.0 / (divisor * n), horizon, b, discount, lambda);
        for (g, y) in value_grad.iter_mut().zip(&values) {
            *g *= y.abs().exp();
        }
        let mut observation_grad = critic.backward(&critic_tape, value_grad, None, true);
        let mut critic_grads = critic.zero_gradient();
        critic.backward(&critic_tape, critic_grad, Some(&mut critic_grads), false);
        let mut u_grad = vec![0.0; horizon * b * ACTION];
        let mut disagreement_grad = vec![0.0; horizon * b];
        for (t, s) in steps.iter().enumerate() {
            let previous = if t == 0 {
                &first_previous
            } else {
                &steps[t - 1].u
            };
            let (earlier, now) = u_grad.split_at_mut(t * b * ACTION);
            for r in 0..b {
                let (u, p) = (&s.u[r * ACTION..], &previous[r * ACTION..]);
                let at = (t + 1) * b + r;
                rows::reward_backward(
                    &costs,
                    &s.rewards[r],
                    &observations[t + 1][r * OBSERVATION..],
                    u,
                    p,
                    reward_grad[t * b + r],
                    RewardGradient {
                        observed: &mut observation_grad[at * OBSERVATION..],
                        u: &mut now[r * ACTION..],
                        previous: (t > 0).then(|| &mut earlier[((t - 1) * b + r) * ACTION..]),
                        disagreement: &mut disagreement_grad[t * b + r],
                    },
                );
            }
        }
        let mut command_grad = vec![0.0; horizon * b * ACTION];
        let mut actor_grads = actor.zero_gradient();
        let mut state_grad = vec![0.0; b * STATE];
        let outputs = step.outputs();
        for t in (0..horizon).rev() {
            let s = &steps[t];
            let block = |t: usize, r: usize, width: usize| (t * b + r) * width;
            // The observation of the state reached is whole: the actor's step after it
            // has added its own.
            let mut step_grad = vec![0.0; b * outputs];
            for r in 0..b {
                let o = &observation_grad[block(t + 1, r, OBSERVATION)..][..OBSERVATION];
                let g_x = &mut state_grad[r * STATE..(r + 1) * STATE];
                rows::observe_backward(&states[t + 1][r * STATE..], &commands[r * 4..], o, g_x);
                for k in 0..ACTION {
                    u_grad[block(t, r, ACTION) + k] += o[13 + k];
                }
                step_grad[r * outputs..r * outputs + STATE].copy_from_slice(g_x);
                step_grad[r * outputs + STATE] = disagreement_grad[t * b + r];
            }
            let input_grad = step.backward(&s.input, b, &s.saved, &step_grad);
            let mut out_grad = vec![0.0; b * HEAD];
            for r in 0..b {
                let g = &input_grad[r * width..(r + 1) * width];
                state_grad[r * STATE..(r + 1) * STATE].copy_from_slice(&g[..STATE]);
                for k in 0..=memory.min(t) {
                    let at = block(t - k, r, ACTION);
                    let from = STATE + ACTION * k;
                    for (c, g) in command_grad[at..at + ACTION].iter_mut().zip(&g[from..]) {
                        *c += g;
                    }
                }
                let at = block(t, r, ACTION);
                let (u, c) = (&s.u[r * ACTION..], &command_grad[at..at + ACTION]);
                scale.command_backward(u, c, &mut u_grad[at..at + ACTION]);
                Head::of(&s.out[r * HEAD..(r + 1) * HEAD]).backward(
                    &s.sample[r * ACTION..(r + 1) * ACTION],
                    &s.noise[r * ACTION..(r + 1) * ACTION],
                    &u_grad[at..at + ACTION],
                    Weights {
                        entropy: self.config.entropy as f32 / n,
                        pressing: self.config.saturation_cost as f32 / n,
                        from,
                    },
                    &mut out_grad[r * HEAD..(r + 1) * HEAD],
                );
            }
            let seen = actor.backward(&s.actor, out_grad, Some(&mut actor_grads), true);
            for (o, g) in observation_grad[t * b * OBSERVATION..].iter_mut().zip(seen) {
                *o += g;
            }
        }
        let stats = UpdateStats {
            reward: mean(total_reward),
            ret: mean(total_return),
            actor_loss,
            critic_loss,
            disagreement: mean(disagreement),
        };
        Computed {
            stats,
            actor: self.actor.net().gradients(actor_grads),
            critic: self.critic.net().gradients(critic_grads),
            return_scale,
        }
    }
}
