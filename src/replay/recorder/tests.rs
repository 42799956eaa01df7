use nalgebra::Vector3;

use super::*;
use crate::dynamics::EulerState;
use crate::replay::compaction::held_out;
use crate::replay::store::{ReplayWriter, TRANSITION_RECORD_BYTES, load};
use crate::telemetry::Action;

/// Grid sample `i` of a flight at `speed` m/s, level.
fn sample(i: u32, speed: f64) -> Sample {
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
fn a_replay_that_cannot_be_written_stops_recording_says_so_once_and_flies_on() {
    let scratch = crate::scratch::Scratch::new("falcon-recorder-full-");
    let (mut writer, _) = ReplayWriter::open(&scratch.path().join("replay.bin")).unwrap();
    writer.fill_the_disk();
    let mut recorder = Recorder::new(writer, 0);
    // More than the writer's buffer holds, so that the disk is reached.
    for i in 0..200 {
        recorder.record(sample(i, 0.0), Source::Chirp);
    }
    let recorded = recorder.recorded();
    assert!(recorded.unwritten > 0, "{recorded:?}");
    assert_eq!(
        recorded.transitions + recorded.unwritten,
        199,
        "every transition is written or counted as not"
    );
    assert_eq!(
        recorder.take_notice().as_deref(),
        Some("recording stopped: cannot write the replay")
    );
    assert_eq!(recorder.take_notice(), None, "said once");
}

#[test]
fn a_replay_over_its_budget_is_compacted_to_it_while_recording_goes_on() {
    let scratch = crate::scratch::Scratch::new("falcon-recorder-budget-");
    let path = scratch.path().join("replay.bin");
    let (writer, _) = ReplayWriter::open(&path).unwrap();
    let budget = 12 + 4_000 * TRANSITION_RECORD_BYTES;
    let mut recorder = Recorder::new(writer, 0).with_budget(budget);
    // 1000 s of hover with a fast pass of 20 s in the first minute. This records far
    // faster than a vehicle flies, so each 25 s waits for a compaction under way, as the
    // 20 Hz of a flight would.
    for i in 0..20_000 {
        let fast = (600..1000).contains(&i);
        recorder.record(sample(i, if fast { 4.5 } else { 0.2 }), Source::Chirp);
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
