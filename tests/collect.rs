//! Collection on the built-in SITL: chirps across trims into the replay, the supervisor's
//! fallback on a tipping gust, both autopilot flavours, and a SIGKILL in the middle.

mod common;

use std::path::Path;
use std::time::Duration;

use falcon_companion::autopilot::Flavour;
use falcon_companion::flight::{FlightOptions, FlightSummary};
use falcon_companion::link::Decoder;
use falcon_companion::protocol::dialect::{MavCmd, MavMessage};
use falcon_companion::replay::Source;
use falcon_companion::replay::store::{ReplayWriter, load};
use falcon_companion::sim::endpoint::{Faults, SitlConfig};

fn temp_dir(name: &str) -> common::Scratch {
    common::fresh_dir("collect", name)
}

async fn run(dir: &Path, sitl: SitlConfig, duration_s: f64, guid_options: bool) -> FlightSummary {
    let options = FlightOptions {
        duration_s,
        ..Default::default()
    };
    common::fly_in_process(dir, sitl, &options, guid_options).await
}

#[tokio::test]
async fn a_hundred_seconds_of_chirps_across_trims_fill_the_replay() {
    let dir = temp_dir("px4");
    let summary = run(&dir, SitlConfig::default(), 100.0, false).await;
    assert!(summary.interrupts.is_empty(), "{:?}", summary.interrupts);
    // Chirps across trims are flight, not a change of the vehicle.
    assert_eq!(summary.vehicle_changes, [], "false alarms");
    assert!(
        (1900..=2100).contains(&summary.recorded.transitions),
        "{} transitions at 20 Hz for 100 s",
        summary.recorded.transitions
    );
    assert!(summary.chirps >= 15, "{} chirps", summary.chirps);
    assert!(
        summary.recorded.chirp_transitions >= 600,
        "{} chirp transitions",
        summary.recorded.chirp_transitions
    );
    let loaded = load(&dir.join("replay.bin")).unwrap();
    assert_eq!(
        loaded.transitions.len() as u64,
        summary.recorded.transitions
    );
    let chirp: Vec<_> = loaded
        .transitions
        .iter()
        .filter(|t| t.source == Source::Chirp)
        .collect();
    let range = |i: usize| {
        chirp
            .iter()
            .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), t| {
                (lo.min(t.state[i]), hi.max(t.state[i]))
            })
    };
    let (p_lo, p_hi) = range(9);
    assert!(
        p_lo < -0.3 && p_hi > 0.3,
        "roll rate covered {p_lo}..{p_hi}"
    );
    let (u_lo, u_hi) = range(3);
    assert!(
        u_lo < -0.5 && u_hi > 0.5,
        "several trims: forward speed {u_lo}..{u_hi}"
    );
}

#[tokio::test]
async fn the_ardupilot_personality_collects_the_same_way() {
    let dir = temp_dir("ardupilot");
    let summary = run(
        &dir,
        SitlConfig {
            personality: Flavour::Ardupilot,
            ..Default::default()
        },
        40.0,
        true,
    )
    .await;
    assert!(summary.interrupts.is_empty(), "{:?}", summary.interrupts);
    assert!(summary.recorded.chirp_transitions >= 200, "{summary:?}");
}

/// Frames of our own (component 191) and the autopilot's, in recorded order.
fn tlog_frames(path: &Path) -> Vec<(u8, MavMessage)> {
    let bytes = std::fs::read(path).unwrap();
    let mut decoder = Decoder::default();
    decoder.push(&bytes);
    std::iter::from_fn(|| decoder.next_frame())
        .map(|f| (f.header.component_id, f.message))
        .collect()
}

