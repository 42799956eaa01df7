//! The trainer against a fixed world model: it learns, and its checkpoint round-trips.

use super::*;
use crate::model::{ModelConfig, ModelKind, Scaling, WorldModel};
use burn::module::Module;
use burn::tensor::Tensor;

/// A small trainer and a fixed world model: the reference airframe's nominal model (as
/// identification finds it on the SITL) under an untrained, near-zero residual.
fn setup() -> (PolicyTrainer, PhysicsModel, ReplayBuffer) {
    let buffer = crate::model::synthetic::near_hover(400);
    let config = ModelConfig {
        members: 3,
        nominal: Some(crate::model::nominal::Nominal {
            thrust_n: 2.0 * crate::dynamics::STANDARD_GRAVITY_M_S2 / 0.5,
            hover_thrust: 0.5,
            drag_linear_n_s_m: [0.3, 0.3, 0.4],
            drag_quadratic_n_s2_m2: [0.02, 0.02, 0.02],
            rate_time_constant_s: [0.05, 0.05, 0.1],
            rate_gain: [1.0; 3],
            rate_lag_gain: [0.25; 3],
            start_gain: crate::model::nominal::RECORDED_START,
            force_offset_n: [0.0; 3],
            rate_offset_rad_s: [0.0; 3],
            fit_r2: [1.0; 6],
            samples: 0,
            groups: Vec::new(),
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

/// The fused update's losses and every weight's gradient, against the same update in
/// burn's tensor ops and autodiff, with every term of the loss at work: a barrier the
/// hover starts press against, a saturation cost every mean pays, spreads the clamp cuts.
#[test]
fn the_fused_update_is_the_tensor_update() {
    let (trainer, world, buffer) = setup();
    let config = PolicyConfig {
        envelope_cost: 3.0,
        saturation_from: 0.0,
        saturation_cost: 0.5,
        entropy: 0.01,
        roughness_cost: 1.0,
        disagreement_cost: 100.0,
        // Bootstraps that weigh, from a critic that has learnt fast.
        lambda: 0.5,
        critic_learning_rate: 0.03,
        ..trainer.config.clone()
    };
    let bounds = Bounds {
        max_tilt_rad: 0.05,
        max_rate_rad_s: 0.3,
        max_speed_m_s: 0.5,
    };
    let fresh = || {
        let mut trainer = PolicyTrainer::new(config.clone(), ActionScale::ROUND, bounds);
        // A critic that has learnt something, so that its bootstraps carry a gradient.
        for _ in 0..5 {
            let starts = trainer.starts(&buffer, world.action_memory()).unwrap();
            trainer.update(&world, &starts).unwrap();
        }
        trainer
    };
    let (mut ours, mut theirs) = (fresh(), fresh());
    let starts = ours.starts(&buffer, world.action_memory()).unwrap();
    // The same draw leaves the other's noise where this one's is.
    theirs.starts(&buffer, world.action_memory()).unwrap();
    let fused = ours.fused_pass(&world, &starts);
    let tensors = theirs.tensor_pass(&world, &starts, Stepping::MeanResidual);
    let (have, want) = (fused.stats, tensors.stats);
    for (name, h, w) in [
        ("reward", have.reward, want.reward),
        ("return", have.ret, want.ret),
        ("actor loss", have.actor_loss, want.actor_loss),
        ("critic loss", have.critic_loss, want.critic_loss),
        ("disagreement", have.disagreement, want.disagreement),
    ] {
        assert!(
            (h - w).abs() <= 1e-4 * w.abs().max(1e-3),
            "{name}: fused {h} vs tensors {w}"
        );
    }
    let (have, want) = (fused.return_scale, tensors.return_scale);
    for (h, w) in [(have.low, want.low), (have.high, want.high)] {
        assert!(
            (h - w).abs() <= 1e-4 * w.abs().max(1e-3),
            "{have:?} vs {want:?}"
        );
    }
    let numbers = |t: Tensor<2>| t.into_data().try_to_vec::<f32>().unwrap();
    let vector = |t: Tensor<1>| t.into_data().try_to_vec::<f32>().unwrap();
    let mut gradients = Vec::new();
    // Each trainer's parameters have ids of their own.
    for (net, ids, have, want) in [
        (
            "actor",
            ours.actor
                .net()
                .ids()
                .into_iter()
                .zip(theirs.actor.net().ids()),
            &fused.actor,
            &tensors.actor,
        ),
        (
            "critic",
            ours.critic
                .net()
                .ids()
                .into_iter()
                .zip(theirs.critic.net().ids()),
            &fused.critic,
            &tensors.critic,
        ),
    ] {
        for (l, (mine, other)) in ids.enumerate() {
            gradients.push((
                format!("{net} layer {l} weight"),
                numbers(have.get::<2>(mine.0).unwrap()),
                numbers(want.get::<2>(other.0).unwrap()),
            ));
            gradients.push((
                format!("{net} layer {l} bias"),
                vector(have.get::<1>(mine.1).unwrap()),
                vector(want.get::<1>(other.1).unwrap()),
            ));
        }
    }
    // The passes agree to about 1e-6 of each tensor's largest gradient: f32 summed in
    // different orders. Some terms (the roughness's pull on the previous outputs, the
    // disagreement's) move the gradients by only a few 1e-5 of it.
    for (name, have, want) in gradients {
        let largest = want.iter().fold(0.0f32, |m, v| m.max(v.abs()));
        assert!(largest > 0.0, "{name}: no gradient at all");
        for (i, (h, w)) in have.iter().zip(&want).enumerate() {
            assert!(
                (h - w).abs() <= 2e-5 * largest,
                "{name}[{i}]: fused {h} vs tensors {w} (largest {largest})"
            );
        }
    }
}
