//! ArduCopter's personality: thrust as climb rate, GUID_TIMEOUT, its mode numbers, LAND.

use super::*;

#[test]
fn ardupilot_reads_thrust_as_climb_rate_unless_guid_options_says_otherwise() {
    let mut copter = sitl(Flavour::Ardupilot);
    assert_eq!(
        heartbeats(&run(&mut copter, 1.0))[0].autopilot,
        MavAutopilot::MAV_AUTOPILOT_ARDUPILOTMEGA
    );
    arm_and_climb(&mut copter, 5.0);
    assert_eq!(copter.mode(), Mode::Guided);
    // thrust 0.5 is "hold height" as a climb rate: the vehicle must neither fall nor climb.
    stream(&mut copter, &rates(0.0, 0.5, 128), 2.0);
    let altitude = -copter.sim().truth().position_ned_m.z;
    assert!(
        (altitude - 5.0).abs() < 0.3,
        "altitude {altitude} with thrust read as climb rate"
    );
    // thrust 0.7 climbs at 0.4 * WPNAV_SPEED_UP = 1 m/s.
    stream(&mut copter, &rates(0.0, 0.7, 128), 2.0);
    let climb = -copter.sim().truth().velocity_ned_m_s().z;
    assert!((climb - 1.0).abs() < 0.2, "climb {climb} m/s");
    send(
        &mut copter,
        MavMessage::PARAM_SET(PARAM_SET_DATA {
            param_value: 8.0,
            target_system: 1,
            target_component: 1,
            param_id: "GUID_OPTIONS".into(),
            param_type: MavParamType::MAV_PARAM_TYPE_INT32,
        }),
    );
    let (_, thrust) = {
        stream(&mut copter, &rates(0.0, 0.3, 128), 0.2);
        copter.sim().autopilot().rate_target()
    };
    assert!(
        (thrust - 0.3).abs() < 1e-6,
        "with GUID_OPTIONS=8 thrust is thrust, got {thrust}"
    );
}

#[test]
fn ardupilot_stops_on_a_partial_rate_mask_and_levels_after_guid_timeout() {
    let mut copter = sitl(Flavour::Ardupilot);
    arm_and_climb(&mut copter, 5.0);
    stream(&mut copter, &rates(0.2, 0.5, 128), 0.5);
    let out = send(&mut copter, rates(0.2, 0.5, 128 | 4));
    assert!(out.iter().any(|m| matches!(m, MavMessage::STATUSTEXT(_))));
    run(&mut copter, 3.0);
    let roll = copter.sim().truth().attitude_unit().euler_angles().0;
    assert!(roll.abs() < 0.05, "stopped and level, roll {roll}");
    // A rate stream that stops: after GUID_TIMEOUT the vehicle is levelled.
    stream(&mut copter, &rates(0.3, 0.5, 128), 0.6);
    let timeout = copter.params.get("GUID_TIMEOUT");
    run(&mut copter, timeout + 2.0);
    let roll = copter.sim().truth().attitude_unit().euler_angles().0;
    assert!(
        roll.abs() < 0.05,
        "levelled after GUID_TIMEOUT, roll {roll}"
    );
}

#[test]
fn ardupilot_mode_numbers_switch_modes_through_set_mode() {
    let mut copter = sitl(Flavour::Ardupilot);
    #[allow(deprecated)]
    let set_mode = |custom_mode| {
        MavMessage::SET_MODE(SET_MODE_DATA {
            custom_mode,
            target_system: 1,
            base_mode: MavModeFlag::MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
        })
    };
    for (number, mode) in [
        (5, Mode::Hold),
        (17, Mode::Brake),
        (20, Mode::GuidedNoGps),
        (9, Mode::Land),
        (4, Mode::Guided),
    ] {
        let out = send(&mut copter, set_mode(number));
        assert!(out.iter().any(|m| matches!(m, MavMessage::COMMAND_ACK(a) if a.result == MavResult::MAV_RESULT_ACCEPTED)), "{number}: {out:?}");
        assert_eq!(copter.mode(), mode);
        assert_eq!(heartbeats(&out)[0].custom_mode, number);
    }
}

#[test]
fn arducopter_boots_in_stabilize_and_land_disarms_on_touchdown() {
    let mut copter = sitl(Flavour::Ardupilot);
    assert_eq!(copter.mode(), Mode::STABILIZE);
    arm_and_climb(&mut copter, 3.0);
    command(&mut copter, MavCmd::MAV_CMD_NAV_LAND, [0.0; 7]);
    let mut landed_at = None;
    for _ in 0..300 {
        run(&mut copter, 0.05);
        if landed_at.is_none() && copter.sim().landed() {
            landed_at = Some(copter.time_s());
        }
        if !copter.armed() {
            break;
        }
    }
    let landed_at = landed_at.expect("landed");
    assert!(!copter.armed(), "LAND disarms");
    assert!(
        copter.time_s() - landed_at < 0.2,
        "disarmed {} s after touchdown, not DISARM_DELAY",
        copter.time_s() - landed_at
    );
}