#[tokio::test]
async fn a_payload_picked_up_while_collecting_is_told_to_the_log_and_the_ground_station() {
    let dir = temp_dir("payload");
    let faults: Faults = toml::from_str("[payload]\nat_s = 40\nmass_fraction = 0.3\n").unwrap();
    let vehicle = std::sync::Arc::new(tokio::sync::watch::channel(None).0);
    let options = FlightOptions {
        duration_s: 50.0,
        vehicle: Some(vehicle.clone()),
        ..Default::default()
    };
    let sitl = SitlConfig {
        faults,
        ..Default::default()
    };
    let summary = common::fly_in_process(&dir, sitl, &options, false).await;
    let thrust: Vec<_> = summary
        .vehicle_changes
        .iter()
        .filter(|c| c.to_string().contains("thrust per command"))
        .collect();
    let [change] = thrust[..] else {
        panic!("one change of thrust: {:?}", summary.vehicle_changes);
    };
    // Vehicle time on the grid: within a second of the pickup, and less thrust per
    // command (the configured mass is held).
    assert!((40.0..41.0).contains(&change.at_s), "{change:?}");
    assert!(change.relative < -0.1, "{change}");
    let told = tlog_frames(&dir.join("link.tlog"))
        .into_iter()
        .any(|(c, m)| {
            c == 191
                && matches!(&m, MavMessage::STATUSTEXT(t)
                if t.text.to_str().unwrap_or("").contains("vehicle changed: thrust per command -"))
        });
    assert!(told, "no STATUSTEXT said so");
    // Once settled, the trainers are told of the new vehicle: its thrust per command at
    // the configured mass is the SITL's over 1.3, within 10 %.
    let new = vehicle
        .borrow()
        .clone()
        .expect("the new vehicle was published");
    assert_eq!(new.since_s, change.at_s);
    let airframe = falcon_companion::sim::airframe::Airframe::default();
    let sitl_thrust_n = 4.0 * airframe.validate().unwrap().max_rotor_thrust_n;
    let ratio = new.nominal.thrust_n / (sitl_thrust_n / 1.3);
    assert!(
        (0.9..1.1).contains(&ratio),
        "{} N: {ratio}",
        new.nominal.thrust_n
    );
    assert_eq!(
        new.nominal.force_offset_n, [0.0; 3],
        "no wind in a checkpoint"
    );
}

/// The rate loops' integrators hide a motor wearing out from the rates; the motor
/// outputs the SITL streams (SERVO_OUTPUT_RAW, as the daemon asks for) show it. The
/// chirps move the outputs as much as the wear does, so only the flight between them
/// counts: the wear is told later than in steady flight, and nothing before it.
#[tokio::test]
async fn a_motor_wearing_out_while_collecting_is_told_from_its_output_between_the_chirps() {
    let dir = temp_dir("wear");
    let faults: Faults = toml::from_str(
        "[motor_wear]\nstart_s = 30\nramp_s = 60\nmotor = 1\nthrust_fraction = 0.7\n",
    )
    .unwrap();
    let options = FlightOptions {
        duration_s: 62.0,
        ..Default::default()
    };
    let sitl = SitlConfig {
        faults,
        ..Default::default()
    };
    let summary = common::fly_in_process(&dir, sitl, &options, false).await;
    let Some(first) = summary.vehicle_changes.first() else {
        panic!("nothing told of the wear");
    };
    assert!(
        (30.0..60.0).contains(&first.at_s),
        "{:?}",
        summary.vehicle_changes
    );
    let text = first.to_string();
    assert!(
        text.starts_with("vehicle changed: motor 1 output +"),
        "{text}"
    );
    let told = tlog_frames(&dir.join("link.tlog"))
        .into_iter()
        .any(|(c, m)| {
            c == 191
                && matches!(&m, MavMessage::STATUSTEXT(t)
                if t.text.to_str().unwrap_or("").ends_with(&text))
        });
    assert!(told, "no STATUSTEXT said {text}");
}

#[tokio::test]
async fn a_tipping_gust_hands_the_vehicle_back_and_collection_resumes() {
    let dir = temp_dir("gust");
    let faults = Faults {
        tip_at_s: Some(20.0),
        ..Default::default()
    };
    let summary = run(
        &dir,
        SitlConfig {
            faults,
            ..Default::default()
        },
        50.0,
        false,
    )
    .await;
    assert_eq!(summary.interrupts.len(), 1, "{:?}", summary.interrupts);
    let interrupt = &summary.interrupts[0];
    let cause = serde_json::to_value(interrupt).unwrap()["cause"]
        .as_str()
        .unwrap()
        .to_owned();
    assert!(cause == "tilt" || cause == "rate", "{cause}");

    // On the wire: our switch to Hold, the heartbeat confirming it, then no setpoint from us
    // until we asked for OFFBOARD again.
    let frames = tlog_frames(&dir.join("link.tlog"));
    let ours = |c: u8| c == 191;
    let hold_request = frames
        .iter()
        .position(|(c, m)| ours(*c) && matches!(m, MavMessage::COMMAND_LONG(l) if l.command == MavCmd::MAV_CMD_DO_SET_MODE && l.param2 == 4.0 && l.param3 == 3.0))
        .expect("a switch to Hold was sent");
    let confirmed = hold_request
        + frames[hold_request..]
            .iter()
            .position(|(c, m)| {
                !ours(*c)
                    && matches!(m, MavMessage::HEARTBEAT(h) if h.custom_mode == 4 << 16 | 3 << 24)
            })
            .expect("Hold confirmed");
    let resumed = confirmed
        + frames[confirmed..]
            .iter()
            .position(|(c, m)| ours(*c) && matches!(m, MavMessage::COMMAND_LONG(l) if l.command == MavCmd::MAV_CMD_DO_SET_MODE && l.param2 == 6.0))
            .expect("collection asked for OFFBOARD again");
    // The vehicle clock at a frame: the newest autopilot time_boot_ms recorded before it.
    let clock_at = |index: usize| {
        frames[..index].iter().rev().find_map(|(c, m)| match m {
            MavMessage::ATTITUDE(a) if !ours(*c) => Some(f64::from(a.time_boot_ms) / 1000.0),
            MavMessage::ATTITUDE_QUATERNION(a) if !ours(*c) => {
                Some(f64::from(a.time_boot_ms) / 1000.0)
            }
            _ => None,
        })
    };
    let first_setpoint = confirmed
        + frames[confirmed..resumed]
            .iter()
            .position(|(c, m)| {
                ours(*c)
                    && matches!(
                        m,
                        MavMessage::SET_ATTITUDE_TARGET(_)
                            | MavMessage::SET_POSITION_TARGET_LOCAL_NED(_)
                    )
            })
            .expect("the stream restarts before OFFBOARD is asked for again");
    let silent_s = clock_at(first_setpoint).unwrap() - clock_at(confirmed).unwrap();
    // Nothing at all is sent while the autopilot has the vehicle: the first setpoint after
    // the handover is the proof-of-life stream of the re-engagement, after the vehicle has
    // been calm for the supervisor's recovery time.
    assert!(
        silent_s >= falcon_companion::safety::Limits::default().recover_after_s - 0.1,
        "a setpoint {silent_s:.2} s after the handover"
    );

    let loaded = load(&dir.join("replay.bin")).unwrap();
    assert_eq!(loaded.interrupts.len(), 1);
    let after = loaded
        .transitions
        .iter()
        .filter(|t| t.source == Source::Chirp && t.time_s > interrupt.time_s)
        .count();
    assert!(
        after > 50,
        "collection resumed after recovery: {after} chirp transitions after the interrupt"
    );
}

