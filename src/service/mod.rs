//! The service's books, pure: which stretches of the replay were sorties, which model
//! generations were trained on what, and which of them earned the right to fly.
//!
//! A sortie is a stretch the daemon flew: from the hand-over to the hand-back, whatever
//! it flew meanwhile (chirps, the policy, the autopilot after a fallback). What the pilot
//! flew around the sorties is recorded too (it teaches the models as well) but is no
//! sortie. A generation is one round of training on everything recorded so far but the
//! held-out share; it flies only if it scores no worse than the one flying on that share.

pub mod gather;
pub mod policy;
pub mod task;

use std::collections::BTreeMap;
use std::path::PathBuf;

use crate::eval::RmseTable;
use crate::model::ModelKind;
use crate::replay::{Source, Transition};

/// A candidate group's error may exceed the incumbent's by this factor and still be "no
/// worse": two trainings on the same data differ by about this much in one group while
/// the others improve (seen on the SITL's held-out fifths).
pub const GROUP_TOLERANCE: f64 = 1.10;

/// One sortie, as the replay holds it.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Sortie {
    /// 1, 2, ... in the order flown.
    pub number: u32,
    /// Vehicle time of its first transition \[s] (the vehicle's clock restarts with it).
    pub started_s: f64,
    /// Seconds flown by the daemon.
    pub seconds: f64,
    pub transitions: usize,
    /// How well the flying world model predicted this sortie's flight that it had not
    /// trained on, 15 steps ahead (kept up to date while it is the newest).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub prediction: Option<Prediction>,
    /// Seconds the policy flew of it, and the policy generation flying then (the one the
    /// books had promoted when they counted its first policy step).
    #[serde(default)]
    pub policy_s: f64,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub policy: Option<u32>,
    /// The supervisor's interrupts during it (the envelope, the link, the model's doubt;
    /// the pilot taking the vehicle back is the sortie's end, not one of them).
    #[serde(default)]
    pub interrupts: u32,
}

/// A flying model's 15-step RMSE on a sortie's newest flight.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Prediction {
    /// The generation that predicted it.
    pub generation: u32,
    pub position_m: f64,
    pub velocity_m_s: f64,
}

/// A vehicle clock this far behind the transition before it restarted: the vehicle (or
/// the built-in SITL with the daemon) was started anew \[s].
const CLOCK_RESTART_S: f64 = 1.0;

/// The sorties in `transitions` (recorded order): see [`Ledger::count`].
pub fn sorties(transitions: &[Transition]) -> Vec<Sortie> {
    let mut ledger = Ledger::default();
    for t in transitions {
        ledger.count(t);
    }
    ledger.sorties
}

/// The last transition the books counted: the replay is read on from it, however often
/// it is read again (after a compaction, after a restart).
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Counted {
    pub segment: u32,
    pub time_s: f64,
    /// Whether the daemon flew it.
    pub flying: bool,
}

/// What became of a generation.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(tag = "verdict", rename_all = "snake_case")]
pub enum Verdict {
    /// It flies from now on.
    Promoted { why: String },
    /// It was kept on disk, and the one before it flies on.
    Refused { why: String },
}

impl Verdict {
    pub fn promoted(&self) -> bool {
        matches!(self, Self::Promoted { .. })
    }
}

/// Whether `candidate` may replace `incumbent`, by their 15-step RMSE on the same
/// held-out windows: on balance no worse (the mean of its four groups' ratios at most 1)
/// and no group much worse ([`GROUP_TOLERANCE`]). The first model of a kind has nothing
/// to beat; one whose table is not a number never flies.
pub fn judge(candidate: &RmseTable, incumbent: Option<&RmseTable>) -> Verdict {
    let names = ["position", "velocity", "attitude", "rates"];
    let ours = candidate.overall();
    if let Some(bad) = ours.iter().zip(names).find(|(v, _)| !v.is_finite()) {
        return Verdict::Refused {
            why: format!("its held-out {} error is not a number", bad.1),
        };
    }
    let Some(incumbent) = incumbent else {
        return Verdict::Promoted {
            why: "the first of its kind".to_owned(),
        };
    };
    let ratios: Vec<(f64, &str)> = ours
        .iter()
        .zip(incumbent.overall())
        .zip(names)
        .filter(|((_, theirs), _)| theirs.is_finite() && *theirs > 0.0)
        .map(|((ours, theirs), name)| (ours / theirs, name))
        .collect();
    let mean = ratios.iter().map(|(r, _)| r).sum::<f64>() / ratios.len().max(1) as f64;
    let shown = |ratios: &[(f64, &str)]| {
        ratios
            .iter()
            .map(|(r, name)| format!("{name} {r:.2}x"))
            .collect::<Vec<_>>()
            .join(", ")
    };
    let worst = ratios.iter().max_by(|a, b| a.0.total_cmp(&b.0));
    if let Some((ratio, name)) = worst.filter(|(r, _)| *r > GROUP_TOLERANCE) {
        return Verdict::Refused {
            why: format!(
                "its held-out {name} error is {ratio:.2}x the flying model's ({})",
                shown(&ratios)
            ),
        };
    }
    if mean > 1.0 {
        return Verdict::Refused {
            why: format!(
                "worse on balance on the held-out flight: {mean:.3}x ({})",
                shown(&ratios)
            ),
        };
    }
    Verdict::Promoted {
        why: format!(
            "no worse on the held-out flight: {mean:.3}x ({})",
            shown(&ratios)
        ),
    }
}

