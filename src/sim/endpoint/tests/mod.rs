//! The SITL's protocol behaviour, driven frame by frame without sockets.

use crate::protocol::dialect::*;
use mavlink::{MavHeader, MavlinkVersion};

use super::*;
use crate::sim::environment::WindConfig;
use nalgebra::Vector3;

mod ardupilot;
mod injected;
mod navigation;

const GCS: MavHeader = MavHeader {
    system_id: 255,
    component_id: 190,
    sequence: 0,
};

fn sitl(personality: Flavour) -> Sitl {
    Sitl::new(SitlConfig {
        personality,
        ..Default::default()
    })
    .unwrap()
}

fn send(sitl: &mut Sitl, message: MavMessage) -> Vec<MavMessage> {
    sitl.handle(&Frame {
        version: MavlinkVersion::V2,
        header: GCS,
        message,
        raw: Vec::new(),
    });
    sitl.take_outbox()
}

/// `command` with parameters `p` as COMMAND_LONG: everything the SITL answers.
fn command_out(sitl: &mut Sitl, command: MavCmd, p: [f32; 7]) -> Vec<MavMessage> {
    send(
        sitl,
        MavMessage::COMMAND_LONG(COMMAND_LONG_DATA {
            param1: p[0],
            param2: p[1],
            param3: p[2],
            param4: p[3],
            param5: p[4],
            param6: p[5],
            param7: p[6],
            command,
            target_system: 1,
            target_component: 1,
            confirmation: 0,
        }),
    )
}

/// `command`'s one COMMAND_ACK result.
fn command(sitl: &mut Sitl, command: MavCmd, p: [f32; 7]) -> MavResult {
    let out = command_out(sitl, command, p);
    let acks: Vec<_> = out
        .iter()
        .filter_map(|m| match m {
            MavMessage::COMMAND_ACK(a) if a.command == command => Some(a.result),
            _ => None,
        })
        .collect();
    assert_eq!(
        acks.len(),
        1,
        "exactly one ACK for {command:?}, got {out:?}"
    );
    acks[0]
}

fn run(sitl: &mut Sitl, seconds: f64) -> Vec<MavMessage> {
    sitl.advance(seconds).unwrap();
    sitl.take_outbox()
}

fn px4_mode(main: f32, sub: f32) -> [f32; 7] {
    [1.0, main, sub, 0.0, 0.0, 0.0, 0.0]
}

fn rates(roll_rate: f32, thrust: f32, mask: u8) -> MavMessage {
    MavMessage::SET_ATTITUDE_TARGET(SET_ATTITUDE_TARGET_DATA {
        time_boot_ms: 0,
        q: [1.0, 0.0, 0.0, 0.0],
        body_roll_rate: roll_rate,
        body_pitch_rate: 0.0,
        body_yaw_rate: 0.0,
        thrust,
        target_system: 1,
        target_component: 1,
        type_mask: AttitudeTargetTypemask::from_bits_truncate(mask),
    })
}

/// Streams `message` at 20 Hz for `seconds`.
fn stream(sitl: &mut Sitl, message: &MavMessage, seconds: f64) -> Vec<MavMessage> {
    let mut out = Vec::new();
    for _ in 0..(seconds / 0.05).round() as usize {
        out.extend(send(sitl, message.clone()));
        out.extend(run(sitl, 0.05));
    }
    out
}

fn arm_and_climb(sitl: &mut Sitl, altitude: f32) {
    run(sitl, 2.5);
    assert_eq!(
        command(
            sitl,
            MavCmd::MAV_CMD_COMPONENT_ARM_DISARM,
            [1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]
        ),
        MavResult::MAV_RESULT_ACCEPTED
    );
    // PX4's param7 is above mean sea level; ArduCopter's is above home, in GUIDED (it
    // boots in STABILIZE).
    let param7 = match sitl.config().personality {
        Flavour::Px4 => sitl.config().home.altitude_m as f32 + altitude,
        Flavour::Ardupilot => {
            assert_eq!(
                command(
                    sitl,
                    MavCmd::MAV_CMD_DO_SET_MODE,
                    [1.0, 4.0, 0.0, 0.0, 0.0, 0.0, 0.0]
                ),
                MavResult::MAV_RESULT_ACCEPTED
            );
            altitude
        }
    };
    assert_eq!(
        command(
            sitl,
            MavCmd::MAV_CMD_NAV_TAKEOFF,
            [0.0, 0.0, 0.0, 0.0, 0.0, 0.0, param7]
        ),
        MavResult::MAV_RESULT_ACCEPTED
    );
    run(sitl, 8.0);
    let altitude_now = -sitl.sim().truth().position_ned_m.z;
    assert!(
        (altitude_now - f64::from(altitude)).abs() < 0.2,
        "at {altitude_now} m"
    );
}

