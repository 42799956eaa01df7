//! On a real vehicle the pilot engages the daemon: in "pilot" mode it never arms or takes
//! off, streams a hold while the vehicle could be taken, flies only once the pilot switches
//! to Offboard (GUIDED), and lets go the moment the pilot switches away or moves a stick.
//! The pilot is the SITL's script, on the vehicle clock, in lockstep: the same run every
//! time, however loaded the machine.

mod common;

use std::path::Path;

use falcon_companion::config::Engage;
use falcon_companion::flight::{FlightOptions, FlightSummary};
use falcon_companion::link::Decoder;
use falcon_companion::protocol::dialect::{MavCmd, MavMessage};
use falcon_companion::protocol::{COMPANION_COMPONENT_ID, Flavour, Mode};
use falcon_companion::replay::Source;
use falcon_companion::replay::store::load;
use falcon_companion::safety::supervisor::Cause;
use falcon_companion::sim::endpoint::pilot::PilotScript;
use falcon_companion::sim::endpoint::{Faults, SitlConfig};

fn temp_dir(name: &str) -> common::Scratch {
    common::fresh_dir("engage", name)
}

/// Flies `duration_s` in pilot mode against a SITL whose pilot follows `pilot`.
async fn fly_with(
    dir: &Path,
    personality: Flavour,
    pilot: PilotScript,
    duration_s: f64,
) -> FlightSummary {
    let sitl = SitlConfig {
        personality,
        faults: Faults {
            pilot,
            ..Default::default()
        },
        ..Default::default()
    };
    fly_sitl(dir, sitl, duration_s).await
}

async fn fly_sitl(dir: &Path, sitl: SitlConfig, duration_s: f64) -> FlightSummary {
    let options = FlightOptions {
        duration_s,
        engage: Engage::Pilot,
        ..Default::default()
    };
    let ardupilot = sitl.personality == Flavour::Ardupilot;
    common::fly_in_process(dir, sitl, &options, ardupilot).await
}

/// What the tlog says, in order: (vehicle time [s], from us?, message).
fn tlog(dir: &Path) -> Vec<(f64, bool, MavMessage)> {
    let mut decoder = Decoder::default();
    decoder.push(&std::fs::read(dir.join("link.tlog")).unwrap());
    let mut clock = 0.0;
    std::iter::from_fn(|| decoder.next_frame())
        .map(|f| {
            if let MavMessage::ATTITUDE_QUATERNION(a) = &f.message {
                clock = f64::from(a.time_boot_ms) / 1000.0;
            }
            (
                clock,
                f.header.component_id == COMPANION_COMPONENT_ID,
                f.message,
            )
        })
        .collect()
}

fn is_setpoint(m: &MavMessage) -> bool {
    matches!(
        m,
        MavMessage::SET_ATTITUDE_TARGET(_) | MavMessage::SET_POSITION_TARGET_LOCAL_NED(_)
    )
}

/// The vehicle time of the first autopilot heartbeat in `mode`.
fn first_heartbeat_in(frames: &[(f64, bool, MavMessage)], personality: Flavour, mode: Mode) -> f64 {
    let custom = personality.custom_mode(mode).unwrap();
    frames
        .iter()
        .find(|(_, ours, m)| {
            !ours && matches!(m, MavMessage::HEARTBEAT(h) if h.custom_mode == custom)
        })
        .unwrap_or_else(|| panic!("the vehicle never reported {mode}"))
        .0
}

#[tokio::test]
async fn in_pilot_mode_the_daemon_never_arms_or_takes_off_and_flies_once_the_pilot_switches_to_offboard()
 {
    let dir = temp_dir("switch");
    let pilot = PilotScript {
        takeoff_at_s: Some(3.0),
        offboard_at_s: Some(12.0),
        ..Default::default()
    };
    let summary = fly_with(&dir, Flavour::Px4, pilot, 15.0).await;
    assert!(summary.chirps >= 2, "{summary:?}");
    let frames = tlog(&dir);
    for (_, ours, message) in &frames {
        if let (true, MavMessage::COMMAND_LONG(c)) = (ours, message) {
            assert!(
                !matches!(
                    c.command,
                    MavCmd::MAV_CMD_COMPONENT_ARM_DISARM | MavCmd::MAV_CMD_NAV_TAKEOFF
                ),
                "the daemon sent {:?}",
                c.command
            );
            assert!(
                !(c.command == MavCmd::MAV_CMD_DO_SET_MODE && c.param2 == 6.0),
                "the daemon asked for OFFBOARD itself"
            );
        }
    }
    let offboard = first_heartbeat_in(&frames, Flavour::Px4, Mode::Offboard);
    assert!((12.0..12.2).contains(&offboard), "switched at {offboard}");
    let first_rates = frames
        .iter()
        .find(|(_, ours, m)| *ours && matches!(m, MavMessage::SET_ATTITUDE_TARGET(_)))
        .expect("the daemon flew rates")
        .0;
    assert!(
        first_rates >= offboard,
        "rates at {first_rates} before the switch at {offboard}"
    );
    // The pilot's own flying (the takeoff and the hover) is training data too.
    let loaded = load(&dir.join("replay.bin")).unwrap();
    assert!(
        loaded
            .transitions
            .iter()
            .filter(|t| t.source == Source::Pilot)
            .count()
            > 100
    );
    assert!(loaded.transitions.iter().any(|t| t.source == Source::Chirp));
}

