use super::*;
use crate::telemetry::Measured;

fn flown(sources: &[(Source, usize)]) -> Vec<Transition> {
    flown_in(0, sources)
}

fn flown_in(segment: u32, sources: &[(Source, usize)]) -> Vec<Transition> {
    let mut out = Vec::new();
    for &(source, n) in sources {
        for _ in 0..n {
            out.push(Transition {
                time_s: out.len() as f64 * 0.05,
                state: [0.0; 12],
                action: [0.0, 0.0, 0.0, 0.5],
                dt_s: 0.05,
                source,
                segment,
                measured: Measured::ALL,
                saturated: false,
            });
        }
    }
    out
}

#[test]
fn a_sortie_runs_from_hand_over_to_hand_back_whatever_the_daemon_flew_in_it() {
    let transitions = flown(&[
        (Source::Pilot, 10),
        (Source::Chirp, 20),
        // A fallback to the autopilot and back: the same sortie.
        (Source::Autopilot, 5),
        (Source::Chirp, 5),
        (Source::Pilot, 8),
        (Source::Policy, 40),
    ]);
    let found = sorties(&transitions);
    assert_eq!(found.len(), 2, "{found:?}");
    assert_eq!((found[0].number, found[0].transitions), (1, 30));
    assert!((found[0].started_s - 0.5).abs() < 1e-9);
    assert!((found[0].seconds - 1.5).abs() < 1e-9);
    assert_eq!((found[1].number, found[1].transitions), (2, 40));
    assert!(sorties(&flown(&[(Source::Pilot, 30)])).is_empty());
    // The daemon restarted with the built-in SITL: its clock starts again (in the next
    // segment, as every restart records).
    let mut twice = flown(&[(Source::Chirp, 30)]);
    twice.extend(flown_in(1, &[(Source::Chirp, 10)]));
    let found = sorties(&twice);
    assert_eq!(
        found.iter().map(|s| s.transitions).collect::<Vec<_>>(),
        [30, 10]
    );
    // The replay read again (a restart, a compaction that kept only some of it) counts
    // nothing twice, and what the books said of a sortie stays.
    let mut ledger = Ledger::default();
    assert!(twice.iter().all(|t| ledger.count(t)));
    let said = Prediction {
        generation: 3,
        position_m: 0.1,
        velocity_m_s: 0.2,
    };
    ledger.sorties[0].prediction = Some(said);
    let compacted: Vec<Transition> = twice.iter().step_by(3).copied().collect();
    assert!(!compacted.iter().any(|t| ledger.count(t)));
    assert_eq!(ledger.sorties, {
        let mut again = found;
        again[0].prediction = Some(said);
        again
    });
    let later = flown_in(2, &[(Source::Pilot, 5), (Source::Policy, 4)]);
    assert!(later.iter().all(|t| ledger.count(t)));
    assert_eq!(ledger.sorties.len(), 3);
}

fn table(groups: [f64; 4]) -> RmseTable {
    let mut c = [0.0; crate::model::STATE];
    for (g, v) in groups.iter().enumerate() {
        c[3 * g..3 * g + 3].fill(*v);
    }
    RmseTable::from_components(&c)
}

#[test]
fn a_model_flies_only_if_it_scores_no_worse_than_the_one_flying() {
    let flying = table([0.10, 0.20, 0.02, 0.10]);
    assert!(judge(&flying, None).promoted(), "the first of its kind");
    assert!(judge(&table([0.09, 0.19, 0.02, 0.10]), Some(&flying)).promoted());
    // Better in three groups, a little worse in one: no worse on balance.
    assert!(judge(&table([0.08, 0.18, 0.021, 0.10]), Some(&flying)).promoted());
    // Worse on balance.
    let worse = judge(&table([0.105, 0.21, 0.021, 0.10]), Some(&flying));
    assert!(
        matches!(&worse, Verdict::Refused { why } if why.contains("on balance")),
        "{worse:?}"
    );
    // Much worse in one group, however good the rest.
    let lopsided = judge(&table([0.02, 0.05, 0.03, 0.02]), Some(&flying));
    assert!(
        matches!(&lopsided, Verdict::Refused { why } if why.contains("attitude error is 1.50x")),
        "{lopsided:?}"
    );
    let broken = judge(&table([f64::NAN, 0.2, 0.02, 0.1]), Some(&flying));
    assert!(!broken.promoted(), "{broken:?}");
}

