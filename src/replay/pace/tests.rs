use super::*;
use crate::replay::Source;

fn transition(i: u64) -> Transition {
    Transition {
        time_s: i as f64 * 0.05,
        state: [0.0; 12],
        action: [0.0, 0.0, 0.0, 0.5],
        dt_s: 0.05,
        source: Source::Chirp,
        segment: 0,
        measured: crate::telemetry::Measured::ALL,
        saturated: false,
    }
}

fn slot(credit: Option<u64>, done: bool) -> Slot {
    Slot { credit, done }
}

#[test]
fn the_flight_waits_for_the_slowest_trainer_and_finishes_where_the_last_let_it() {
    let (held, free) = (slot(Some(30), false), slot(None, false));
    assert_eq!(decide(&[held, slot(Some(50), false)], 29), Some(Admit::Go));
    assert_eq!(decide(&[held, slot(Some(50), false)], 30), None);
    // A trainer that holds nothing yet does not hold the flight.
    assert_eq!(decide(&[free, slot(Some(50), false)], 49), Some(Admit::Go));
    assert_eq!(decide(&[free], 1_000_000), Some(Admit::Go));
    // A finished trainer holds no longer, while another trains on.
    assert_eq!(decide(&[slot(Some(30), true), held], 29), Some(Admit::Go));
    assert_eq!(
        decide(&[slot(Some(30), true), slot(Some(60), false)], 45),
        Some(Admit::Go)
    );
    // All done: the flight records on to the furthest one let it, then it is over.
    let done = [slot(Some(30), true), slot(Some(60), true)];
    assert_eq!(decide(&done, 59), Some(Admit::Go));
    assert_eq!(decide(&done, 60), Some(Admit::Finished));
    assert_eq!(decide(&[], 10), Some(Admit::Go));
}

#[test]
fn a_pacer_holds_the_flight_lag_past_its_need_never_less_and_lets_go_when_dropped() {
    let pace = Pace::new(5);
    let pacer = pace.trainer(Some(10));
    assert_eq!(pacer.release_point(), 15);
    pacer.hold(20);
    assert_eq!(pacer.release_point(), 25);
    pacer.hold(3);
    assert_eq!(pacer.release_point(), 25, "a hold never moves back");
    let late = pace.trainer(None);
    assert_eq!(late.release_point(), 0);
    assert_eq!(decide(&pace.slots.borrow(), 24), Some(Admit::Go));
    assert_eq!(decide(&pace.slots.borrow(), 25), None);
    drop(pacer);
    assert_eq!(decide(&pace.slots.borrow(), 25), Some(Admit::Go));
    drop(late);
    assert_eq!(decide(&pace.slots.borrow(), 25), Some(Admit::Finished));
}

#[test]
fn paced_updates_take_exactly_what_they_are_due_however_much_has_arrived() {
    let (send, incoming) = std::sync::mpsc::sync_channel(1000);
    for i in 0..200 {
        send.send(transition(i)).unwrap();
    }
    let pace = Pace::new(0);
    let mut feed = Feed::paced(incoming, pace.trainer(Some(40)), 1.5);
    let mut buffer = ReplayBuffer::new(1 << 10);
    let stop = CancellationToken::new();
    feed.take_to(&mut buffer, 40, &stop);
    assert_eq!(buffer.len(), 40, "the fill");
    let mut lengths = Vec::new();
    for _ in 0..5 {
        feed.next_update(&mut buffer, &stop);
        lengths.push(buffer.len());
    }
    // 40 + floor(k * 1.5): the first update trains on the fill alone.
    assert_eq!(lengths, [40, 41, 43, 44, 46]);
    assert_eq!(feed.taken(), 46);
    assert_eq!(feed.pacer().unwrap().release_point(), 46);
    // Unpaced, an update takes everything that has arrived.
    let (send, incoming) = std::sync::mpsc::sync_channel(100);
    for i in 0..70 {
        send.send(transition(i)).unwrap();
    }
    let mut feed = Feed::unpaced(incoming);
    let mut buffer = ReplayBuffer::new(1 << 10);
    feed.next_update(&mut buffer, &stop);
    assert_eq!(buffer.len(), 70);
}

#[test]
fn a_paced_update_waits_for_its_transitions_and_stops_waiting_when_the_flight_ends() {
    let (send, incoming) = std::sync::mpsc::sync_channel(100);
    let pace = Pace::new(2);
    let mut feed = Feed::paced(incoming, pace.trainer(Some(0)), 1.0);
    let stop = CancellationToken::new();
    let sender = std::thread::spawn(move || {
        for i in 0..30 {
            send.send(transition(i)).unwrap();
        }
        // Dropped: the flight has ended after 30.
    });
    let mut buffer = ReplayBuffer::new(1 << 10);
    feed.take_to(&mut buffer, 25, &stop);
    assert_eq!(buffer.len(), 25, "it waited for all 25");
    feed.take_to(&mut buffer, 40, &stop);
    sender.join().unwrap();
    assert_eq!(
        buffer.len(),
        30,
        "it took what there was once the flight ended"
    );
    assert!(feed.ended && feed.waiting.is_empty());
}

#[tokio::test]
async fn admit_waits_until_the_trainer_asks_for_more() {
    let pace = Pace::new(1);
    let pacer = pace.trainer(Some(4));
    assert_eq!(pace.admit(4).await, Admit::Go);
    let waiting = tokio::spawn({
        let pace = pace.clone();
        async move { pace.admit(5).await }
    });
    // Every look at the slots before the trainer holds more says wait.
    tokio::task::yield_now().await;
    assert!(!waiting.is_finished());
    std::thread::spawn(move || pacer.hold(10)).join().unwrap();
    assert_eq!(waiting.await.unwrap(), Admit::Go);
}

#[test]
fn the_release_due_is_the_newest_whose_count_has_been_reached() {
    let mut releases = Releases::default();
    assert!(releases.due(100).is_none());
    releases.push(10, Arc::new("first"));
    releases.push(20, Arc::new("second"));
    assert!(releases.due(9).is_none());
    assert_eq!(**releases.due(10).unwrap(), "first");
    assert_eq!(**releases.due(19).unwrap(), "first");
    assert_eq!(**releases.due(25).unwrap(), "second");
    assert_eq!(**releases.due(u64::MAX).unwrap(), "second");
    assert_eq!(**Releases::at_once(Arc::new("now")).due(0).unwrap(), "now");
}
