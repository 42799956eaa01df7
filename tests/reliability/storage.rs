//! Ten hours of flight recorded under a replay budget that holds a fraction of them: the
//! budget holds, and what is kept is what the compaction rules promise.

use super::common;

use falcon_companion::dynamics::EulerState;
use falcon_companion::replay::compaction::held_out;
use falcon_companion::replay::recorder::Recorder;
use falcon_companion::replay::store::{ReplayWriter, TRANSITION_RECORD_BYTES, load};
use falcon_companion::replay::{Source, cell};
use falcon_companion::safety::supervisor::{Cause, Interrupt};
use falcon_companion::telemetry::{Action, GRID_HZ, Sample};
use nalgebra::Vector3;

const HOUR: u32 = 72_000;
/// Flight within each hour: a minute fast, three at a middling speed, hover the rest.
fn speed_at(i: u32) -> f64 {
    match i % HOUR {
        0..1_200 => 4.5,
        1_200..4_800 => 2.5,
        _ => 0.2,
    }
}

/// Grid sample `i` of level flight at `speed` m/s.
fn level(i: u32, speed: f64) -> Sample {
    let mut state = [0.0; 12];
    state[3] = speed;
    Sample::held(
        f64::from(i) / GRID_HZ,
        EulerState::from_array(&state),
        Action {
            rates_rad_s: Vector3::zeros(),
            thrust: 0.5,
        },
    )
}

#[test]
fn ten_hours_under_a_budget_for_two_keep_the_rare_flight_the_newest_and_every_interrupt() {
    let scratch = common::fresh_dir("storage", "ten-hours");
    let path = scratch.path().join("replay.bin");
    let (writer, _) = ReplayWriter::open(&path).unwrap();
    let budget = 2 * u64::from(HOUR) * TRANSITION_RECORD_BYTES;
    let mut recorder = Recorder::new(writer, 0).with_budget(budget);
    let mut largest = 0;
    for i in 0..10 * HOUR {
        recorder.record(level(i, speed_at(i)), Source::Chirp);
        if i % HOUR == HOUR / 2 {
            recorder.interrupt(&Interrupt {
                time_s: f64::from(i) / GRID_HZ,
                cause: Cause::Tilt { degrees: 50.0 },
            });
        }
        // Recording here is far faster than flight: every 100 s of it waits for a
        // compaction under way, as a vehicle's 20 Hz would give it time to finish.
        if i % 2_000 == 0 {
            recorder.settle();
            largest = largest.max(std::fs::metadata(&path).unwrap().len());
        }
    }
    recorder.settle();
    recorder.flush().unwrap();
    let recorded = recorder.recorded();
    assert!(recorded.compactions >= 5, "{recorded:?}");
    let slack = 2_000 * TRANSITION_RECORD_BYTES;
    assert!(
        largest <= budget + slack,
        "{largest} bytes on a budget of {budget}"
    );

    let loaded = load(&path).unwrap();
    let kept = &loaded.transitions;
    assert_eq!(loaded.interrupts.len(), 10, "every interrupt is kept");
    let in_cell = |speed: f64| {
        let of = cell(&{
            let mut t = kept[0];
            t.state[3] = speed;
            t
        });
        move |t: &&falcon_companion::replay::Transition| cell(t) == of
    };
    // The fast minutes, the rarest flight: every one of them, from all ten hours.
    let fast = kept.iter().filter(in_cell(4.5)).count();
    assert_eq!(fast, 10 * 1_200, "every fast step of the ten hours");
    // The over-flown cells gave way to the budget, oldest first; the newest of every
    // cell is there.
    let hover = kept.iter().filter(in_cell(0.2)).count();
    assert!(
        hover < 9 * (HOUR as usize - 4_800),
        "hover was compacted: {hover}"
    );
    for speed in [4.5, 2.5, 0.2] {
        let newest = (0..10 * HOUR - 1)
            .rev()
            .find(|&i| speed_at(i) == speed)
            .unwrap();
        let time_s = f64::from(newest) / GRID_HZ;
        assert!(
            kept.iter().any(|t| t.time_s == time_s),
            "the newest {speed} m/s is kept"
        );
    }
    let held = kept.iter().filter(|t| held_out(t)).count();
    assert!(
        held as u64 * TRANSITION_RECORD_BYTES >= budget / 3,
        "{held} held out"
    );
    assert!(held_out(kept.iter().rev().find(|t| held_out(t)).unwrap()));
}

#[test]
fn a_replay_over_its_budget_is_compacted_to_it_while_recording_goes_on() {
    let scratch = common::fresh_dir("storage", "budget");
    let path = scratch.path().join("replay.bin");
    let (writer, _) = ReplayWriter::open(&path).unwrap();
    let budget = 12 + 4_000 * TRANSITION_RECORD_BYTES;
    let mut recorder = Recorder::new(writer, 0).with_budget(budget);
    // 1000 s of hover with a fast pass of 20 s in the first minute. This records far
    // faster than a vehicle flies, so each 25 s waits for a compaction under way, as the
    // 20 Hz of a flight would.
    for i in 0..20_000 {
        let fast = (600..1000).contains(&i);
        recorder.record(level(i, if fast { 4.5 } else { 0.2 }), Source::Chirp);
        if i % 500 == 0 {
            recorder.settle();
        }
    }
    recorder.flush().unwrap();
    let recorded = recorder.recorded();
    assert!(recorded.compactions >= 3, "{recorded:?}");
    assert_eq!(recorded.transitions, 19_999);
    let bytes = std::fs::metadata(&path).unwrap().len();
    let most = budget + 500 * TRANSITION_RECORD_BYTES;
    assert!(bytes <= most, "{bytes} bytes for a budget of {budget}");
    let kept = load(&path).unwrap().transitions;
    let fast = kept.iter().filter(|t| t.state[3] > 4.0).count();
    assert_eq!(fast, 400, "the rarely flown cell keeps all of its flight");
    let newest = kept.last().unwrap().time_s;
    assert!(
        (newest - 19_998.0 / GRID_HZ).abs() < 1e-9,
        "the newest is kept: {newest}"
    );
    let held = kept.iter().filter(|t| held_out(t)).count();
    assert!(
        held >= 1_500,
        "held-out share kept whole up to half the budget: {held}"
    );
}
