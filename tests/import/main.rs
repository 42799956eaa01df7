//! Importing other people's logs: the sample PX4 ULogs (one SITL flight, one bench log
//! that never arms), broken files, and a tlog this daemon recorded.

#[path = "../common/mod.rs"]
mod common;
mod dataflash;

use std::path::{Path, PathBuf};

use falcon_companion::replay::import::{import, tlog};
use falcon_companion::telemetry::Measured;

/// The sample logs in the project's shared data (beside the checkout, as CI lays it out).
fn px4_log(name: &str) -> PathBuf {
    let path = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../shared/data/px4-logs")
        .join(name);
    assert!(
        path.exists(),
        "{} is missing: the tests expect the project's shared/ folder beside the checkout",
        path.display()
    );
    path
}

#[test]
fn a_px4_sitl_flight_imports_its_flight_not_its_ground_time() {
    let (transitions, report) = import(&px4_log("sample_px4_events.ulg"), 0).unwrap();
    assert!(
        (200..=400).contains(&transitions.len()),
        "{} transitions: {report:?}",
        transitions.len()
    );
    assert!(
        report.skipped.get("disarmed").copied().unwrap_or(0) > 100,
        "{report:?}"
    );
    // Armed on the ground before takeoff and after touchdown, by the land detector.
    assert!(
        report.skipped.get("on the ground").copied().unwrap_or(0) > 30,
        "{report:?}"
    );
    let highest = transitions
        .iter()
        .map(|t| -t.state[2])
        .fold(f64::NEG_INFINITY, f64::max);
    assert!(
        (1.5..3.0).contains(&highest),
        "took off to about 2.2 m, got {highest}"
    );
    assert!(
        transitions
            .iter()
            .all(|t| (0.0..=1.0).contains(&t.action[3])),
        "thrust comes from thrust_body, up positive"
    );
    assert!(transitions.windows(2).all(|w| w[1].time_s > w[0].time_s));
    // Position is logged at 10 Hz: every other grid point is interpolated and says so;
    // attitude (20 Hz, never more than half a period away) and rates (50 Hz) are measured
    // at every one.
    let interpolated = transitions
        .iter()
        .filter(|t| !t.measured.all_of(Measured::POSITION))
        .count();
    assert_eq!(report.marks.position_unmeasured, interpolated);
    let share = interpolated as f64 / transitions.len() as f64;
    assert!((0.4..0.6).contains(&share), "{share}");
    assert!(
        transitions
            .iter()
            .all(|t| t.measured.all_of(Measured::ATTITUDE) && t.measured.all_of(Measured::RATES))
    );
    assert!(
        transitions
            .windows(2)
            .all(|w| w[0].measured.all_of(Measured::POSITION)
                != w[1].measured.all_of(Measured::POSITION)),
        "alternating"
    );
}

#[test]
fn a_bench_log_that_never_armed_imports_nothing_and_says_why() {
    let (transitions, report) = import(&px4_log("sample.ulg"), 0).unwrap();
    assert!(transitions.is_empty());
    assert!(report.skipped["disarmed"] > 1000, "{report:?}");
    assert!(
        report.notes.iter().any(|n| n.contains("vehicle_attitude")),
        "the old schema's topics were read: {report:?}"
    );
}

#[test]
fn a_cut_off_ulog_imports_what_came_before_the_cut() {
    let bytes = std::fs::read(px4_log("sample_px4_events.ulg")).unwrap();
    let dir = common::fresh_dir("import", "cut");
    let cut = dir.join("cut.ulg");
    std::fs::write(&cut, &bytes[..bytes.len() * 2 / 3 + 7]).unwrap();
    let (transitions, report) = import(&cut, 0).unwrap();
    assert!(!transitions.is_empty());
    assert!(
        report.notes.iter().any(|n| n.contains("cut-off")),
        "{report:?}"
    );
}

