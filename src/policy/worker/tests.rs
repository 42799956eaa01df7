//! Which physics model the policy's trainer imagines in: paced, the newest release due,
//! without waiting on one it does not need.

use super::*;
use crate::model::{ModelConfig, Scaling};
use std::sync::mpsc::{Sender, channel};

fn model() -> PhysicsModel {
    let buffer = crate::model::synthetic::near_hover(200);
    let WorldModel::Physics(model) = WorldModel::new(
        &ModelConfig::new(ModelKind::Physics),
        &Scaling::from_normaliser(buffer.normaliser()),
        &crate::model::training_device(),
    ) else {
        unreachable!("a physics config")
    };
    model
}

/// A world in use trained on `taken` transitions, and the physics trainer's end.
fn live(taken: u64) -> (World, Sender<WorldRelease>) {
    let (send, releases) = channel();
    let world = World {
        model: model(),
        updates: 100,
        taken,
        source: Source::Live {
            releases,
            next: None,
            ended: false,
        },
    };
    (world, send)
}

fn release(updates: u64, taken: u64) -> WorldRelease {
    WorldRelease {
        updates,
        taken,
        model: model(),
    }
}

fn plan() -> PolicyPlan {
    PolicyPlan {
        config: crate::policy::PolicyConfig::default(),
        scale: ActionScale::ROUND,
        bounds: Bounds::default(),
        data_dir: PathBuf::new(),
        checkpoint_every: 0,
        earlier: Vec::new(),
        resume_from: None,
        since: std::time::SystemTime::UNIX_EPOCH,
        world_delay: 0,
    }
}

#[test]
fn paced_the_policy_takes_the_newest_release_due_and_keeps_the_next_for_later() {
    let (mut world, physics) = live(100);
    physics.send(release(200, 243)).unwrap();
    physics.send(release(300, 386)).unwrap();
    let stop = tokio_util::sync::CancellationToken::new();
    world.refresh(&plan(), Some(300), &stop).unwrap();
    assert_eq!((world.updates, world.taken), (200, 243));
    // Due at 400, the one at 386 is taken once one past 400 has come.
    physics.send(release(400, 529)).unwrap();
    world.refresh(&plan(), Some(400), &stop).unwrap();
    assert_eq!((world.updates, world.taken), (300, 386));
    // Unpaced: the newest there is, at once.
    physics.send(release(500, 672)).unwrap();
    world.refresh(&plan(), None, &stop).unwrap();
    assert_eq!(world.updates, 500);
}

/// The warm-up model can itself be past the count due: waiting for a later one then waits
/// on transitions the policy's own hold keeps from the flight, and the run stands still
/// (it did, once).
#[test]
fn paced_the_policy_does_not_wait_when_the_model_in_use_is_already_past_due() {
    let (done, finished) = channel();
    let (mut world, physics) = live(522);
    std::thread::spawn(move || {
        let stop = tokio_util::sync::CancellationToken::new();
        world.refresh(&plan(), Some(377), &stop).unwrap();
        done.send(world.updates).unwrap();
    });
    let updates = finished
        .recv_timeout(std::time::Duration::from_secs(60))
        .expect("refresh returned without a release from the physics trainer");
    assert_eq!(updates, 100, "the model in use stays");
    drop(physics);
}

#[test]
fn paced_the_policy_stops_waiting_once_the_physics_trainer_has_ended() {
    let (mut world, physics) = live(100);
    physics.send(release(200, 243)).unwrap();
    drop(physics);
    let stop = tokio_util::sync::CancellationToken::new();
    world.refresh(&plan(), Some(1000), &stop).unwrap();
    assert_eq!(world.updates, 200, "the last release, and no wait after it");
}
