//! The live 15-step error: how well the flying world model predicts the flight of the
//! newest sorties that it never trained on (`status`, and `err15` to the ground station).

use super::books::Books;
use super::{JUDGED_STEPS, JUDGED_WINDOWS, PREDICTED_S, Watch};
use crate::eval::{evaluate, id_windows};
use crate::model::{ModelKind, WorldModel, checkpoint};
use crate::replay::ReplayBuffer;
use crate::replay::compaction::held_out;

/// The flying world model, loaded once per generation.
pub(super) struct Flying {
    generation: u32,
    model: WorldModel,
    history: usize,
}

/// How well the flying model (the physics model's, else the first kind flying) predicts
/// the last [`PREDICTED_S`] seconds of the newest sortie's flight that it never trained
/// on, 15 steps ahead: into the books and the gauges; and the same for an earlier sortie
/// not predicted yet, while its flight is among the newest [`super::HELD_S`]. Flight it trained
/// on would flatter it (it has learnt its noise); too little unseen flight keeps the
/// sortie's last figure.
pub(super) fn predict_newest(
    books: &mut Books,
    flying: &mut Option<Flying>,
    watch: &Watch,
) -> anyhow::Result<()> {
    let ledger = &mut books.ledger;
    let kinds = [ModelKind::Physics, ModelKind::Rnn];
    let Some(generation) = kinds.iter().find_map(|&kind| ledger.flying(kind)) else {
        return Ok(());
    };
    watch
        .gauges
        .generation
        .send_replace(f64::from(generation.number));
    if flying
        .as_ref()
        .is_none_or(|f| f.generation != generation.number)
    {
        let device = crate::model::device();
        let (model, meta) = checkpoint::load(&generation.checkpoint, &device)?;
        *flying = Some(Flying {
            generation: generation.number,
            model,
            history: meta.model.history,
        });
    }
    let flying = flying.as_ref().expect("loaded");
    let trained_through = generation.trained_through;
    // What it never trained on: the held-out share, and what came after its training.
    let unseen = |t: &&crate::replay::Transition| {
        held_out(t)
            || trained_through.is_none_or(|(segment, time_s)| {
                t.segment > segment || (t.segment == segment && t.time_s > time_s)
            })
    };
    let predicted = (PREDICTED_S * crate::telemetry::GRID_HZ) as usize;
    // `newest` ends with the newest sortie's flight, and before it holds the sorties
    // before: one the flying model had no chance to predict while it was the newest (it
    // was promoted after the hand-back, or trained on all of it but its held-out share)
    // is predicted now.
    let (mut end, newest) = (books.newest.len(), ledger.sorties.len());
    for (n, sortie) in ledger.sorties.iter_mut().enumerate().rev() {
        if end == 0 {
            break;
        }
        let begin = end - end.min(sortie.transitions);
        let flight = books.newest.range(begin..end);
        end = begin;
        if n + 1 != newest && sortie.prediction.is_some() {
            continue;
        }
        let mut unseen: Vec<_> = flight.filter(unseen).copied().collect();
        unseen.drain(..unseen.len().saturating_sub(predicted));
        let buffer = ReplayBuffer::holding(unseen);
        let Ok(windows) = id_windows(&buffer, flying.history, JUDGED_STEPS, JUDGED_WINDOWS, 0)
        else {
            continue;
        };
        let table = evaluate(&flying.model, &windows, flying.history).table;
        let [position_m, velocity_m_s, ..] = table.overall();
        sortie.prediction = Some(crate::service::Prediction {
            generation: flying.generation,
            position_m,
            velocity_m_s,
        });
        if n + 1 == newest {
            watch.gauges.err15.send_replace(position_m);
        }
    }
    Ok(())
}
