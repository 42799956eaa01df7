//! The policy's books: its generations, which one flies, and the two rules that decide
//! it. A new policy flies only if it imagines no worse than the one flying, from the
//! same held-out starts in the same world model ([`judge`]); a promoted policy whose
//! sorties are interrupted more often than those of the policy it replaced is rolled back
//! to that one ([`Ledger::roll_back`]). So a candidate is only ever judged beside a
//! flying policy whose own flights have held up: its interrupts are the rollback's to judge.

use std::path::PathBuf;

use super::{Ledger, Verdict};

/// Seconds of policy flight before its interrupts per minute are a figure (below it, a
/// single interrupt would read as a rate).
pub const JUDGED_FLIGHT_S: f64 = 60.0;

/// One generation of the policy.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct PolicyGeneration {
    /// From the count the world models' generations share.
    pub number: u32,
    pub checkpoint: PathBuf,
    /// The world model's generation it trained and was judged in.
    pub world: u32,
    pub from_update: u64,
    pub updates: u64,
    /// Seconds of sorties recorded when it trained.
    pub sortie_seconds: f64,
    /// Mean imagined reward per step (higher is better) from the held-out starts, and the
    /// flying policy's from the same starts in the same world model.
    pub imagined: f64,
    pub incumbent: Option<f64>,
    /// The policy that flew when it was promoted: what a rollback goes back to.
    pub replaced: Option<u32>,
    #[serde(flatten)]
    pub verdict: Verdict,
    /// Why it stopped flying, when its flights were interrupted more than its forebear's.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub rolled_back: Option<String>,
}

/// Whether a policy of `updates` that imagines `candidate` may replace one that imagines
/// `incumbent` (mean reward per step, from the same starts in the same world model): no
/// worse. The first needs `first_updates` (half of `policy.updates`, what `run` trains
/// before its actor flies: an actor that has barely trained sinks or drifts off).
pub fn judge(candidate: f64, incumbent: Option<f64>, updates: u64, first_updates: u64) -> Verdict {
    if !candidate.is_finite() {
        return Verdict::Refused {
            why: "its imagined reward is not a number".to_owned(),
        };
    }
    if incumbent.is_none() && updates < first_updates {
        return Verdict::Refused {
            why: format!("{updates} updates; a first policy flies from {first_updates}"),
        };
    }
    match incumbent {
        None => Verdict::Promoted {
            why: "the first policy".to_owned(),
        },
        Some(flying) if candidate >= flying || !flying.is_finite() => Verdict::Promoted {
            why: format!("imagines {candidate:.4} per step, the flying policy {flying:.4}"),
        },
        Some(flying) => Verdict::Refused {
            why: format!(
                "imagines {candidate:.4} per step, worse than the flying policy's {flying:.4}"
            ),
        },
    }
}

impl Ledger {
    /// The policy generation that flies.
    pub fn flying_policy(&self) -> Option<&PolicyGeneration> {
        let number = self.policy?;
        self.policies.iter().find(|p| p.number == number)
    }

    /// Interrupts per minute of the sorties policy `number` flew, once it has flown
    /// [`JUDGED_FLIGHT_S`].
    pub fn interrupts_per_minute(&self, number: u32) -> Option<f64> {
        let flown = self.sorties.iter().filter(|s| s.policy == Some(number));
        let (seconds, interrupts) = flown.fold((0.0, 0u32), |(s, i), sortie| {
            (s + sortie.policy_s, i + sortie.interrupts)
        });
        (seconds >= JUDGED_FLIGHT_S).then(|| f64::from(interrupts) * 60.0 / seconds)
    }

    /// Adds `generation`, flying it if it was promoted.
    pub fn record_policy(&mut self, generation: PolicyGeneration) {
        if generation.verdict.promoted() {
            self.policy = Some(generation.number);
        }
        self.policies.push(generation);
    }

    /// Rolls the flying policy back to the one it replaced when its sorties have been
    /// interrupted more often than that one's were; why, when it did.
    pub fn roll_back(&mut self) -> Option<String> {
        let flying = self.flying_policy()?;
        let (number, before) = (flying.number, flying.replaced?);
        let ours = self.interrupts_per_minute(number)?;
        let theirs = self.interrupts_per_minute(before)?;
        if ours <= theirs {
            return None;
        }
        let why =
            format!("{ours:.2} interrupts per minute of flight, policy {before} had {theirs:.2}");
        self.policy = Some(before);
        if let Some(rolled) = self.policies.iter_mut().find(|p| p.number == number) {
            rolled.rolled_back = Some(why.clone());
        }
        Some(why)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::service::Sortie;

    fn generation(number: u32, replaced: Option<u32>) -> PolicyGeneration {
        PolicyGeneration {
            number,
            checkpoint: PathBuf::new(),
            world: 1,
            from_update: 0,
            updates: 10,
            sortie_seconds: 0.0,
            imagined: -0.5,
            incumbent: None,
            replaced,
            verdict: Verdict::Promoted { why: String::new() },
            rolled_back: None,
        }
    }

    fn sortie(policy: u32, seconds: f64, interrupts: u32) -> Sortie {
        Sortie {
            number: 0,
            started_s: 0.0,
            seconds,
            transitions: 0,
            prediction: None,
            policy_s: seconds,
            policy: Some(policy),
            interrupts,
        }
    }

    #[test]
    fn a_policy_flies_only_if_it_imagines_no_worse() {
        let judge = |candidate, incumbent| judge(candidate, incumbent, 100, 100);
        assert!(judge(-0.5, None).promoted());
        assert!(judge(-0.4, Some(-0.5)).promoted());
        assert!(judge(-0.5, Some(-0.5)).promoted());
        assert!(!judge(-0.6, Some(-0.5)).promoted());
        assert!(!judge(f64::NAN, None).promoted());
        // A first policy that has barely trained stays off the vehicle.
        assert!(!super::judge(-0.1, None, 99, 100).promoted());
        assert!(super::judge(-0.4, Some(-0.5), 99, 100).promoted());
    }

    #[test]
    fn a_policy_interrupted_more_than_the_one_it_replaced_is_rolled_back() {
        let mut ledger = Ledger::default();
        ledger.record_policy(generation(2, None));
        ledger.record_policy(generation(4, Some(2)));
        assert_eq!(ledger.policy, Some(4));
        // Policy 2: one interrupt in two minutes. Policy 4: not flown long enough yet.
        ledger.sorties = vec![sortie(2, 120.0, 1), sortie(4, 30.0, 3)];
        assert_eq!(ledger.roll_back(), None, "30 s is no figure yet");
        // Policy 4: three in a minute and a half.
        ledger.sorties.push(sortie(4, 60.0, 0));
        let why = ledger.roll_back().unwrap();
        assert!(why.contains("2.00 interrupts per minute"), "{why}");
        assert_eq!(ledger.policy, Some(2));
        assert!(ledger.policies[1].rolled_back.is_some());
        // Policy 2 replaced nothing: it stays, however it does.
        ledger.sorties.push(sortie(2, 60.0, 9));
        assert_eq!(ledger.roll_back(), None);
    }

    #[test]
    fn a_policy_interrupted_no_more_flies_on() {
        let mut ledger = Ledger::default();
        ledger.record_policy(generation(2, None));
        ledger.record_policy(generation(4, Some(2)));
        ledger.sorties = vec![sortie(2, 120.0, 2), sortie(4, 120.0, 2)];
        assert_eq!(ledger.roll_back(), None);
        assert_eq!(ledger.policy, Some(4));
    }
}