#[test]
fn files_that_are_not_logs_get_a_clear_error_not_a_panic() {
    let dir = common::fresh_dir("import", "not-logs");
    let fake = dir.join("fake.ulg");
    std::fs::write(&fake, b"definitely not a ulog").unwrap();
    let error = import(&fake, 0).unwrap_err().to_string();
    assert!(error.contains("not a ULog"), "{error}");
    let noise = dir.join("noise.tlog");
    std::fs::write(
        &noise,
        (0..20_000u32)
            .map(|i| (i.wrapping_mul(2_654_435_761) >> 13) as u8)
            .collect::<Vec<_>>(),
    )
    .unwrap();
    let (transitions, report) = tlog(&noise, 0).unwrap();
    assert!(transitions.is_empty());
    assert!(
        report
            .notes
            .iter()
            .any(|n| n.contains("no autopilot heartbeat")),
        "{report:?}"
    );
    assert!(
        import(&dir.join("flight.csv"), 0)
            .unwrap_err()
            .to_string()
            .contains(".tlog, a .ulg (PX4) or a .bin")
    );
    // A .bin that is not DataFlash, and one that is this daemon's own replay file.
    let fake = dir.join("fake.bin");
    std::fs::write(&fake, b"not a dataflash log").unwrap();
    let error = import(&fake, 0).unwrap_err().to_string();
    assert!(error.contains("not an ArduPilot DataFlash log"), "{error}");
    let replay = dir.join("replay.bin");
    let mut writer = falcon_companion::replay::store::ReplayWriter::open(&replay)
        .unwrap()
        .0;
    writer.flush().unwrap();
    let error = import(&replay, 0).unwrap_err().to_string();
    assert!(error.contains("falcon-companion replay file"), "{error}");
    assert!(!falcon_companion::replay::import::is_log(&replay));
}

/// A real ArduCopter tlog (tests/data/README.md): its ardupilotmega messages decode and are
/// listed, none counts as unknown, and the report says what is missing and what the log has
/// instead.
#[test]
fn a_real_arducopter_tlog_decodes_its_dialect_and_says_what_is_missing() {
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/data/arducopter.tlog");
    let (transitions, report) = tlog(&path, 0).unwrap();
    assert!(transitions.is_empty(), "{report:?}");
    for ardupilot_only in ["AHRS", "AHRS2", "EKF_STATUS_REPORT", "HWSTATUS", "MEMINFO"] {
        assert!(
            report.messages.get(ardupilot_only).is_some_and(|&n| n > 30),
            "{ardupilot_only} decoded: {:?}",
            report.messages
        );
    }
    assert!(
        report
            .notes
            .iter()
            .all(|n| !n.contains("unknown ids") && !n.contains("CRC")),
        "{:?}",
        report.notes
    );
    let missing_action = report
        .notes
        .iter()
        .find(|n| n.contains("no ATTITUDE_TARGET"))
        .unwrap_or_else(|| panic!("{:?}", report.notes));
    assert!(
        missing_action.contains("VFR_HUD") && missing_action.contains("SERVO_OUTPUT_RAW"),
        "names what the log has instead: {missing_action}"
    );
    assert!(
        report
            .notes
            .iter()
            .any(|n| n.contains("no LOCAL_POSITION_NED")),
        "{:?}",
        report.notes
    );
}

#[tokio::test]
async fn a_tlog_this_daemon_recorded_imports_like_the_flight_it_recorded() {
    use falcon_companion::autopilot::session::Session;
    use falcon_companion::flight::{FlightOptions, fly};
    use falcon_companion::link::{Address, LinkConfig};
    use falcon_companion::replay::recorder::Recorder;
    use falcon_companion::replay::store::ReplayWriter;
    let dir = common::fresh_dir("import", "tlog-flight");
    let mut config = LinkConfig::new(Address::Sim);
    config.tlog = Some(dir.join("link.tlog"));
    let mut session = Session::new(common::in_process_link(config, Default::default()));
    let (writer, _) = ReplayWriter::open(&dir.join("replay.bin")).unwrap();
    let mut recorder = Recorder::new(writer, 0);
    let options = FlightOptions {
        duration_s: 20.0,
        ..Default::default()
    };
    let stop = tokio_util::sync::CancellationToken::new();
    let summary = fly(&mut session, &mut recorder, &options, &[], &stop)
        .await
        .unwrap();
    drop(session);
    let (transitions, report) = tlog(&dir.join("link.tlog"), 0).unwrap();
    // The tlog also holds the takeoff and the hand-back, which collect does not record.
    assert!(
        transitions.len() as u64 >= summary.recorded.transitions,
        "{} from the tlog, {} collected: {report:?}",
        transitions.len(),
        summary.recorded.transitions
    );
    // The SITL's PX4 stamps ATTITUDE_TARGET with its last attitude setpoint's time, which
    // stands still while the chirps fly rates-only Offboard, as PX4 does: no reboot is read
    // into that, and the flight is one unbroken segment.
    assert_eq!(report.segments, 1, "{report:?}");
    assert!(
        !report.skipped.contains_key("autopilot reboot"),
        "{report:?}"
    );
    // Read by its framing, a clean tlog has no CRC failures and no stray bytes.
    assert!(
        report
            .notes
            .iter()
            .all(|n| !n.contains("CRC") && !n.contains("bytes")),
        "{report:?}"
    );
    assert!(
        report.skipped.contains_key("on the ground"),
        "armed on the ground is not flight: {report:?}"
    );
}
