//! The trainer against a fixed world model: it learns, and its checkpoint round-trips.

use super::*;
use crate::model::{ModelConfig, ModelKind, Scaling, WorldModel};
use burn::module::Module;

/// A small trainer and a fixed world model: the reference airframe's nominal model (as
/// identification finds it on the SITL) under an untrained, near-zero residual.
fn setup() -> (PolicyTrainer, PhysicsModel, ReplayBuffer) {
    let buffer = crate::model::synthetic::near_hover(400);
    let config = ModelConfig {
        members: 3,
        nominal: Some(crate::model::identify::Nominal {
            thrust_n: 2.0 * crate::dynamics::STANDARD_GRAVITY_M_S2 / 0.5,
            hover_thrust: 0.5,
            drag_linear_n_s_m: [0.3, 0.3, 0.4],
            drag_quadratic_n_s2_m2: [0.02, 0.02, 0.02],
            rate_time_constant_s: [0.05, 0.05, 0.1],
            rate_gain: [1.0; 3],
            fit_r2: [1.0; 6],
            samples: 0,
        }),
        ..ModelConfig::new(ModelKind::Physics)
    };
    let WorldModel::Physics(world) = WorldModel::new(
        &config,
        &Scaling::from_normaliser(buffer.normaliser()),
        &crate::model::training_device(),
    ) else {
        unreachable!("a physics config")
    };
    let policy = PolicyConfig {
        batch: 64,
        width: 32,
        horizon: 10,
        actor_learning_rate: 3e-3,
        critic_learning_rate: 3e-3,
        seed: 4,
        // The tracking costs alone, whose gradient the tests below follow (the
        // envelope's barrier has its own test in `task`).
        envelope_cost: 0.0,
        ..PolicyConfig::default()
    };
    let scale = ActionScale::ROUND;
    (
        PolicyTrainer::new(policy, scale, Bounds::default()),
        world.no_grad(),
        buffer,
    )
}

#[test]
fn the_actor_learns_to_cost_less_in_a_fixed_world_model() {
    let (mut trainer, world, buffer) = setup();
    let memory = world.action_memory();
    let probe = trainer.starts(&buffer, memory).unwrap();
    let before = trainer.imagined_reward(&world, &probe);
    let actor_before = trainer.snapshot();
    // 100: the commands' headings come from the whole circle, and a turn the horizon
    // cannot finish costs what no update takes away.
    for _ in 0..100 {
        let starts = trainer.starts(&buffer, memory).unwrap();
        trainer.update(&world, &starts).unwrap();
    }
    assert_ne!(
        trainer.snapshot(),
        actor_before,
        "the actor's gradient moved it"
    );
    let after = trainer.imagined_reward(&world, &probe);
    assert!(
        after > before + 0.3 * before.abs(),
        "imagined reward per step {before:.3} -> {after:.3}"
    );
}

#[test]
fn a_policy_checkpoint_round_trips() {
    let (mut trainer, world, buffer) = setup();
    for _ in 0..3 {
        let starts = trainer.starts(&buffer, world.action_memory()).unwrap();
        trainer.update(&world, &starts).unwrap();
    }
    let scratch = crate::scratch::Scratch::new("falcon-policy-");
    let dir = scratch.path();
    let saved = super::super::checkpoint::save(dir, &trainer).unwrap();
    assert_eq!(super::super::checkpoint::newest(dir).unwrap(), saved);
    let mut loaded = super::super::checkpoint::load(&saved).unwrap();
    assert_eq!(loaded.updates(), 3);
    assert_eq!(loaded.snapshot(), trainer.snapshot());
    assert_eq!(loaded.return_scale, trainer.return_scale);
    // It carries on as the original does: the same next update.
    let next = |t: &mut PolicyTrainer| {
        let starts = t.starts(&buffer, world.action_memory()).unwrap();
        t.update(&world, &starts).unwrap()
    };
    assert_eq!(next(&mut loaded), next(&mut trainer));
    std::fs::write(saved.join("actor.bpk"), b"not weights").unwrap();
    let error = super::super::checkpoint::load(&saved).err().unwrap();
    assert!(error.to_string().contains("actor.bpk"), "{error}");
}