#[test]
fn a_sigkill_mid_collection_loses_at_most_the_last_second_and_nothing_is_corrupt() {
    use std::process::Command;
    let dir = temp_dir("kill");
    let bin = env!("CARGO_BIN_EXE_falcon-companion");
    const SPEED: f64 = 4.0;
    let mut sim = common::spawn_sim_process("4", &[]);
    let mut daemon = Command::new(bin)
        .args([
            "--connect",
            &format!("udpout:127.0.0.1:{}", sim.port),
            "--data-dir",
            dir.to_str().unwrap(),
            "collect",
            "--duration",
            "100",
        ])
        .env("FALCON_LOG", "warn")
        // A SITL over UDP is a real link to the daemon: it would wait for a pilot.
        .env("FALCON_FLIGHT_ENGAGE", "auto")
        .spawn()
        .unwrap();
    // Wait for data on disk (an event, not a guess), then pull the plug.
    let replay = dir.join("replay.bin");
    let deadline = std::time::Instant::now() + Duration::from_secs(60);
    let mut seen = 0;
    while seen < 150 {
        assert!(
            std::time::Instant::now() < deadline,
            "no data reached the disk"
        );
        seen = load(&replay).map(|l| l.transitions.len()).unwrap_or(0);
        std::thread::sleep(Duration::from_millis(50));
    }
    daemon.kill().unwrap();
    daemon.wait().unwrap();
    // The vehicle's clock at the kill: stop the SITL at once (SIGTERM) and read the time
    // its summary gives.
    let terminated = Command::new("kill")
        .args(["-TERM", &sim.child.id().to_string()])
        .status()
        .unwrap();
    assert!(terminated.success());
    sim.child.wait().unwrap();
    let mut summary = String::new();
    std::io::Read::read_to_string(&mut sim.stdout, &mut summary).unwrap();
    let killed_at_s: f64 = summary
        .split("stopped at t = ")
        .nth(1)
        .and_then(|rest| rest.split_whitespace().next())
        .and_then(|t| t.parse().ok())
        .unwrap_or_else(|| panic!("no stop time in {summary:?}"));

    // What was durable at the kill, before anything reopens the file.
    let loaded = load(&replay).unwrap();
    assert!(
        loaded.transitions.len() >= seen,
        "what was on disk before the kill is still there"
    );
    let last_s = loaded.transitions.last().unwrap().time_s;
    // Flushed every second of wall time: at most a second (x speed) of vehicle time is
    // lost, and a little more passes on the SITL between the two kills.
    assert!(
        last_s >= killed_at_s - SPEED * 1.0 - 0.5,
        "the last durable record is at {last_s:.2} s, the kill at {killed_at_s:.2} s"
    );
    assert!(
        loaded.corrupt_tail_bytes == 0 || loaded.torn_tail,
        "a kill can tear the last record, never damage one"
    );
    assert!(loaded.damaged.is_empty());
    assert!(loaded.transitions.iter().all(|t| t.is_finite()));
    assert!(
        loaded
            .transitions
            .windows(2)
            .all(|w| w[1].time_s > w[0].time_s && w[1].segment >= w[0].segment),
        "records are in order"
    );
    // Restarting appends after the good records (a torn tail, if any, is cut).
    let (_writer, reopened) = ReplayWriter::open(&replay).unwrap();
    assert_eq!(
        reopened.transitions, loaded.transitions,
        "bit-identical after the cut"
    );
    assert_eq!(load(&replay).unwrap().corrupt_tail_bytes, 0);
}