#[test]
fn the_ledger_flies_the_newest_promoted_generation_of_each_kind() {
    let mut ledger = Ledger::default();
    let generation = |number, model, verdict, seconds| Generation {
        number,
        model,
        checkpoint: PathBuf::from(format!("g{number}")),
        from_update: 0,
        updates: 10,
        trained_on: 100,
        sortie_seconds: seconds,
        trained_through: None,
        held_out: [Some(0.1); 4],
        incumbent: None,
        adopted_since_s: None,
        verdict,
    };
    let promoted = || Verdict::Promoted { why: String::new() };
    let refused = || Verdict::Refused { why: String::new() };
    ledger.record(generation(1, ModelKind::Physics, promoted(), 30.0));
    ledger.record(generation(2, ModelKind::Rnn, promoted(), 30.0));
    ledger.record(generation(3, ModelKind::Physics, refused(), 60.0));
    assert_eq!(ledger.flying(ModelKind::Physics).unwrap().number, 1);
    assert_eq!(ledger.trained_through_s(ModelKind::Physics), 60.0);
    assert_eq!(ledger.next_number(), 4);
    let json = serde_json::to_string(&ledger).unwrap();
    let back: Ledger = serde_json::from_str(&json).unwrap();
    assert_eq!(back, ledger);
    assert!(json.contains("\"verdict\":\"refused\""), "{json}");
}

#[test]
fn a_sortie_counts_the_policy_flying_it_and_its_interrupts_once() {
    use crate::safety::supervisor::{Cause, Interrupt};
    let transitions = flown(&[
        (Source::Pilot, 10),
        (Source::Policy, 20),
        (Source::Autopilot, 10),
    ]);
    let tilt = Interrupt {
        time_s: 1.5,
        cause: Cause::Tilt { degrees: 40.0 },
    };
    let pilot = Interrupt {
        time_s: 2.0,
        cause: Cause::Pilot {
            what: "POSITION".to_owned(),
        },
    };
    let mut ledger = Ledger {
        policy: Some(7),
        ..Ledger::default()
    };
    let read = |ledger: &mut Ledger| {
        for t in &transitions[..30] {
            ledger.count(t);
        }
        // Interrupts come in the replay where they happened.
        let counted = ledger.count_interrupt(&tilt, 0);
        for t in &transitions[30..] {
            ledger.count(t);
        }
        counted | ledger.count_interrupt(&pilot, 0)
    };
    assert!(read(&mut ledger));
    let sortie = &ledger.sorties[0];
    assert_eq!(
        (sortie.policy, sortie.interrupts),
        (Some(7), 1),
        "{sortie:?}"
    );
    assert!((sortie.policy_s - 1.0).abs() < 1e-9);
    assert!((sortie.seconds - 1.5).abs() < 1e-9);
    // Read again (a restart, a compaction): nothing counted twice, even with another
    // policy flying now.
    ledger.policy = Some(9);
    assert!(!read(&mut ledger));
    assert_eq!(ledger.sorties.len(), 1);
    assert_eq!(
        (ledger.sorties[0].policy, ledger.sorties[0].interrupts),
        (Some(7), 1)
    );
    // An interrupt while the pilot flies is nobody's.
    let mut ledger = Ledger::default();
    for t in &flown(&[(Source::Chirp, 10), (Source::Pilot, 10)]) {
        ledger.count(t);
    }
    assert!(!ledger.count_interrupt(&tilt, 0));
    assert_eq!(ledger.sorties[0].interrupts, 0);
}