fn heartbeats(messages: &[MavMessage]) -> Vec<HEARTBEAT_DATA> {
    messages
        .iter()
        .filter_map(|m| {
            if let MavMessage::HEARTBEAT(h) = m {
                Some(h.clone())
            } else {
                None
            }
        })
        .collect()
}

#[test]
fn px4_heartbeat_says_px4_quadrotor_at_one_hertz() {
    let mut px4 = sitl(Flavour::Px4);
    // One at boot, then one a second: t = 0, 1, 2, 3.
    let beats = heartbeats(&run(&mut px4, 3.5));
    assert_eq!(beats.len(), 4);
    assert_eq!(beats[0].autopilot, MavAutopilot::MAV_AUTOPILOT_PX4);
    assert_eq!(beats[0].mavtype, MavType::MAV_TYPE_QUADROTOR);
    assert_eq!(
        beats[0].custom_mode,
        4 << 16 | 3 << 24,
        "boots in AUTO.LOITER"
    );
    assert_eq!(beats[0].system_status, MavState::MAV_STATE_STANDBY);
    assert!(
        !beats[0]
            .base_mode
            .contains(MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED)
    );
}

#[test]
fn arming_is_refused_until_the_estimator_has_converged() {
    let mut px4 = sitl(Flavour::Px4);
    run(&mut px4, 0.5);
    let arm = [1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0];
    assert_eq!(
        command(&mut px4, MavCmd::MAV_CMD_COMPONENT_ARM_DISARM, arm),
        MavResult::MAV_RESULT_TEMPORARILY_REJECTED
    );
    run(&mut px4, 2.0);
    assert_eq!(
        command(&mut px4, MavCmd::MAV_CMD_COMPONENT_ARM_DISARM, arm),
        MavResult::MAV_RESULT_ACCEPTED
    );
    assert!(px4.armed());
}

#[test]
fn px4_takes_off_then_holds_and_refuses_to_disarm_in_the_air() {
    let mut px4 = sitl(Flavour::Px4);
    arm_and_climb(&mut px4, 5.0);
    assert_eq!(px4.mode(), Mode::Hold);
    let disarm = [0.0; 7];
    assert_eq!(
        command(&mut px4, MavCmd::MAV_CMD_COMPONENT_ARM_DISARM, disarm),
        MavResult::MAV_RESULT_DENIED
    );
    let out = run(&mut px4, 1.0);
    assert!(out.iter().any(|m| matches!(m, MavMessage::EXTENDED_SYS_STATE(s) if s.landed_state == MavLandedState::MAV_LANDED_STATE_IN_AIR)));
}

/// PX4's offboardCheck asks only for a setpoint younger than COM_OF_LOSS_T: none is
/// refused, one is enough.
#[test]
fn offboard_needs_one_fresh_setpoint() {
    let mut px4 = sitl(Flavour::Px4);
    arm_and_climb(&mut px4, 5.0);
    assert_eq!(
        command(&mut px4, MavCmd::MAV_CMD_DO_SET_MODE, px4_mode(6.0, 0.0)),
        MavResult::MAV_RESULT_TEMPORARILY_REJECTED
    );
    assert_eq!(px4.mode(), Mode::Hold);
    send(&mut px4, rates(0.0, 0.5, 0b111));
    assert_eq!(
        command(&mut px4, MavCmd::MAV_CMD_DO_SET_MODE, px4_mode(6.0, 0.0)),
        MavResult::MAV_RESULT_ACCEPTED
    );
    assert_eq!(px4.mode(), Mode::Offboard);
}

