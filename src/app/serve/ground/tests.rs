use super::*;
use crate::model::synthetic::synthetic_buffer;
use crate::replay::Transition;
use crate::replay::compaction::held_out;

/// What a generation takes of `flight`.
fn gathered(flight: &[Transition]) -> Gathered {
    gather(|each| {
        flight.iter().for_each(each);
        Ok::<(), std::convert::Infallible>(())
    })
    .unwrap()
}

/// A synthetic flight of 150 s (one segment; 80-100 s is held out).
fn flight() -> Vec<Transition> {
    synthetic_buffer(3000).iter().copied().collect()
}

/// The next physics generation on `flight`, trained and judged.
fn physics(
    data_dir: &Path,
    settings: &Config,
    ledger: &Ledger,
    flight: &[Transition],
    flown_s: f64,
    watch: &Watch,
) -> Generation {
    let kind = ModelKind::Physics;
    let plan = Plan {
        kind,
        flown_s,
        vehicle: None,
    };
    generation(data_dir, settings, ledger, plan, gathered(flight), watch)
        .unwrap()
        .unwrap()
}

/// What a ground trainer under test is watched with: never stopped.
struct Watched {
    stop: CancellationToken,
    turns: AtomicU64,
    gauges: Gauges,
}

impl Default for Watched {
    fn default() -> Self {
        Self {
            stop: CancellationToken::new(),
            turns: AtomicU64::new(0),
            gauges: Gauges::new(),
        }
    }
}

impl Watched {
    fn watch(&self) -> Watch<'_> {
        Watch {
            stop: &self.stop,
            turns: &self.turns,
            gauges: &self.gauges,
        }
    }
}

/// A quick service: one-member physics models, 60 updates a generation.
fn settings(data_dir: &Path) -> Config {
    let mut settings = Config {
        data_dir: data_dir.to_owned(),
        ..Config::default()
    };
    settings.serve.updates = 60;
    settings.run.ensemble = 1;
    settings
}

#[test]
fn a_generation_trained_on_corrupted_flight_is_refused_and_the_one_flying_flies_on() {
    let scratch = crate::scratch::Scratch::new("falcon-ground-");
    let settings = settings(scratch.path());
    let watched = Watched::default();
    let watch = watched.watch();
    let flight = flight();
    let mut ledger = Ledger::default();
    let first = physics(scratch.path(), &settings, &ledger, &flight, 150.0, &watch);
    assert!(first.verdict.promoted(), "{first:?}");
    let meta = checkpoint::read_meta(&first.checkpoint).unwrap();
    assert_eq!(
        meta.generation,
        Some(1),
        "the checkpoint knows its generation"
    );
    ledger.record(first);
    assert!(
        watched.turns.load(Ordering::Relaxed) >= 60,
        "every update turns the watchdog's count"
    );

    // The next sortie's recording is corrupt where the trainer sees it (the rate
    // setpoints' signs flipped, as a mixed-up axis convention would), true where it is
    // judged: what it learns there is wrong, and the judge sees it.
    let mut corrupted = flight.clone();
    let judged = gathered(&flight).held_out.len();
    assert!(judged > 0 && judged < flight.len() / 4, "{judged}");
    for t in &mut corrupted {
        if !held_out(t) {
            for rate in &mut t.action[..3] {
                *rate = -*rate;
            }
        }
    }
    let second = physics(
        scratch.path(),
        &settings,
        &ledger,
        &corrupted,
        300.0,
        &watch,
    );
    assert!(!second.verdict.promoted(), "{second:?}");
    assert_eq!(second.from_update, 60, "it carried on from the one flying");
    ledger.record(second);
    assert_eq!(ledger.flying(ModelKind::Physics).unwrap().number, 1);

    // The same flight, uncorrupted, trained on further: no worse, so it flies.
    let third = physics(scratch.path(), &settings, &ledger, &flight, 450.0, &watch);
    assert!(third.verdict.promoted(), "{third:?}");
}

