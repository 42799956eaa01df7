use nalgebra::Vector3;

use super::*;
use crate::dynamics::EulerState;
use crate::replay::store::ReplayWriter;
use crate::telemetry::Action;

/// Grid sample `i` of a hover.
fn hover(i: u32) -> Sample {
    let action = Action {
        rates_rad_s: Vector3::zeros(),
        thrust: 0.5,
    };
    Sample::held(
        f64::from(i) / GRID_HZ,
        EulerState::from_array(&[0.0; 12]),
        action,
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
        recorder.record(hover(i), Source::Chirp);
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
