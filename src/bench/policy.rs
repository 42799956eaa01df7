//! `bench policy`: milliseconds per actor-critic update (1024 imagined starts x 15 steps
//! through a five-member physics ensemble, forward and backward, both optimizers) beside
//! the same update written the straightforward way (burn's tensor ops and autodiff, each
//! member of the ensemble flying its own copy of the batch); and the actor's inference for one state, as the control loop
//! runs it, beside burn's forward on one row.

use std::time::Instant;

use burn::module::Module;
use burn::tensor::{Tensor, TensorData};

use crate::model::synthetic::near_hover;
use crate::model::{ModelConfig, ModelKind, Scaling, WorldModel};
use crate::policy::PolicyConfig;
use crate::policy::task::{ActionScale, Bounds, OBSERVATION};
use crate::policy::train::{PolicyTrainer, Stepping};

/// The targets.
pub const UPDATE_TARGET_MS: f64 = 100.0;
pub const ACT_TARGET_US: f64 = 200.0;
/// The shape: imagined starts per update (DreamerV3's 16 x 64), not the main
/// job's smaller default batch.
pub const STARTS: usize = 1024;

#[derive(Debug, Clone, serde::Serialize)]
pub struct PolicyBench {
    pub starts: usize,
    pub horizon: usize,
    pub members: usize,
    pub ms_per_update: f64,
    pub target_ms_per_update: f64,
    pub baseline: &'static str,
    pub baseline_ms_per_update: f64,
    pub speedup: f64,
    pub updates_timed: usize,
    /// One observation through the actor as the flight runs it \[us].
    pub act_us: f64,
    pub target_act_us: f64,
    /// The same through burn (one row).
    pub act_baseline_us: f64,
}

impl std::fmt::Display for PolicyBench {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let verdict = |value: f64, target: f64| if value <= target { "met" } else { "NOT met" };
        writeln!(
            f,
            "actor-critic update, {} imagined starts x {} steps through a {}-member physics ensemble, f32, forward + backward + both optimizers ({} timed, median):",
            self.starts, self.horizon, self.members, self.updates_timed
        )?;
        writeln!(
            f,
            "  falcon-companion   {:>8.1} ms/update  (target <= {:.0} ms: {})",
            self.ms_per_update,
            self.target_ms_per_update,
            verdict(self.ms_per_update, self.target_ms_per_update)
        )?;
        writeln!(
            f,
            "  baseline           {:>8.1} ms/update  ({}), {:.1}x faster",
            self.baseline_ms_per_update, self.baseline, self.speedup
        )?;
        writeln!(f, "actor inference, one state (the control loop's):")?;
        writeln!(
            f,
            "  falcon-companion   {:>8.1} us/state   (target <= {:.0} us: {})",
            self.act_us,
            self.target_act_us,
            verdict(self.act_us, self.target_act_us)
        )?;
        write!(
            f,
            "  baseline           {:>8.1} us/state   (burn's forward on one row)",
            self.act_baseline_us
        )
    }
}

fn median(mut values: Vec<f64>) -> f64 {
    super::quantile(&mut values, 0.5)
}

/// Times `runs` updates of each kind (after two warm-ups each).
pub fn policy(runs: usize) -> PolicyBench {
    let buffer = near_hover(4096);
    let model = ModelConfig::new(ModelKind::Physics).identified(&buffer);
    let scaling = Scaling::from_normaliser(buffer.normaliser());
    let WorldModel::Physics(world) =
        WorldModel::new(&model, &scaling, &crate::model::training_device())
    else {
        unreachable!("a physics config makes a physics model")
    };
    let world = world.no_grad();
    let config = PolicyConfig {
        batch: STARTS,
        ..PolicyConfig::default()
    };
    let scale = ActionScale::ROUND;
    let time = |stepping: Option<Stepping>| {
        let mut trainer = PolicyTrainer::new(config.clone(), scale, Bounds::default());
        let mut one = || {
            let starts = trainer
                .starts(&buffer, world.action_memory())
                .expect("the bench's replay is long enough");
            let clock = Instant::now();
            match stepping {
                None => trainer.update(&world, &starts),
                Some(stepping) => trainer.update_with(&world, &starts, stepping),
            }
            .expect("a finite update");
            clock.elapsed().as_secs_f64() * 1e3
        };
        one();
        one();
        median((0..runs).map(|_| one()).collect())
    };
    let ms = time(None);
    let baseline = time(Some(Stepping::EachMember));
    let trainer = PolicyTrainer::new(config.clone(), scale, Bounds::default());
    let snapshot = trainer.snapshot();
    let observation: [f64; OBSERVATION] = std::array::from_fn(|i| 0.1 * i as f64);
    let per_call_us = |calls: usize, mut f: Box<dyn FnMut() + '_>| {
        f();
        let clock = Instant::now();
        for _ in 0..calls {
            f();
        }
        clock.elapsed().as_secs_f64() * 1e6 / calls as f64
    };
    let act_us = per_call_us(
        10_000,
        Box::new(|| {
            std::hint::black_box(snapshot.act(std::hint::black_box(&observation)));
        }),
    );
    let device = crate::model::device();
    let actor = crate::policy::nets::Actor::new(
        config.width,
        config.layers,
        &mut <rand_chacha::ChaCha8Rng as rand::SeedableRng>::seed_from_u64(0),
        &device,
    );
    let act_baseline_us = per_call_us(
        1000,
        Box::new(|| {
            let row = Tensor::<2>::from_data(
                TensorData::new(observation.map(|v| v as f32).to_vec(), [1, OBSERVATION]),
                &device,
            );
            let out = actor.forward(row).mean.into_data();
            std::hint::black_box(out);
        }),
    );
    PolicyBench {
        starts: config.batch,
        horizon: config.horizon,
        members: world.members(),
        ms_per_update: ms,
        target_ms_per_update: UPDATE_TARGET_MS,
        baseline: "burn's tensor ops and autodiff, each member flying its own copy of the batch",
        baseline_ms_per_update: baseline,
        speedup: baseline / ms,
        updates_timed: runs,
        act_us,
        target_act_us: ACT_TARGET_US,
        act_baseline_us,
    }
}
