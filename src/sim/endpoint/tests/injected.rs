//! Injected faults, wind, reboots, a hostile peer and the scripted pilot.

use super::*;

#[test]
fn injected_faults_refuse_modes_tip_the_vehicle_and_fail_a_motor() {
    let refusing = Faults {
        refuse_mode_changes: true,
        ..Default::default()
    };
    let mut px4 = Sitl::new(SitlConfig {
        faults: refusing,
        ..Default::default()
    })
    .unwrap();
    assert_eq!(
        command(&mut px4, MavCmd::MAV_CMD_DO_SET_MODE, px4_mode(3.0, 0.0)),
        MavResult::MAV_RESULT_DENIED
    );

    let tipping = Faults {
        tip_at_s: Some(11.0),
        ..Default::default()
    };
    let mut px4 = Sitl::new(SitlConfig {
        faults: tipping,
        ..Default::default()
    })
    .unwrap();
    arm_and_climb(&mut px4, 10.0);
    let mut worst: f64 = 0.0;
    for _ in 0..150 {
        run(&mut px4, 0.01);
        worst = worst.max(px4.sim().truth().attitude_unit().euler_angles().0.abs());
    }
    assert!(
        worst > 45f64.to_radians(),
        "worst roll {} deg",
        worst.to_degrees()
    );

    let broken = Faults {
        motor_failure: Some(faults::MotorFailure {
            at_s: 0.0,
            motor: 1,
            thrust_fraction: 0.2,
        }),
        ..Default::default()
    };
    let mut px4 = Sitl::new(SitlConfig {
        faults: broken,
        ..Default::default()
    })
    .unwrap();
    run(&mut px4, 2.5);
    assert_eq!(
        command(
            &mut px4,
            MavCmd::MAV_CMD_COMPONENT_ARM_DISARM,
            [1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]
        ),
        MavResult::MAV_RESULT_DENIED
    );
}

#[test]
fn wind_reaches_the_vehicle_through_the_sitl() {
    let config = SitlConfig {
        sim: SimConfig {
            wind: WindConfig {
                steady_ned_m_s: [0.0, 4.0, 0.0],
                ..Default::default()
            },
            ..Default::default()
        },
        ..Default::default()
    };
    let mut px4 = Sitl::new(config).unwrap();
    arm_and_climb(&mut px4, 5.0);
    let roll = px4.sim().truth().attitude_unit().euler_angles().0;
    assert!(roll < -0.02, "leans into an easterly wind: roll {roll}");
}

#[test]
fn a_faults_file_s_vehicle_changes_happen_to_the_sitl_s_vehicle() {
    let text = "[payload]\nat_s = 30\nmass_fraction = 0.3\n\
                [wind_change]\nat_s = 30\nsteady_ned_m_s = [0, 4, 0]\n";
    let faults: Faults = toml::from_str(text).unwrap();
    faults.validate().unwrap();
    let mut px4 = Sitl::new(SitlConfig {
        faults,
        ..Default::default()
    })
    .unwrap();
    let mass = px4.sim().vehicle().body.mass_kg();
    arm_and_climb(&mut px4, 5.0);
    assert!(px4.sim().time_s() < 30.0);
    assert_eq!(px4.sim().body().0.mass_kg(), mass);
    let until = 30.1 - px4.sim().time_s();
    run(&mut px4, until);
    assert!((px4.sim().body().0.mass_kg() - 1.3 * mass).abs() < 1e-9);
    assert_eq!(
        px4.sim().wind_ned_m_s(),
        nalgebra::Vector3::new(0.0, 4.0, 0.0)
    );
    let bad: Faults = toml::from_str("[battery_sag]\nthrust_loss_per_min = 2\n").unwrap();
    let refused = bad.validate().unwrap_err().to_string();
    assert!(
        refused.contains("battery_sag.thrust_loss_per_min"),
        "{refused}"
    );
}

#[test]
fn a_reboot_restarts_the_clock_silently_and_forgets_the_streams() {
    let mut px4 = sitl(Flavour::Px4);
    run(&mut px4, 3.0);
    command(
        &mut px4,
        MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL,
        [30.0, 500_000.0, 0.0, 0.0, 0.0, 0.0, 0.0],
    );
    assert_eq!(
        command(
            &mut px4,
            MavCmd::MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN,
            [1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]
        ),
        MavResult::MAV_RESULT_ACCEPTED
    );
    assert!(run(&mut px4, 0.9).is_empty(), "silent while booting");
    assert!(px4.time_s() < 1.0, "the clock restarted");
    let attitudes = run(&mut px4, 1.0)
        .iter()
        .filter(|m| matches!(m, MavMessage::ATTITUDE(_)))
        .count();
    assert!(
        attitudes > 20,
        "ATTITUDE back at its default rate, {attitudes} in 1 s"
    );
}

#[test]
fn the_reboot_fault_strikes_once_in_flight() {
    let faults = Faults {
        reboot_at_s: Some(11.0),
        ..Default::default()
    };
    let mut px4 = Sitl::new(SitlConfig {
        faults,
        ..Default::default()
    })
    .unwrap();
    arm_and_climb(&mut px4, 5.0);
    run(&mut px4, 1.0);
    assert!(
        !px4.armed() && px4.time_s() < 2.0,
        "rebooted at 11 s: t = {}",
        px4.time_s()
    );
    run(&mut px4, 12.0);
    assert!(px4.time_s() > 12.0, "and only once");
}

