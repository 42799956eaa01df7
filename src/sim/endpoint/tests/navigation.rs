//! Position targets, COMMAND_INT, and the health and home a ground station reads.

use super::*;

#[test]
fn px4_offboard_flies_to_a_local_ned_position_target() {
    let mut px4 = sitl(Flavour::Px4);
    arm_and_climb(&mut px4, 5.0);
    let target = MavMessage::SET_POSITION_TARGET_LOCAL_NED(SET_POSITION_TARGET_LOCAL_NED_DATA {
        x: 3.0,
        y: -2.0,
        z: -6.0,
        type_mask: PositionTargetTypemask::from_bits_truncate(0b1111_1111_1000), // position only, yaw ignored
        target_system: 1,
        target_component: 1,
        coordinate_frame: MavFrame::MAV_FRAME_LOCAL_NED,
        ..Default::default()
    });
    stream(&mut px4, &target, 1.5);
    assert_eq!(
        command(&mut px4, MavCmd::MAV_CMD_DO_SET_MODE, px4_mode(6.0, 0.0)),
        MavResult::MAV_RESULT_ACCEPTED
    );
    stream(&mut px4, &target, 8.0);
    let p = px4.sim().truth().position_ned_m;
    assert!((p - Vector3::new(3.0, -2.0, -6.0)).norm() < 0.2, "at {p}");
}

#[test]
fn position_targets_in_other_frames_are_refused_with_a_reason() {
    let mut px4 = sitl(Flavour::Px4);
    let body = MavMessage::SET_POSITION_TARGET_LOCAL_NED(SET_POSITION_TARGET_LOCAL_NED_DATA {
        target_system: 1,
        coordinate_frame: MavFrame::MAV_FRAME_BODY_FRD,
        ..Default::default()
    });
    let out = send(&mut px4, body);
    assert!(matches!(&out[..], [MavMessage::STATUSTEXT(_)]), "{out:?}");
    assert!(
        !px4.external.fresh(px4.time_s()),
        "a refused setpoint is no proof of life"
    );
}

#[test]
fn command_int_is_handled_like_command_long() {
    let mut px4 = sitl(Flavour::Px4);
    let out = send(
        &mut px4,
        MavMessage::COMMAND_INT(COMMAND_INT_DATA {
            param1: 1.0,
            param2: 3.0,
            command: MavCmd::MAV_CMD_DO_SET_MODE,
            target_system: 1,
            target_component: 1,
            frame: MavFrame::MAV_FRAME_LOCAL_NED,
            ..Default::default()
        }),
    );
    assert!(out.iter().any(|m| matches!(m, MavMessage::COMMAND_ACK(a) if a.command == MavCmd::MAV_CMD_DO_SET_MODE && a.result == MavResult::MAV_RESULT_ACCEPTED)));
    assert_eq!(px4.mode(), Mode::Position);
}

fn sensors(messages: &[MavMessage]) -> Option<MavSysStatusSensor> {
    messages.iter().rev().find_map(|m| match m {
        MavMessage::SYS_STATUS(s) => Some(s.onboard_control_sensors_health),
        _ => None,
    })
}

/// What MAVSDK's health and QGroundControl's readiness read: no GPS health, no pre-arm
/// pass and no home while the estimator converges; all three once it has.
// MAV_CMD_GET_HOME_POSITION is deprecated, but ground stations still send it.
#[allow(deprecated)]
#[test]
fn health_home_and_global_position_come_with_the_estimator() {
    let mut px4 = sitl(Flavour::Px4);
    let early = run(&mut px4, 1.5);
    let health = sensors(&early).unwrap();
    assert!(!health.contains(MavSysStatusSensor::MAV_SYS_STATUS_PREARM_CHECK));
    assert!(!health.contains(MavSysStatusSensor::MAV_SYS_STATUS_SENSOR_GPS));
    assert!(
        !early
            .iter()
            .any(|m| matches!(m, MavMessage::GLOBAL_POSITION_INT(_)))
    );
    assert_eq!(
        command(&mut px4, MavCmd::MAV_CMD_GET_HOME_POSITION, [0.0; 7]),
        MavResult::MAV_RESULT_TEMPORARILY_REJECTED,
        "no home yet"
    );
    let later = run(&mut px4, 2.0);
    let health = sensors(&later).unwrap();
    assert!(health.contains(
        MavSysStatusSensor::MAV_SYS_STATUS_PREARM_CHECK
            | MavSysStatusSensor::MAV_SYS_STATUS_SENSOR_GPS
    ));
    let global = later
        .iter()
        .find_map(|m| match m {
            MavMessage::GLOBAL_POSITION_INT(g) => Some(g.clone()),
            _ => None,
        })
        .expect("GLOBAL_POSITION_INT streams once the estimator has converged");
    assert!(
        (f64::from(global.lat) / 1e7 - 47.397_742).abs() < 1e-5,
        "{global:?}"
    );
    assert!(
        (f64::from(global.alt) / 1000.0 - 488.0).abs() < 0.5,
        "{global:?}"
    );
    let out = command_out(&mut px4, MavCmd::MAV_CMD_GET_HOME_POSITION, [0.0; 7]);
    assert!(
        out.iter().any(
            |m| matches!(m, MavMessage::HOME_POSITION(h) if h.altitude.abs_diff(488_000) < 500)
        ),
        "{out:?}"
    );
    assert!(out.iter().any(
        |m| matches!(m, MavMessage::COMMAND_ACK(a) if a.result == MavResult::MAV_RESULT_ACCEPTED)
    ));
    // The pre-arm bit says what an arm command would get: not in LAND.
    command(&mut px4, MavCmd::MAV_CMD_NAV_LAND, [0.0; 7]);
    let health = sensors(&run(&mut px4, 1.1)).unwrap();
    assert!(!health.contains(MavSysStatusSensor::MAV_SYS_STATUS_PREARM_CHECK));
}
