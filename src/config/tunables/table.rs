//! The table itself: every tunable number of the configuration, in the order the ground
//! station's parameter indices follow.

use super::{Range, Tunable};
use crate::config::Config;

/// Accessors for a numeric field (`field!(envelope.max_tilt_deg)`), or an element of an
/// array field (`field!(chirp.amplitude_deg_s[0])`); integers convert losslessly in range.
macro_rules! field {
    ($section:ident . $key:ident [$i:literal]) => {
        (
            |c: &Config| c.$section.$key[$i],
            |c: &mut Config, v: f64| c.$section.$key[$i] = v,
        )
    };
    ($section:ident . $key:ident as $ty:ty) => {
        (
            |c: &Config| c.$section.$key as f64,
            |c: &mut Config, v: f64| c.$section.$key = v as $ty,
        )
    };
    ($section:ident . $key:ident) => {
        (
            |c: &Config| c.$section.$key,
            |c: &mut Config, v: f64| c.$section.$key = v,
        )
    };
}

macro_rules! tunable {
    ($key:literal $([$i:literal])?, $param:expr, $unit:literal, $range:expr, $doc:literal, $field:expr) => {
        Tunable {
            key: $key,
            element: tunable!(@element $($i)?),
            param: $param,
            unit: $unit,
            range: $range,
            doc: $doc,
            get: $field.0,
            set: $field.1,
        }
    };
    (@element) => { None };
    (@element $i:literal) => { Some($i) };
}

const EVERY: f64 = f64::INFINITY;