#[tokio::test]
async fn fallbacks_are_announced_to_the_ground_station() {
    let dir = temp_dir("statustext");
    let faults = Faults {
        tip_at_s: Some(20.0),
        ..Default::default()
    };
    run(
        &dir,
        SitlConfig {
            faults,
            ..Default::default()
        },
        30.0,
        false,
    )
    .await;
    let texts: Vec<String> = tlog_frames(&dir.join("link.tlog"))
        .into_iter()
        .filter_map(|(c, m)| match m {
            MavMessage::STATUSTEXT(t) if c == 191 => Some(
                t.text
                    .to_str()
                    .unwrap_or("")
                    .trim_end_matches('\0')
                    .to_owned(),
            ),
            _ => None,
        })
        .collect();
    assert!(
        texts.iter().any(|t| t.starts_with("falcon: fallback: ")),
        "{texts:?}"
    );
    assert!(texts.iter().any(|t| t.contains("resuming")), "{texts:?}");
}

/// From the tlog, after vehicle time `after_s`: when the first raw attitude sample left the
/// envelope (tilt past `max_tilt_deg` or a body rate past `max_rate_rad_s`), and when the
/// daemon first switched to Hold.
fn violation_and_hand_back(
    path: &Path,
    after_s: f64,
    max_tilt_deg: f64,
    max_rate_rad_s: f64,
) -> (f64, f64) {
    let mut clock = 0.0;
    let (mut violation, mut hand_back) = (None, None);
    for (component, message) in tlog_frames(path) {
        match &message {
            MavMessage::ATTITUDE_QUATERNION(a) if component != 191 => {
                clock = f64::from(a.time_boot_ms) / 1000.0;
                let q = nalgebra::UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(
                    f64::from(a.q1),
                    f64::from(a.q2),
                    f64::from(a.q3),
                    f64::from(a.q4),
                ));
                let (roll, pitch, _) = q.euler_angles();
                let rate = [a.rollspeed, a.pitchspeed, a.yawspeed]
                    .iter()
                    .fold(0.0f64, |m, r| m.max(f64::from(*r).abs()));
                let out = roll.abs().max(pitch.abs()).to_degrees() > max_tilt_deg
                    || rate > max_rate_rad_s;
                if clock >= after_s && out {
                    violation.get_or_insert(clock);
                }
            }
            MavMessage::COMMAND_LONG(l)
                if component == 191
                    && clock >= after_s
                    && l.command == MavCmd::MAV_CMD_DO_SET_MODE
                    && (l.param2, l.param3) == (4.0, 3.0) =>
            {
                hand_back.get_or_insert(clock);
            }
            _ => {}
        }
    }
    (
        violation.expect("the fault took the vehicle out of the envelope"),
        hand_back.expect("the daemon handed the vehicle back"),
    )
}

/// The supervisor acts on the freshest telemetry: the switch to Hold goes out no later
/// than one telemetry period (50 Hz) after the first sample out of the envelope (sooner
/// when another limit, speed or height, went first).
#[tokio::test]
async fn the_hand_back_follows_the_first_sample_out_of_the_envelope_within_one_telemetry_period() {
    use falcon_companion::sim::endpoint::faults::MotorFailure;
    const FAULT_S: f64 = 20.0;
    for (name, faults) in [
        (
            "gust",
            Faults {
                tip_at_s: Some(FAULT_S),
                ..Default::default()
            },
        ),
        (
            "motor",
            Faults {
                motor_failure: Some(MotorFailure {
                    at_s: FAULT_S,
                    motor: 1,
                    thrust_fraction: 0.2,
                }),
                ..Default::default()
            },
        ),
    ] {
        let dir = temp_dir(&format!("latency-{name}"));
        let sitl = SitlConfig {
            faults,
            ..Default::default()
        };
        run(&dir, sitl, 30.0, false).await;
        let limits = falcon_companion::safety::Limits::default();
        let (violation, hand_back) = violation_and_hand_back(
            &dir.join("link.tlog"),
            FAULT_S,
            limits.max_tilt_rad.to_degrees(),
            limits.max_measured_rate_rad_s,
        );
        assert!(
            hand_back <= violation + 0.02 + 1e-6,
            "{name}: out of the envelope at {violation:.3} s, Hold asked for at {hand_back:.3} s"
        );
    }
}