/// One generation of one model.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Generation {
    /// 1, 2, ... across kinds, in the order trained.
    pub number: u32,
    pub model: ModelKind,
    pub checkpoint: PathBuf,
    /// The updates it carried on from (its parent's; 0 for a first one).
    pub from_update: u64,
    pub updates: u64,
    /// What it trained on: transitions, and the seconds of sorties recorded by then.
    pub trained_on: usize,
    pub sortie_seconds: f64,
    /// The newest transition it trained on (its segment and vehicle time): the flight
    /// after it is flight it never saw, which its live prediction is measured on.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub trained_through: Option<(u32, f64)>,
    /// Its 15-step RMSE on the held-out share (position, velocity, attitude, rates;
    /// `None` where nothing measured a group), and the flying model's on the same windows.
    pub held_out: [Option<f64>; 4],
    pub incumbent: Option<[Option<f64>; 4]>,
    /// The change of the vehicle it adopted (its vehicle time \[s]), if any.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub adopted_since_s: Option<f64>,
    #[serde(flatten)]
    pub verdict: Verdict,
}

/// A table's four overall errors, as the ledger keeps them.
pub fn groups(table: &RmseTable) -> [Option<f64>; 4] {
    table.overall().map(|v| v.is_finite().then_some(v))
}

/// Everything the service has done (`service.json`).
#[derive(Debug, Clone, Default, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Ledger {
    pub sorties: Vec<Sortie>,
    pub generations: Vec<Generation>,
    /// The generation that flies, per kind.
    pub promoted: BTreeMap<ModelKind, u32>,
    /// Where the count of sorties stands.
    #[serde(default)]
    pub counted: Option<Counted>,
    /// The policy's generations, and the one that flies.
    #[serde(default)]
    pub policies: Vec<policy::PolicyGeneration>,
    #[serde(default)]
    pub policy: Option<u32>,
    /// The last interrupt counted: (the segment it came in, its vehicle time).
    #[serde(default)]
    pub interrupts_counted: Option<(u32, f64)>,
}

impl Ledger {
    /// The generation of `kind` that flies.
    pub fn flying(&self, kind: ModelKind) -> Option<&Generation> {
        let number = self.promoted.get(&kind)?;
        self.generations.iter().find(|g| g.number == *number)
    }

    /// Seconds of sorties the newest generation of `kind` had seen (0 before the first).
    pub fn trained_through_s(&self, kind: ModelKind) -> f64 {
        self.generations
            .iter()
            .rev()
            .find(|g| g.model == kind)
            .map_or(0.0, |g| g.sortie_seconds)
    }

    /// Counts `t`, the next transition of the replay in recorded order, into the sorties,
    /// unless it was counted before: the replay's transitions come in rising (segment,
    /// vehicle time), so one no later than the last counted was. Whether it was new.
    ///
    /// A sortie is each maximal run of transitions the daemon flew. A gap inside one (the
    /// autopilot's fallback, a short dropout) does not end it; the pilot or the ground
    /// station taking the vehicle does, and so does a vehicle clock that restarted.
    pub fn count(&mut self, t: &Transition) -> bool {
        let last = self.counted;
        if last.is_some_and(|c| (t.segment, t.time_s) <= (c.segment, c.time_s)) {
            return false;
        }
        let daemon = t.source != Source::Pilot;
        let restarted = last.is_some_and(|c| t.time_s < c.time_s - CLOCK_RESTART_S);
        if daemon && (!last.is_some_and(|c| c.flying) || restarted) {
            self.sorties.push(Sortie {
                number: self.sorties.len() as u32 + 1,
                started_s: t.time_s,
                seconds: 0.0,
                transitions: 0,
                prediction: None,
                policy_s: 0.0,
                policy: None,
                interrupts: 0,
            });
        }
        self.counted = Some(Counted {
            segment: t.segment,
            time_s: t.time_s,
            flying: daemon,
        });
        if let (true, Some(sortie)) = (daemon, self.sorties.last_mut()) {
            sortie.seconds += t.dt_s;
            sortie.transitions += 1;
            if t.source == Source::Policy {
                sortie.policy_s += t.dt_s;
                sortie.policy = sortie.policy.or(self.policy);
            }
        }
        true
    }

    /// Counts `interrupt`, read in the replay after a transition of `segment`, into the
    /// sortie it interrupted, unless it was counted before (a replay read again after a
    /// compaction or a restart: interrupts come in rising (segment, vehicle time) as the
    /// transitions do) or came while the pilot flew. Whether it was counted.
    pub fn count_interrupt(
        &mut self,
        interrupt: &crate::safety::supervisor::Interrupt,
        segment: u32,
    ) -> bool {
        let Some(counted) = self.counted else {
            return false;
        };
        let key = (segment, interrupt.time_s);
        if self.interrupts_counted.is_some_and(|last| key <= last) {
            return false;
        }
        self.interrupts_counted = Some(key);
        let by_pilot = matches!(
            interrupt.cause,
            crate::safety::supervisor::Cause::Pilot { .. }
        );
        match self.sorties.last_mut() {
            Some(sortie) if counted.flying && !by_pilot => {
                sortie.interrupts += 1;
                true
            }
            _ => false,
        }
    }

    /// The next generation's number: world models and policies share one count.
    pub fn next_number(&self) -> u32 {
        let world = self.generations.last().map(|g| g.number);
        let policy = self.policies.last().map(|p| p.number);
        world.max(policy).map_or(1, |n| n + 1)
    }

    /// Adds `generation`, flying it if it was promoted.
    pub fn record(&mut self, generation: Generation) {
        if generation.verdict.promoted() {
            self.promoted.insert(generation.model, generation.number);
        }
        self.generations.push(generation);
    }
}

#[cfg(test)]
mod tests;