/// A hostile or broken peer: NaN and infinite parameters are refused, not cast (a NaN id
/// would be HEARTBEAT at a 1 us interval), and a 1e30 rad/s rate target is flown at the
/// rate controller's limit.
// MAV_CMD_GET_MESSAGE_INTERVAL is deprecated, but ground stations still send it.
#[allow(deprecated)]
#[test]
fn hostile_parameters_are_denied_and_wild_rates_are_limited() {
    for personality in [Flavour::Px4, Flavour::Ardupilot] {
        let mut sitl = sitl(personality);
        for p in [
            [f32::NAN, 1000.0, 0.0, 0.0, 0.0, 0.0, 0.0],
            [0.0, f32::NAN, 0.0, 0.0, 0.0, 0.0, 0.0],
            [0.5, 1000.0, 0.0, 0.0, 0.0, 0.0, 0.0],
            [0.0, f32::INFINITY, 0.0, 0.0, 0.0, 0.0, 0.0],
        ] {
            assert_eq!(
                command(&mut sitl, MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL, p),
                MavResult::MAV_RESULT_DENIED,
                "{p:?}"
            );
        }
        assert_eq!(
            command(
                &mut sitl,
                MavCmd::MAV_CMD_REQUEST_MESSAGE,
                [f32::NAN, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]
            ),
            MavResult::MAV_RESULT_DENIED
        );
        assert_eq!(
            command(
                &mut sitl,
                MavCmd::MAV_CMD_COMPONENT_ARM_DISARM,
                [f32::INFINITY, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]
            ),
            MavResult::MAV_RESULT_DENIED
        );
        // The fastest a stream goes is the vehicle's loop.
        command(
            &mut sitl,
            MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL,
            [0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 0.0],
        );
        let heartbeats = heartbeats(&run(&mut sitl, 0.1)).len();
        assert!(heartbeats <= 101, "{heartbeats} heartbeats in 0.1 s");
        // The count above is bounded by the 1 kHz physics loop anyway; the interval the
        // SITL reports is what shows the 1 us request was clamped.
        let out = command_out(&mut sitl, MavCmd::MAV_CMD_GET_MESSAGE_INTERVAL, [0.0; 7]);
        assert!(
            out.iter().any(|m| matches!(m, MavMessage::MESSAGE_INTERVAL(i) if i.message_id == 0 && i.interval_us == 1000)),
            "{out:?}"
        );
    }

    let mut px4 = sitl(Flavour::Px4);
    arm_and_climb(&mut px4, 5.0);
    let wild = MavMessage::SET_ATTITUDE_TARGET(SET_ATTITUDE_TARGET_DATA {
        q: [1.0, 0.0, 0.0, 0.0],
        body_yaw_rate: 1e30,
        thrust: 0.5,
        target_system: 1,
        target_component: 1,
        type_mask: AttitudeTargetTypemask::ATTITUDE_TARGET_TYPEMASK_ATTITUDE_IGNORE,
        ..Default::default()
    });
    send(&mut px4, wild.clone());
    command(&mut px4, MavCmd::MAV_CMD_DO_SET_MODE, px4_mode(6.0, 0.0));
    assert_eq!(px4.mode(), Mode::Offboard);
    stream(&mut px4, &wild, 2.0);
    let yaw_rate = px4.sim().truth().rates_body_rad_s.z;
    assert!(
        yaw_rate < 200f64.to_radians() * 1.1,
        "{yaw_rate} rad/s with MC_YAWRATE_MAX 200 deg/s"
    );
    assert!(
        yaw_rate > 2.0,
        "the limited rate is still flown: {yaw_rate} rad/s"
    );
}

#[test]
fn a_scripted_pilot_flies_a_square_in_position_and_tilts_in_stabilized_holding_height() {
    for personality in [Flavour::Px4, Flavour::Ardupilot] {
        let pilot = pilot::PilotScript {
            takeoff_at_s: Some(3.0),
            takeoff_m: Some(5.0),
            position_pattern_at_s: Some(15.0),
            manual_pattern_at_s: Some(35.0),
            ..Default::default()
        };
        let mut sitl = Sitl::new(SitlConfig {
            personality,
            faults: Faults {
                pilot,
                ..Default::default()
            },
            ..Default::default()
        })
        .unwrap();
        run(&mut sitl, 15.0);
        let start = sitl.sim().truth().position_ned_m;
        // Forward (north) at 60 % stick for 4 s: 3 m/s, about 10 m.
        run(&mut sitl, 4.0);
        let north = sitl.sim().truth().position_ned_m - start;
        assert!((7.0..13.0).contains(&north.x), "{personality:?}: {north:?}");
        assert_eq!(sitl.mode(), Mode::Position);
        run(&mut sitl, 12.0);
        let square = sitl.sim().truth().position_ned_m - start;
        assert!(
            square.xy().norm() < 3.0,
            "back round the square: {square:?}"
        );
        // Stabilized: tilts on the sticks, the height held by the pilot's throttle.
        run(&mut sitl, 8.0);
        assert!(matches!(sitl.mode(), Mode::Manual(_)), "{:?}", sitl.mode());
        let mut highest_tilt = 0.0f64;
        let mut worst_height = 0.0f64;
        for _ in 0..80 {
            run(&mut sitl, 0.1);
            let state = sitl.sim().truth();
            let (roll, pitch, _) = state.attitude_unit().euler_angles();
            highest_tilt = highest_tilt.max(roll.abs().max(pitch.abs()));
            worst_height = worst_height.max((state.position_ned_m.z - start.z).abs());
        }
        assert!(highest_tilt > 0.1, "tilted {highest_tilt} rad");
        assert!(worst_height < 1.0, "height off by {worst_height} m");
        run(&mut sitl, 12.0);
        assert_eq!(
            sitl.mode(),
            Mode::Position,
            "{personality:?}: back in Position"
        );
    }
}