#[test]
fn a_policy_generation_trains_in_the_flying_model_and_flies_only_if_it_imagines_no_worse() {
    let scratch = crate::scratch::Scratch::new("falcon-ground-policy-");
    let mut settings = settings(scratch.path());
    settings.serve.policy_updates = 10;
    settings.policy.batch = 32;
    // A first policy flies from 20 updates: the second round's.
    settings.policy.updates = 40;
    let watched = Watched::default();
    let watch = watched.watch();
    let flight = flight();
    let mut ledger = Ledger::default();
    assert!(
        !policy::due(&ledger, &settings, 150.0),
        "no world to imagine in"
    );
    let world = physics(scratch.path(), &settings, &ledger, &flight, 150.0, &watch);
    ledger.record(world);
    assert!(policy::due(&ledger, &settings, 150.0));
    let train = |ledger: &Ledger, flown_s| {
        policy::generation(
            scratch.path(),
            &settings,
            ledger,
            &gathered(&flight),
            flown_s,
            &watch,
        )
        .unwrap()
        .unwrap()
    };
    // Too few updates to fly yet: kept, and trained on next time.
    let barely = train(&ledger, 150.0);
    assert!(!barely.verdict.promoted(), "{barely:?}");
    assert_eq!((barely.number, barely.world, barely.updates), (2, 1, 10));
    ledger.record_policy(barely);
    assert!(policy::offered(&ledger).unwrap().is_none());
    assert!(
        !policy::due(&ledger, &settings, 150.0),
        "trained in this world"
    );
    assert!(policy::due(
        &ledger,
        &settings,
        150.0 + settings.serve.generation_every_s
    ));
    let first = train(&ledger, 300.0);
    assert!(first.verdict.promoted(), "{first:?}");
    assert_eq!((first.from_update, first.updates), (10, 20));
    assert!(first.imagined.is_finite() && first.incumbent.is_none());
    ledger.record_policy(first);
    let offered = policy::offered(&ledger).unwrap().unwrap();
    assert_eq!(offered.generation, 3);

    // The next one carries on from it and is judged beside it from the same starts.
    let second = train(&ledger, 450.0);
    assert_eq!((second.from_update, second.updates), (20, 30));
    let incumbent = second.incumbent.unwrap();
    assert_eq!(second.replaced, Some(3));
    assert_eq!(
        second.verdict.promoted(),
        second.imagined >= incumbent,
        "{second:?}"
    );
    assert!(second.checkpoint.exists());
}

#[test]
fn a_sortie_is_predicted_live_only_on_flight_the_flying_model_never_trained_on() {
    let scratch = crate::scratch::Scratch::new("falcon-ground-live-");
    let settings = settings(scratch.path());
    let watched = Watched::default();
    let watch = watched.watch();
    let flight = flight();
    let (trained, later) = flight.split_at(2000);
    let mut ledger = Ledger::default();
    let first = physics(scratch.path(), &settings, &ledger, trained, 150.0, &watch);
    ledger.record(first);
    let sortie = crate::service::Sortie {
        number: 1,
        started_s: flight[0].time_s,
        seconds: 150.0,
        transitions: flight.len(),
        prediction: None,
        policy_s: 0.0,
        policy: None,
        interrupts: 0,
    };
    ledger.sorties.push(sortie);
    let mut books = Books {
        ledger,
        read_to: None,
        // 40-70 s: trained on (80-100 s is held out, so it never saw that).
        newest: trained[800..1400].iter().copied().collect(),
        grown: true,
    };
    let mut flying = None;
    // The newest flight is what it trained on: it says nothing of how well it predicts.
    predict_newest(&mut books, &mut flying, &watch).unwrap();
    assert_eq!(books.ledger.sorties[0].prediction, None);
    // Flight after its training is predicted, by it.
    books.newest = later[..600].iter().copied().collect();
    predict_newest(&mut books, &mut flying, &watch).unwrap();
    let predicted = books.ledger.sorties[0].prediction.expect("predicted");
    assert_eq!(predicted.generation, 1);
    assert!(predicted.position_m.is_finite(), "{predicted:?}");

    // A sortie its model was promoted too late to predict while it was the newest (after
    // the hand-back) is predicted once the next one is flown, from its flight still held.
    books.ledger.sorties[0].prediction = None;
    let mut second = books.ledger.sorties[0].clone();
    (second.number, second.transitions) = (2, 100);
    books.ledger.sorties.push(second);
    predict_newest(&mut books, &mut flying, &watch).unwrap();
    assert!(books.ledger.sorties[0].prediction.is_some());

    // Trained on all of a sortie but its held-out share (80-100 s), as a generation that
    // came after the hand-back is, it is judged there.
    books.ledger.sorties.truncate(1);
    books.ledger.sorties[0].prediction = None;
    books.ledger.generations[0].trained_through = Some((0, 119.0));
    books.newest = trained[1400..].iter().copied().collect();
    predict_newest(&mut books, &mut flying, &watch).unwrap();
    assert!(books.ledger.sorties[0].prediction.is_some());
}

#[test]
fn a_generation_after_a_change_adopts_the_new_vehicle_and_says_so() {
    let scratch = crate::scratch::Scratch::new("falcon-ground-adopt-");
    let settings = settings(scratch.path());
    let watched = Watched::default();
    let watch = watched.watch();
    let flight = flight();
    let ledger = Ledger::default();
    let first = physics(scratch.path(), &settings, &ledger, &flight, 150.0, &watch);
    let before = checkpoint::read_meta(&first.checkpoint)
        .unwrap()
        .model
        .nominal
        .unwrap();
    let mut nominal = before.clone();
    nominal.thrust_n *= 0.8;
    let vehicle = NewVehicle {
        since_s: flight[2500].time_s,
        nominal: nominal.clone(),
    };
    let plan = Plan {
        kind: ModelKind::Physics,
        flown_s: 150.0,
        vehicle: Some(&vehicle),
    };
    let adopted = generation(
        scratch.path(),
        &settings,
        &ledger,
        plan,
        gathered(&flight),
        &watch,
    )
    .unwrap()
    .unwrap();
    assert_eq!(adopted.adopted_since_s, Some(vehicle.since_s));
    let meta = checkpoint::read_meta(&adopted.checkpoint).unwrap();
    assert_eq!(meta.model.nominal, Some(nominal), "the checkpoint flies it");
}
