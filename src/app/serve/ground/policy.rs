//! The ground trainer's policy: its turn in each poll (a rollback, then the next
//! generation when one is due), and the generations themselves, each trained on in the
//! flying world model's imagination and judged beside the one flying from the same
//! held-out starts in the same model ([`crate::service::policy`] decides).

use std::path::Path;
use std::sync::Arc;

use anyhow::Context;
use burn::module::Module;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

use super::Watch;
use crate::config::Config;
use crate::flight::OfferedPolicy;
use crate::model::{ModelKind, PhysicsModel, WorldModel, checkpoint};
use crate::policy::starts::Starts;
use crate::policy::task::{ActionScale, Bounds};
use crate::policy::train::PolicyTrainer;
use crate::service::Ledger;
use crate::service::gather::{Gathered, gather};
use crate::service::policy::{PolicyGeneration, judge};

/// The policy's turn: a rollback when the one flying is interrupted more than the one it
/// replaced, then the next generation when one is due. Whether the books changed.
pub(super) fn turn(
    data_dir: &Path,
    settings: &Config,
    ledger: &mut Ledger,
    flown_s: f64,
    failed_at: &mut Option<f64>,
    watch: &Watch,
) -> bool {
    let mut changed = false;
    if let Some(why) = ledger.roll_back() {
        let back_to = ledger.policy.unwrap_or_default();
        tracing::warn!("the policy flying is rolled back to generation {back_to}: {why}");
        watch
            .gauges
            .notice
            .send_replace(format!("policy rolled back to gen {back_to}"));
        changed = true;
    }
    let retry = failed_at.is_none_or(|at| flown_s - at >= settings.serve.generation_every_s);
    if retry && !watch.stopped() && due(ledger, settings, flown_s) {
        let replay = data_dir.join(crate::replay::store::REPLAY_FILE);
        let trained = gather(|each| super::from_replay(&replay, each))
            .and_then(|flight| generation(data_dir, settings, ledger, &flight, flown_s, watch));
        match trained {
            Ok(Some(generation)) => {
                let (word, why) = match &generation.verdict {
                    crate::service::Verdict::Promoted { why } => ("flies", why.clone()),
                    crate::service::Verdict::Refused { why } => ("refused", why.clone()),
                };
                tracing::info!(
                    generation = generation.number,
                    world = generation.world,
                    updates = generation.updates,
                    "policy generation {} {word}: {why}",
                    generation.number
                );
                watch
                    .gauges
                    .notice
                    .send_replace(format!("gen {} policy {word}", generation.number));
                ledger.record_policy(generation);
                *failed_at = None;
                changed = true;
            }
            Ok(None) => {}
            Err(error) => {
                tracing::warn!("the policy generation failed: {error:#}");
                *failed_at = Some(flown_s);
            }
        }
    }
    if changed {
        offer(ledger, watch.gauges);
        if let Err(error) = super::write_promoted(data_dir, ledger) {
            tracing::warn!("{error:#}");
        }
        super::prune_generations(data_dir, ledger);
    }
    changed
}

/// Offers the sorties the policy that flies now.
pub(super) fn offer(ledger: &Ledger, gauges: &super::Gauges) {
    match offered(ledger) {
        Ok(offered) => {
            gauges.policy.send_replace(offered);
        }
        Err(error) => {
            tracing::warn!("the flying policy cannot be loaded; the sorties chirp: {error:#}");
            gauges.policy.send_replace(None);
        }
    }
}

/// Whether a policy generation is due: a physics model flies, and no policy has trained
/// in it yet, or `serve.generation_every_s` more seconds of sorties came in since one did.
pub(super) fn due(ledger: &Ledger, settings: &Config, flown_s: f64) -> bool {
    let Some(world) = ledger.flying(ModelKind::Physics) else {
        return false;
    };
    ledger.policies.last().is_none_or(|last| {
        last.world != world.number
            || flown_s - last.sortie_seconds >= settings.serve.generation_every_s
    })
}

