//! The policy: an actor-critic trained in the world model's imagination (DreamerV3's
//! recipe, its gradient through the physics-informed model as DayDreamer and the paper
//! train it) and flown on the vehicle as the flight subsystem's third controller, with the
//! autopilot's PID as the safety net.
//!
//! [`task`] is what it is asked to do and sees, [`targets`] the command schedule it flies,
//! [`returns`] the lambda-returns and their scale, [`nets`] the networks, [`train`] the
//! update, [`checkpoint`] its files, [`worker`] the trainer thread of `run`. Maths only,
//! except [`checkpoint`] and [`worker`].

pub mod checkpoint;
pub mod nets;
pub mod report;
pub mod returns;
pub mod starts;
pub mod targets;
pub mod task;
pub mod train;
pub mod worker;

use targets::Targets;
use task::{Bounds, CostWeights};

/// Every hyperparameter of the policy, as `[policy]` in the configuration. Each default
/// says where it comes from.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct PolicyConfig {
    /// Width of the actor's and the critic's hidden layers. The 2 x 64 (DreamerV3's
    /// smallest model is 2 x 256 on pixels; one vehicle's state needs less).
    pub width: usize,
    /// Hidden layers of each.
    pub layers: usize,
    /// Steps imagined from each start (DreamerV3 and DayDreamer: 15).
    pub horizon: usize,
    /// Lambda of the lambda-returns (DreamerV3: 0.95).
    pub lambda: f64,
    /// Discount per 50 ms step (DreamerV3: 0.997, a horizon of ~333 steps, 17 s).
    pub discount: f64,
    /// Weight of each batch in the moving averages of the returns' 5th and 95th
    /// percentiles (DreamerV3: 0.01).
    pub return_rate: f64,
    /// Entropy bonus on the actor, per nat (DreamerV3: 3e-4).
    pub entropy: f64,
    /// The slow critic follows the critic by this much per update (DreamerV3: 0.02).
    pub slow_critic_rate: f64,
    /// Weight of the critic's pull toward the slow critic (DreamerV3: 1).
    pub slow_critic_weight: f64,
    /// Adam's learning rates. DreamerV3 uses 3e-5 over a million updates; a run here has
    /// a few thousand, so ten times that.
    pub actor_learning_rate: f64,
    pub critic_learning_rate: f64,
    /// Global gradient-norm clip, each network (DreamerV2/V3: 100).
    pub clip_norm: f64,
    /// Imagined starts per update: every state of a sampled batch (DreamerV3: 16 x 64 =
    /// 1024, what `bench policy` times). 128 here, because on a companion computer the
    /// same cores also train both world models and fly the vehicle.
    pub batch: usize,
    /// Updates `run` trains the policy for (the actor flies from a half of them on): about
    /// as long as the physics model still trains after its warm-up, so the policy keeps
    /// training in newer and newer models rather than idling.
    pub updates: u64,
    /// The physics model's updates before the policy starts training in it (the world
    /// model's warm-up: imagination in an untrained model teaches nothing).
    pub warmup_updates: u64,
    /// The task's costs per step: velocity error, heading error, control effort,
    /// roughness, the model's disagreement.
    pub velocity_cost: f64,
    /// Per unit of `1 - cos(heading error)`. At 1, a 36-degree heading error costs what
    /// 0.44 m/s of velocity error does, and the policy trades its heading for speed.
    pub heading_cost: f64,
    pub effort_cost: f64,
    pub roughness_cost: f64,
    pub disagreement_cost: f64,
    /// per unit of the squared share by which roll, pitch, a body rate or the speed passes
    /// [`task::ENVELOPE_MARGIN`] of the envelope's limit toward it (1 at the limit): the
    /// supervisor's hand-back is not in the world model, so without this the actor learns
    /// to tilt past it for speed.
    pub envelope_cost: f64,
    /// Weight on the actor of the squared amount by which its mean, before the tanh, passes
    /// `saturation_from`: the flight hands back an actor that presses its bounds (past 3.8,
    /// `tanh` = 0.999, for 0.5 s), and nothing in the returns pulls a saturated mean
    /// back, since the tanh's gradient vanishes there.
    pub saturation_cost: f64,
    /// Where that penalty begins, before the tanh (below the flight's 3.8; at 2.5 the mean
    /// is 0.987 of its bound).
    pub saturation_from: f64,
    /// The command schedule (`targets`): hover this long at the origin \[s],
    pub hover_s: f64,
    /// then the hover -> forward transition the paper's models could not predict (a ramp at
    /// 2.5 m/s^2): this
    /// speed along the heading [m/s] for `forward_s` \[s],
    pub forward_speed_m_s: f64,
    pub forward_s: f64,
    /// then `steps` random velocity steps of `step_s` each, at most `step_speed_m_s`,
    /// inside the envelope.
    pub steps: u32,
    pub step_s: f64,
    pub step_speed_m_s: f64,
    /// Seeds the policy's weights, its imagination and the schedule's steps.
    pub seed: u64,
    /// Integral action around the actor [1/s]: its steady velocity error, integrated at
    /// this gain while the command holds still, is added to the command it is given. The
    /// actor learnt in the world model, whose bias shows on the vehicle as a steady offset
    /// the actor cannot see (PX4's and ArduPilot's velocity loops carry an integrator for
    /// the same reason). 0 flies the actor alone.
    pub offset_gain_per_s: f64,
    /// The largest offset the integral adds [m/s].
    pub offset_max_m_s: f64,
}

impl Default for PolicyConfig {
    fn default() -> Self {
        Self {
            width: 64,
            layers: 2,
            horizon: 15,
            lambda: 0.95,
            discount: 0.997,
            return_rate: 0.01,
            entropy: 3e-4,
            slow_critic_rate: 0.02,
            slow_critic_weight: 1.0,
            actor_learning_rate: 3e-4,
            critic_learning_rate: 3e-4,
            clip_norm: 100.0,
            batch: 128,
            updates: 2000,
            warmup_updates: 2500,
            velocity_cost: 1.0,
            heading_cost: 10.0,
            effort_cost: 0.01,
            roughness_cost: 0.1,
            disagreement_cost: 10.0,
            envelope_cost: 10.0,
            saturation_cost: 1.0,
            saturation_from: 2.5,
            hover_s: 10.0,
            forward_speed_m_s: 5.0,
            forward_s: 4.0,
            steps: 6,
            step_s: 4.0,
            step_speed_m_s: 3.0,
            seed: 0,
            offset_gain_per_s: 0.5,
            offset_max_m_s: 1.0,
        }
    }
}

impl PolicyConfig {
    /// The task's costs, the envelope's charged as `bounds` say.
    pub fn costs(&self, bounds: Bounds) -> CostWeights {
        CostWeights {
            velocity: self.velocity_cost,
            heading: self.heading_cost,
            effort: self.effort_cost,
            roughness: self.roughness_cost,
            disagreement: self.disagreement_cost,
            envelope: self.envelope_cost,
            bounds,
        }
    }

    pub fn targets(&self) -> Targets {
        Targets {
            hover_s: self.hover_s,
            forward_speed_m_s: self.forward_speed_m_s,
            forward_s: self.forward_s,
            steps: self.steps,
            step_s: self.step_s,
            step_speed_m_s: self.step_speed_m_s,
            seed: self.seed,
            offset_gain_per_s: self.offset_gain_per_s,
            offset_max_m_s: self.offset_max_m_s,
        }
    }
}