/// Every tunable number. The ground station's parameter indices follow this order.
pub static TUNABLES: [Tunable; 74] = [
    tunable!(
        "link.system_id",
        None,
        "",
        Range::whole(1.0, 255.0),
        "Our MAVLink system id: a companion computer shares its autopilot's",
        field!(link.system_id as u8)
    ),
    tunable!(
        "link.component_id",
        None,
        "",
        Range::whole(1.0, 255.0),
        "Our MAVLink component id (191: MAV_COMP_ID_ONBOARD_COMPUTER)",
        field!(link.component_id as u8)
    ),
    tunable!(
        "link.tlog_max_mb",
        None,
        "MiB",
        Range::whole(1.0, EVERY).below("link.tlogs_max_mb"),
        "The link's tlog rotates past this size (the one being written is never deleted)",
        field!(link.tlog_max_mb as u64)
    ),
    tunable!(
        "link.tlogs_max_mb",
        None,
        "MiB",
        Range::whole(1.0, EVERY),
        "The tlogs together: past this size the oldest are deleted",
        field!(link.tlogs_max_mb as u64)
    ),
    tunable!(
        "replay.max_bytes",
        None,
        "bytes",
        Range::whole(1_048_576.0, EVERY),
        "Past this size the replay is compacted, keeping coverage and the held-out share",
        field!(replay.max_bytes as u64)
    ),
    tunable!(
        "chirp.amplitude_deg_s"[0],
        Some("FC_CHIRP_P"),
        "deg/s",
        Range::closed(0.0, 180.0),
        "Peak roll-rate excitation (0 leaves the axis alone)",
        field!(chirp.amplitude_deg_s[0])
    ),
    tunable!(
        "chirp.amplitude_deg_s"[1],
        Some("FC_CHIRP_Q"),
        "deg/s",
        Range::closed(0.0, 180.0),
        "Peak pitch-rate excitation",
        field!(chirp.amplitude_deg_s[1])
    ),
    tunable!(
        "chirp.amplitude_deg_s"[2],
        Some("FC_CHIRP_R"),
        "deg/s",
        Range::closed(0.0, 180.0),
        "Peak yaw-rate excitation",
        field!(chirp.amplitude_deg_s[2])
    ),
    tunable!(
        "chirp.frequency_min_hz",
        None,
        "Hz",
        Range::above(0.0, 20.0).below("chirp.frequency_max_hz"),
        "Where the sweep starts",
        field!(chirp.frequency_min_hz)
    ),
    tunable!(
        "chirp.frequency_max_hz",
        None,
        "Hz",
        Range::above(0.0, 20.0),
        "Where the sweep ends (at most 20 Hz: the telemetry's reach)",
        field!(chirp.frequency_max_hz)
    ),
    tunable!(
        "chirp.duration_s",
        None,
        "s",
        Range::closed(0.5, 60.0),
        "One chirp; the paper's is 2.5 s",
        field!(chirp.duration_s)
    ),
    tunable!(
        "schedule.trim_m_s"[0],
        None,
        "m/s",
        Range::closed(0.0, 10.0),
        "Largest random velocity trim north a chirp rides on",
        field!(schedule.trim_m_s[0])
    ),
    tunable!(
        "schedule.trim_m_s"[1],
        None,
        "m/s",
        Range::closed(0.0, 10.0),
        "Largest trim east",
        field!(schedule.trim_m_s[1])
    ),
    tunable!(
        "schedule.trim_m_s"[2],
        None,
        "m/s",
        Range::closed(0.0, 10.0),
        "Largest trim down",
        field!(schedule.trim_m_s[2])
    ),
    tunable!(
        "schedule.settle_s",
        None,
        "s",
        Range::closed(0.0, 60.0),
        "Time settled at the origin before the next chirp",
        field!(schedule.settle_s)
    ),
    tunable!(
        "schedule.max_return_s",
        None,
        "s",
        Range::closed(1.0, 120.0),
        "Longest a return to the origin may take before the next chirp starts anyway",
        field!(schedule.max_return_s)
    ),
    tunable!(
        "schedule.legs",
        None,
        "",
        Range::whole(1.0, 8.0),
        "Chirps in a sortie, each on its own trim (1: one chirp per trim, the paper's)",
        field!(schedule.legs as u32)
    ),
    tunable!(
        "envelope.max_tilt_deg",
        Some("FC_MAX_TILT"),
        "deg",
        Range::closed(5.0, 80.0),
        "Largest roll or pitch",
        field!(envelope.max_tilt_deg)
    ),
    tunable!(
        "envelope.max_rate_command_deg_s",
        Some("FC_MAX_RATE"),
        "deg/s",
        Range::closed(10.0, 720.0),
        "Largest body rate falcon-companion will command",
        field!(envelope.max_rate_command_deg_s)
    ),
    tunable!(
        "envelope.max_rate_deg_s",
        None,
        "deg/s",
        Range::closed(10.0, 1000.0),
        "Largest body rate measured",
        field!(envelope.max_rate_deg_s)
    ),
    tunable!(
        "envelope.min_height_m",
        Some("FC_MIN_HGT"),
        "m",
        Range::closed(0.5, 120.0).below("envelope.max_height_m"),
        "Lowest height above the origin",
        field!(envelope.min_height_m)
    ),
    tunable!(
        "envelope.max_height_m",
        Some("FC_MAX_HGT"),
        "m",
        Range::closed(1.0, 120.0),
        "Highest height above the origin (120 m: the usual legal ceiling)",
        field!(envelope.max_height_m)
    ),
    tunable!(
        "envelope.max_distance_m",
        Some("FC_MAX_DIST"),
        "m",
        Range::closed(1.0, 500.0),
        "Largest horizontal distance from the origin",
        field!(envelope.max_distance_m)
    ),
    tunable!(
        "envelope.max_speed_m_s",
        Some("FC_MAX_SPEED"),
        "m/s",
        Range::closed(0.5, 30.0),
        "Largest speed",
        field!(envelope.max_speed_m_s)
    ),
    tunable!(
        "envelope.max_telemetry_age_s",
        None,
        "s",
        Range::closed(0.05, 2.0),
        "Telemetry older than this (vehicle time) is stale",
        field!(envelope.max_telemetry_age_s)
    ),
    tunable!(
        "envelope.recover_after_s",
        None,
        "s",
        Range::closed(0.0, 60.0),
        "Re-engage only after this long calm inside the tighter envelope",
        field!(envelope.recover_after_s)
    ),
    tunable!(
        "envelope.hysteresis",
        None,
        "",
        Range::above(0.0, 1.0),
        "The tighter envelope for re-engaging, as a share of each limit",
        field!(envelope.hysteresis)
    ),
    tunable!(
        "envelope.max_model_disagreement",
        None,
        "",
        Range::closed(0.0, 1.0),
        "Hand back when the world model's members disagree more than this (0: off)",
        field!(envelope.max_model_disagreement)
    ),
    tunable!(
        "run.fill_s",
        None,
        "s",
        Range::above(0.0, EVERY),
        "Seconds of chirps that fill the replay before training starts",
        field!(run.fill_s)
    ),
    tunable!(
        "run.updates",
        None,
        "",
        Range::whole(1.0, EVERY),
        "Gradient updates per world model",
        field!(run.updates as u64)
    ),
    tunable!(
        "run.checkpoint_every",
        None,
        "",
        Range::whole(0.0, EVERY),
        "Save a checkpoint every this many updates (0: only at the end)",
        field!(run.checkpoint_every as u64)
    ),
    tunable!(
        "run.ensemble",
        None,
        "",
        Range::whole(1.0, 32.0),
        "Members of the physics model's ensemble (the rnn is one model)",
        field!(run.ensemble as usize)
    ),
    tunable!(
        "run.physics_updates_per_s",
        None,
        "1/s",
        Range::closed(0.1, 1000.0),
        "With the built-in SITL in lockstep: physics model updates per second of vehicle time",
        field!(run.physics_updates_per_s)
    ),
    tunable!(
        "run.rnn_updates_per_s",
        None,
        "1/s",
        Range::closed(0.1, 1000.0),
        "With the built-in SITL in lockstep: rnn updates per second of vehicle time",
        field!(run.rnn_updates_per_s)
    ),
    tunable!(
        "run.policy_updates_per_s",
        None,
        "1/s",
        Range::closed(0.1, 1000.0),
        "With the built-in SITL in lockstep: policy updates per second of vehicle time",
        field!(run.policy_updates_per_s)
    ),
    tunable!(
        "serve.generation_every_s",
        None,
        "s",
        Range::above(0.0, EVERY),
        "Seconds of new sorties before the service trains the next generation",
        field!(serve.generation_every_s)
    ),
    tunable!(
        "serve.updates",
        None,
        "",
        Range::whole(1.0, EVERY),
        "Gradient updates a generation adds to the model flying",
        field!(serve.updates as u64)
    ),
    tunable!(
        "serve.train_threads",
        None,
        "",
        Range::whole(1.0, 64.0),
        "Threads the service's training computes on, at a lower priority than the flight",
        field!(serve.train_threads as usize)
    ),
    tunable!(
        "serve.task",
        Some("FC_TASK"),
        "",
        Range::whole(0.0, 2.0),
        "What a sortie flies: 0 chirps, 1 the promoted policy, 2 auto (chirps until a policy is promoted, then the policy with excite_fraction of the sorties chirps)",
        (
            |c: &Config| c.serve.task.index(),
            |c: &mut Config, v: f64| c.serve.task = crate::service::task::Task::from_index(v),
        )
    ),
    tunable!(
        "serve.excite_fraction",
        None,
        "",
        Range::closed(0.0, 1.0),
        "With task auto and a policy promoted: the share of sorties that chirp",
        field!(serve.excite_fraction)
    ),
    tunable!(
        "serve.policy_updates",
        None,
        "",
        Range::whole(1.0, EVERY),
        "Policy updates a policy generation adds to the one flying",
        field!(serve.policy_updates as u64)
    ),
    tunable!(
        "flight.rc_deadband_us",
        None,
        "us",
        Range::closed(10.0, 500.0),
        "A stick this far from where it was at hand-over gives the vehicle back",
        field!(flight.rc_deadband_us)
    ),
    tunable!(
        "policy.width",
        None,
        "",
        Range::whole(1.0, 4096.0),
        "Width of the actor's and critic's hidden layers",
        field!(policy.width as usize)
    ),
    tunable!(
        "policy.layers",
        None,
        "",
        Range::whole(1.0, 8.0),
        "Hidden layers of the actor and of the critic",
        field!(policy.layers as usize)
    ),
    tunable!(
        "policy.horizon",
        None,
        "",
        Range::whole(1.0, 200.0),
        "Steps imagined from each start",
        field!(policy.horizon as usize)
    ),
    tunable!(
        "policy.lambda",
        None,
        "",
        Range::closed(0.0, 1.0),
        "Lambda of the lambda-returns",
        field!(policy.lambda)
    ),
    tunable!(
        "policy.discount",
        None,
        "",
        Range::above(0.0, 1.0),
        "Discount per 50 ms step",
        field!(policy.discount)
    ),
    tunable!(
        "policy.return_rate",
        None,
        "",
        Range::above(0.0, 1.0),
        "Weight of each batch in the returns' percentile averages",
        field!(policy.return_rate)
    ),
    tunable!(
        "policy.entropy",
        None,
        "",
        Range::closed(0.0, 1.0),
        "Entropy bonus on the actor, per nat",
        field!(policy.entropy)
    ),
    tunable!(
        "policy.slow_critic_rate",
        None,
        "",
        Range::above(0.0, 1.0),
        "How far the slow critic follows the critic per update",
        field!(policy.slow_critic_rate)
    ),
    tunable!(
        "policy.slow_critic_weight",
        None,
        "",
        Range::closed(0.0, 100.0),
        "Weight of the critic's pull toward the slow critic",
        field!(policy.slow_critic_weight)
    ),
    tunable!(
        "policy.actor_learning_rate",
        None,
        "",
        Range::above(0.0, 1.0),
        "Adam's learning rate for the actor",
        field!(policy.actor_learning_rate)
    ),
    tunable!(
        "policy.critic_learning_rate",
        None,
        "",
        Range::above(0.0, 1.0),
        "Adam's learning rate for the critic",
        field!(policy.critic_learning_rate)
    ),
    tunable!(
        "policy.clip_norm",
        None,
        "",
        Range::above(0.0, EVERY),
        "Gradient-norm clip of each network",
        field!(policy.clip_norm)
    ),
    tunable!(
        "policy.batch",
        None,
        "",
        Range::whole(1.0, 65536.0),
        "Imagined starts per update",
        field!(policy.batch as usize)
    ),
    tunable!(
        "policy.updates",
        None,
        "",
        Range::whole(0.0, EVERY),
        "Policy updates run trains (0: no policy)",
        field!(policy.updates as u64)
    ),
    tunable!(
        "policy.warmup_updates",
        None,
        "",
        Range::whole(0.0, EVERY),
        "Physics-model updates before the policy trains in it",
        field!(policy.warmup_updates as u64)
    ),
    tunable!(
        "policy.velocity_cost",
        None,
        "",
        Range::closed(0.0, 1000.0),
        "Cost per (m/s)^2 of velocity error",
        field!(policy.velocity_cost)
    ),
    tunable!(
        "policy.heading_cost",
        None,
        "",
        Range::closed(0.0, 1000.0),
        "Cost per unit of 1 - cos(heading error)",
        field!(policy.heading_cost)
    ),
    tunable!(
        "policy.effort_cost",
        None,
        "",
        Range::closed(0.0, 1000.0),
        "Cost per squared output (control effort)",
        field!(policy.effort_cost)
    ),
    tunable!(
        "policy.roughness_cost",
        None,
        "",
        Range::closed(0.0, 1000.0),
        "Cost per squared change of the outputs (roughness)",
        field!(policy.roughness_cost)
    ),
    tunable!(
        "policy.disagreement_cost",
        None,
        "",
        Range::closed(0.0, 1000.0),
        "Cost per unit of the world model's disagreement",
        field!(policy.disagreement_cost)
    ),
    tunable!(
        "policy.envelope_cost",
        None,
        "",
        Range::closed(0.0, 1000.0),
        "Cost per squared share past 0.7 of the envelope's tilt, rate and speed limits",
        field!(policy.envelope_cost)
    ),
    tunable!(
        "policy.saturation_cost",
        None,
        "",
        Range::closed(0.0, 1000.0),
        "Weight on the actor of its mean pressing past saturation_from before the tanh",
        field!(policy.saturation_cost)
    ),
    tunable!(
        "policy.saturation_from",
        None,
        "",
        Range::closed(0.0, 3.8),
        "Where the saturation cost begins, before the tanh (the flight refuses past 3.8)",
        field!(policy.saturation_from)
    ),
    tunable!(
        "policy.hover_s",
        None,
        "s",
        Range::closed(0.0, 600.0),
        "The schedule's hover at the origin",
        field!(policy.hover_s)
    ),
    tunable!(
        "policy.forward_speed_m_s",
        None,
        "m/s",
        Range::closed(0.0, 30.0),
        "The hover -> forward transition's speed",
        field!(policy.forward_speed_m_s)
    ),
    tunable!(
        "policy.forward_s",
        None,
        "s",
        Range::closed(0.0, 600.0),
        "How long the forward flight lasts",
        field!(policy.forward_s)
    ),
    tunable!(
        "policy.steps",
        None,
        "",
        Range::whole(0.0, 1000.0),
        "Random velocity steps after the transition",
        field!(policy.steps as u32)
    ),
    tunable!(
        "policy.step_s",
        None,
        "s",
        Range::above(0.0, 600.0),
        "Each step's length",
        field!(policy.step_s)
    ),
    tunable!(
        "policy.step_speed_m_s",
        None,
        "m/s",
        Range::closed(0.0, 30.0),
        "Fastest step",
        field!(policy.step_speed_m_s)
    ),
    tunable!(
        "policy.offset_gain_per_s",
        None,
        "1/s",
        Range::closed(0.0, 10.0),
        "Integral action around the policy: its steady velocity error, integrated at this gain, added to its command (0 = off)",
        field!(policy.offset_gain_per_s)
    ),
    tunable!(
        "policy.offset_max_m_s",
        None,
        "m/s",
        Range::closed(0.0, 10.0),
        "The largest offset that integral adds",
        field!(policy.offset_max_m_s)
    ),
    // Last, so that the ground station's indices of the keys before it stay.
    tunable!(
        "run.adapt_seeds",
        None,
        "",
        Range::whole(0.0, 1000.0),
        "With the built-in SITL: seeds each scripted change of the vehicle is flown with after the run (0: none)",
        field!(run.adapt_seeds as u64)
    ),
];
