//! Where imagined rollouts begin: every state of a replay batch, with the commands the
//! vehicle flew before it (the world model's action memory and the actor's last output)
//! and a command drawn from the schedule's mix for each to fly.

use burn::tensor::{Device, Tensor, TensorData};
use rand_chacha::ChaCha8Rng;

use super::PolicyConfig;
use super::targets::imagined_command;
use super::task::{ActionScale, command_rows};
use crate::model::{ACTION, STATE};
use crate::replay::ReplayBuffer;

/// Where imagined rollouts begin: replay states, the commands before them, and what each
/// is asked to fly.
#[derive(Debug, Clone)]
pub struct Starts {
    /// `[B, 12]`.
    pub states: Tensor<2>,
    /// The commands before each start, newest first (the world model's action memory),
    /// `[B, 4]` each; at least one.
    pub previous: Vec<Tensor<2>>,
    /// The newest of them as actor outputs `[B, 4]`.
    pub previous_outputs: Tensor<2>,
    /// NED velocity and yaw `[B, 4]`.
    pub commands: Tensor<2>,
}

impl Starts {
    /// `batch` starts drawn from `buffer` with `memory` previous commands each (at least
    /// one: the actor sees its last output), commands drawn from `config`'s targets.
    /// `None` if the replay holds no stretch that long.
    pub fn sample(
        buffer: &ReplayBuffer,
        config: &PolicyConfig,
        memory: usize,
        scale: &ActionScale,
        rng: &mut ChaCha8Rng,
        device: &Device,
    ) -> Option<Self> {
        let memory = memory.max(1);
        let sequences = buffer.sample(memory + 1, config.batch, rng);
        if sequences.is_empty() {
            return None;
        }
        let b = sequences.len();
        let targets = config.targets();
        let mut states = Vec::with_capacity(b * STATE);
        let mut previous = vec![Vec::with_capacity(b * ACTION); memory];
        let mut outputs = Vec::with_capacity(b * ACTION);
        let mut commands = Vec::with_capacity(b);
        for s in &sequences {
            let start = &s[memory];
            states.extend(start.state.iter().map(|&v| v as f32));
            for (k, rows) in previous.iter_mut().enumerate() {
                rows.extend(s[memory - 1 - k].action.iter().map(|&v| v as f32));
            }
            outputs.extend(
                scale
                    .outputs(&s[memory - 1].action)
                    .iter()
                    .map(|&v| v as f32),
            );
            commands.push(imagined_command(&targets, start.state[8], rng));
        }
        let rows = |values: Vec<f32>, width: usize| {
            Tensor::from_data(TensorData::new(values, [b, width]), device)
        };
        Some(Self {
            states: rows(states, STATE),
            previous: previous.into_iter().map(|p| rows(p, ACTION)).collect(),
            previous_outputs: rows(outputs, ACTION),
            commands: rows(command_rows(&commands), 4),
        })
    }

    pub fn batch(&self) -> usize {
        self.states.dims()[0]
    }

    /// The same starts `n` times over, one block after another.
    pub(super) fn repeat(&self, n: usize) -> Self {
        let times = |t: &Tensor<2>| Tensor::cat(vec![t.clone(); n], 0);
        Self {
            states: times(&self.states),
            previous: self.previous.iter().map(times).collect(),
            previous_outputs: times(&self.previous_outputs),
            commands: times(&self.commands),
        }
    }
}