/// Trains and judges the next policy generation on `flight` (`None` when the service
/// stopped meanwhile).
pub(super) fn generation(
    data_dir: &Path,
    settings: &Config,
    ledger: &Ledger,
    flight: &Gathered,
    flown_s: f64,
    watch: &Watch,
) -> anyhow::Result<Option<PolicyGeneration>> {
    let world_generation = ledger
        .flying(ModelKind::Physics)
        .context("no physics model flies to imagine in")?;
    let world = load_world(&world_generation.checkpoint)?;
    let number = ledger.next_number();
    let incumbent = ledger.flying_policy();
    // It carries on from the one flying; before one flies, from the newest (a first
    // policy refused for too few updates trains on toward them).
    let parent = incumbent.or(ledger.policies.last());
    let limits = settings.limits();
    let mut trainer = match parent {
        Some(parent) => crate::policy::checkpoint::load(&parent.checkpoint)?,
        None => PolicyTrainer::new(
            crate::policy::PolicyConfig {
                seed: u64::from(number),
                ..settings.policy.clone()
            },
            ActionScale {
                hover_thrust: world.nominal().hover_thrust,
                ..ActionScale::spanning(&limits.envelope)
            },
            Bounds::of(&limits),
        ),
    };
    let from_update = trainer.updates();
    let memory = world.action_memory();
    tracing::info!(
        generation = number,
        world = world_generation.number,
        from_update,
        "training the next policy generation"
    );
    // Both judged from the same starts, drawn from the flight neither trained on; the one
    // flying before it trains on from it (when it is the parent, as it is once one flies).
    let mut rng = ChaCha8Rng::seed_from_u64(u64::from(number));
    let judged = Starts::sample(
        &flight.held_out,
        &settings.policy,
        memory,
        &trainer.scale(),
        &mut rng,
        &crate::model::training_device(),
    )
    .context("too little held-out flight to judge the policy on")?;
    let flying = match incumbent {
        Some(flying) if parent.is_some_and(|p| p.number == flying.number) => {
            Some(trainer.imagined_reward(&world, &judged))
        }
        Some(flying) => Some(
            crate::policy::checkpoint::load(&flying.checkpoint)?.imagined_reward(&world, &judged),
        ),
        None => None,
    };
    for _ in 0..settings.serve.policy_updates {
        if watch.stopped() {
            return Ok(None);
        }
        let starts = trainer.starts(&flight.seen, memory)?;
        trainer.update(&world, &starts)?;
        watch.turn();
    }
    let checkpoint =
        crate::policy::checkpoint::save(&super::super::generation_dir(data_dir, number), &trainer)?;
    let imagined = trainer.imagined_reward(&world, &judged);
    Ok(Some(PolicyGeneration {
        number,
        checkpoint,
        world: world_generation.number,
        from_update,
        updates: trainer.updates(),
        sortie_seconds: flown_s,
        imagined,
        incumbent: flying,
        replaced: incumbent.map(|p| p.number),
        verdict: judge(
            imagined,
            flying,
            trainer.updates(),
            settings.policy.updates / 2,
        ),
        rolled_back: None,
    }))
}

/// The policy that flies, for the sorties (`None` before one is promoted).
pub(super) fn offered(ledger: &Ledger) -> anyhow::Result<Option<OfferedPolicy>> {
    let Some(flying) = ledger.flying_policy() else {
        return Ok(None);
    };
    let trainer = crate::policy::checkpoint::load(&flying.checkpoint)?;
    Ok(Some(OfferedPolicy {
        generation: flying.number,
        actor: Arc::new(trainer.snapshot()),
    }))
}

fn load_world(dir: &Path) -> anyhow::Result<PhysicsModel> {
    match checkpoint::load(dir, &crate::model::training_device())?.0 {
        // Fixed in imagination: no gradient for its weights.
        WorldModel::Physics(model) => Ok(model.no_grad()),
        WorldModel::Rnn(_) => anyhow::bail!("{} holds no physics model", dir.display()),
    }
}