#[test]
fn offboard_follows_body_rates_and_falls_back_to_hold_when_the_stream_stops() {
    let mut px4 = sitl(Flavour::Px4);
    arm_and_climb(&mut px4, 5.0);
    let hover = rates(0.0, 0.5, 128);
    stream(&mut px4, &hover, 1.5);
    assert_eq!(
        command(&mut px4, MavCmd::MAV_CMD_DO_SET_MODE, px4_mode(6.0, 0.0)),
        MavResult::MAV_RESULT_ACCEPTED
    );
    assert_eq!(px4.mode(), Mode::Offboard);
    stream(&mut px4, &rates(0.3, 0.5, 128), 0.5);
    let roll = px4.sim().truth().attitude_unit().euler_angles().0;
    assert!(roll > 0.08, "roll {roll} after 0.5 s at 0.3 rad/s");
    stream(&mut px4, &hover, 0.3);
    // The last setpoint went out one stream period before the end of the stream.
    let stopped = px4.time_s() - 0.05;
    let loss = px4.params.get("COM_OF_LOSS_T");
    while px4.mode() == Mode::Offboard {
        run(&mut px4, 0.02);
        assert!(
            px4.time_s() - stopped < loss + 0.5,
            "no failsafe within COM_OF_LOSS_T + 0.5 s"
        );
    }
    assert_eq!(px4.mode(), Mode::Hold);
    assert!(
        px4.time_s() - stopped >= loss,
        "failsafe before COM_OF_LOSS_T"
    );
}

#[test]
fn every_command_gets_an_ack_even_unsupported_ones() {
    let mut px4 = sitl(Flavour::Px4);
    assert_eq!(
        command(
            &mut px4,
            MavCmd::MAV_CMD_DO_SET_SERVO,
            [1.0, 1500.0, 0.0, 0.0, 0.0, 0.0, 0.0]
        ),
        MavResult::MAV_RESULT_UNSUPPORTED
    );
    assert_eq!(
        command(&mut px4, MavCmd::MAV_CMD_DO_SET_MODE, px4_mode(1.0, 0.0)),
        MavResult::MAV_RESULT_DENIED,
        "MANUAL needs RC"
    );
    assert_eq!(
        command(&mut px4, MavCmd::MAV_CMD_NAV_TAKEOFF, [0.0; 7]),
        MavResult::MAV_RESULT_TEMPORARILY_REJECTED,
        "disarmed"
    );
}

#[test]
fn message_interval_changes_the_stream_rate() {
    let mut px4 = sitl(Flavour::Px4);
    command(
        &mut px4,
        MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL,
        [30.0, 100_000.0, 0.0, 0.0, 0.0, 0.0, 0.0],
    );
    let attitudes = run(&mut px4, 1.0)
        .iter()
        .filter(|m| matches!(m, MavMessage::ATTITUDE(_)))
        .count();
    assert!(
        (9..=11).contains(&attitudes),
        "{attitudes} ATTITUDE in 1 s at 10 Hz"
    );
    assert_eq!(
        command(
            &mut px4,
            MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL,
            [9999.0, 1000.0, 0.0, 0.0, 0.0, 0.0, 0.0]
        ),
        MavResult::MAV_RESULT_DENIED
    );
}

#[test]
fn param_set_changes_behaviour_and_answers_with_param_value() {
    let mut px4 = sitl(Flavour::Px4);
    let out = send(
        &mut px4,
        MavMessage::PARAM_SET(PARAM_SET_DATA {
            param_value: 2.5,
            target_system: 1,
            target_component: 1,
            param_id: "COM_OF_LOSS_T".into(),
            param_type: MavParamType::MAV_PARAM_TYPE_REAL32,
        }),
    );
    assert!(matches!(&out[0], MavMessage::PARAM_VALUE(v) if v.param_value == 2.5));
    assert_eq!(px4.params.get("COM_OF_LOSS_T"), 2.5);
    let all = send(
        &mut px4,
        MavMessage::PARAM_REQUEST_LIST(PARAM_REQUEST_LIST_DATA {
            target_system: 1,
            target_component: 1,
        }),
    );
    assert_eq!(all.len(), px4.params.count());
}

#[test]
fn messages_for_another_system_are_ignored() {
    let mut px4 = sitl(Flavour::Px4);
    let out = send(
        &mut px4,
        MavMessage::PARAM_REQUEST_LIST(PARAM_REQUEST_LIST_DATA {
            target_system: 7,
            target_component: 1,
        }),
    );
    assert!(out.is_empty());
}