#[tokio::test]
async fn a_mode_switch_by_the_pilot_releases_within_one_telemetry_period_and_is_counted() {
    let dir = temp_dir("release");
    let pilot = PilotScript {
        takeoff_at_s: Some(3.0),
        offboard_at_s: Some(12.0),
        release_at_s: Some(22.0),
        ..Default::default()
    };
    let summary = fly_with(&dir, Flavour::Px4, pilot, 20.0).await;
    let pilot_interrupts: Vec<_> = summary
        .interrupts
        .iter()
        .filter(|i| matches!(&i.cause, Cause::Pilot { what } if what.contains("POSITION")))
        .collect();
    assert_eq!(pilot_interrupts.len(), 1, "{:?}", summary.interrupts);
    let frames = tlog(&dir);
    let released = first_heartbeat_in(&frames, Flavour::Px4, Mode::Position);
    // Streaming stops within one telemetry period (50 Hz, and the clock's granularity),
    // and stays off while the pilot has the vehicle (the supervisor's recovery time).
    let late = frames.iter().find(|(t, ours, m)| {
        *ours && is_setpoint(m) && (released + 0.021..released + 1.9).contains(t)
    });
    assert!(
        late.is_none(),
        "a setpoint at {:?} s after the pilot switched away at {released} s",
        late.map(|l| l.0)
    );
    // No new hand-over: the daemon stays off the vehicle.
    let mode_change = frames.iter().find(|(t, ours, m)| {
        *t > released + 0.1
            && *ours
            && matches!(m, MavMessage::COMMAND_LONG(c) if c.command == MavCmd::MAV_CMD_DO_SET_MODE)
    });
    assert!(
        mode_change.is_none(),
        "the daemon changed modes after the pilot took the vehicle at {released}: {mode_change:?}"
    );
}

#[tokio::test]
async fn a_stick_moved_past_the_deadband_gives_the_vehicle_back_in_position_mode() {
    let dir = temp_dir("stick");
    let pilot = PilotScript {
        takeoff_at_s: Some(3.0),
        offboard_at_s: Some(12.0),
        stick_at_s: Some(20.0),
        ..Default::default()
    };
    let summary = fly_with(&dir, Flavour::Px4, pilot, 15.0).await;
    let interrupt = summary
        .interrupts
        .iter()
        .find(|i| matches!(&i.cause, Cause::Pilot { what } if what.contains("stick")))
        .unwrap_or_else(|| panic!("no stick override in {:?}", summary.interrupts));
    assert!((20.0..20.2).contains(&interrupt.time_s), "{interrupt:?}");
    let frames = tlog(&dir);
    let position = first_heartbeat_in(&frames, Flavour::Px4, Mode::Position);
    assert!((20.0..20.5).contains(&position), "Position at {position}");
    assert!(
        !frames.iter().any(|(t, ours, m)| {
            *ours && is_setpoint(m) && (position + 0.021..position + 1.9).contains(t)
        }),
        "setpoints after the hand-back"
    );
}

/// A vehicle already in GUIDED when the daemon starts (as one left so by a run that
/// crashed; here it boots in GUIDED) is not a hand-over; only a switch into it is. Nor does
/// it get a standby hold: that would keep it in GUIDED under this daemon without anyone
/// handing it over.
#[tokio::test]
async fn a_vehicle_already_in_guided_is_neither_taken_nor_streamed_to_without_a_switch_into_it() {
    let dir = temp_dir("restart");
    let pilot = PilotScript {
        takeoff_at_s: Some(3.0),
        ..Default::default()
    };
    let sitl = SitlConfig {
        personality: Flavour::Ardupilot,
        initial_mode: Some(Mode::Guided),
        faults: Faults {
            pilot,
            ..Default::default()
        },
        ..Default::default()
    };
    let summary = fly_sitl(&dir, sitl, 15.0).await;
    assert_eq!(summary.chirps, 0, "{summary:?}");
    let frames = tlog(&dir);
    assert!(
        !frames.iter().any(|(_, ours, m)| *ours && is_setpoint(m)),
        "a setpoint to a vehicle nobody handed over"
    );
}
