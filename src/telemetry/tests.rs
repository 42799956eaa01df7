use crate::protocol::dialect::*;

use super::*;
use crate::dynamics::wrap_pi;

/// Messages through the decode step into the resampler, as the intake feeds it.
trait Feed {
    fn feed(&mut self, message: &MavMessage) -> Vec<GridPoint>;
}

impl Feed for Resampler {
    fn feed(&mut self, message: &MavMessage) -> Vec<GridPoint> {
        observe(message).flat_map(|o| self.push(o)).collect()
    }
}

fn attitude(ms: u32, roll: f32, yaw: f32) -> MavMessage {
    MavMessage::ATTITUDE(ATTITUDE_DATA {
        time_boot_ms: ms,
        roll,
        yaw,
        rollspeed: 0.1,
        ..Default::default()
    })
}

fn position(ms: u32, x: f32, vx: f32) -> MavMessage {
    MavMessage::LOCAL_POSITION_NED(LOCAL_POSITION_NED_DATA {
        time_boot_ms: ms,
        x,
        vx,
        z: -5.0,
        ..Default::default()
    })
}

fn target(ms: u32, thrust: f32) -> MavMessage {
    MavMessage::ATTITUDE_TARGET(ATTITUDE_TARGET_DATA {
        time_boot_ms: ms,
        thrust,
        body_roll_rate: 0.2,
        ..Default::default()
    })
}

fn samples(points: &[GridPoint]) -> Vec<Sample> {
    points
        .iter()
        .filter_map(|p| {
            if let GridPoint::Sample(s) = p {
                Some(*s)
            } else {
                None
            }
        })
        .collect()
}

/// 50 Hz attitude, 30 Hz position, 50 Hz targets, moving north at 2 m/s.
fn flight(
    resampler: &mut Resampler,
    from_ms: u32,
    to_ms: u32,
    skip: impl Fn(u32) -> bool,
) -> Vec<GridPoint> {
    let mut out = Vec::new();
    for ms in from_ms..to_ms {
        if skip(ms) {
            continue;
        }
        let t = ms as f32 / 1000.0;
        if ms % 20 == 0 {
            out.extend(resampler.feed(&attitude(ms, 0.1, 0.0)));
            out.extend(resampler.feed(&target(ms, 0.5)));
        }
        if ms % 33 == 0 {
            out.extend(resampler.feed(&position(ms, 2.0 * t, 2.0)));
        }
    }
    out
}

#[test]
fn samples_land_on_the_grid_and_interpolate_position() {
    let mut resampler = Resampler::new(20.0);
    let points = flight(&mut resampler, 0, 2000, |_| false);
    let grid = samples(&points);
    assert!(grid.len() >= 37, "{} samples", grid.len());
    for pair in grid.windows(2) {
        assert!((pair[1].time_s - pair[0].time_s - 0.05).abs() < 1e-9);
    }
    for s in &grid {
        assert!(
            (s.state.position_ned_m.x - 2.0 * s.time_s).abs() < 1e-3,
            "interpolated x at {}",
            s.time_s
        );
        assert!((s.state.euler_rad.x - 0.1).abs() < 1e-6);
        assert_eq!(s.action.thrust, 0.5);
        // NED velocity north seen from a rolled body: still 2 m/s forward.
        assert!((s.state.velocity_body_m_s.x - 2.0).abs() < 1e-3);
    }
    let stats = resampler.stats(Stream::Position);
    assert!((stats.rate_hz - 1000.0 / 33.0).abs() < 0.5, "{stats:?}");
}

#[test]
fn missing_samples_become_explicit_gaps_not_interpolation() {
    let mut resampler = Resampler::new(20.0);
    // Position drops out between 1.0 s and 1.6 s.
    let points = flight(&mut resampler, 0, 3000, |ms| {
        (1000..1600).contains(&ms) && ms % 33 == 0
    });
    let gaps: Vec<_> = points
        .iter()
        .filter(|p| {
            matches!(
                p,
                GridPoint::Gap {
                    missing: Stream::Position,
                    ..
                }
            )
        })
        .collect();
    assert!(
        !gaps.is_empty(),
        "a 0.6 s hole in position must show as gaps"
    );
    assert!(resampler.stats(Stream::Position).dropouts >= 1);
    // And the grid goes on afterwards.
    assert!(samples(&points).iter().any(|s| s.time_s > 2.0));
}

#[test]
fn a_source_that_goes_quiet_does_not_stall_the_grid() {
    let mut resampler = Resampler::new(20.0);
    let points = flight(&mut resampler, 0, 1000, |_| false);
    assert!(!samples(&points).is_empty());
    // Targets stop; attitude and position go on for a second.
    let mut out = Vec::new();
    for ms in (1000..2000).step_by(20) {
        out.extend(resampler.feed(&attitude(ms, 0.1, 0.0)));
        out.extend(resampler.feed(&position(ms, 0.0, 0.0)));
    }
    assert!(
        out.iter()
            .filter(|p| matches!(
                p,
                GridPoint::Gap {
                    missing: Stream::Action,
                    ..
                }
            ))
            .count()
            >= 10
    );
}

#[test]
fn yaw_is_unwrapped_across_the_pi_boundary() {
    let mut resampler = Resampler::new(20.0);
    let mut out = Vec::new();
    for i in 0..100u32 {
        let ms = i * 20;
        let yaw = wrap_pi(3.0 + 0.02 * i as f64) as f32;
        out.extend(resampler.feed(&attitude(ms, 0.0, yaw)));
        out.extend(resampler.feed(&target(ms, 0.5)));
        out.extend(resampler.feed(&position(ms, 0.0, 0.0)));
    }
    let yaws: Vec<f64> = samples(&out).iter().map(|s| s.state.euler_rad.z).collect();
    assert!(yaws.last().unwrap() > &std::f64::consts::PI, "{yaws:?}");
    for pair in yaws.windows(2) {
        assert!((pair[1] - pair[0]).abs() < 0.1);
    }
}

#[test]
fn a_reboot_resets_the_grid() {
    let mut resampler = Resampler::new(20.0);
    flight(&mut resampler, 10_000, 11_000, |_| false);
    let points = flight(&mut resampler, 0, 1000, |_| false);
    assert!(matches!(points.first(), Some(GridPoint::ClockReset { .. })));
    assert_eq!(resampler.clock_resets(), 1);
    assert!(samples(&points).iter().all(|s| s.time_s < 1.0));
}

/// SYSTEM_TIME is the autopilot's own word on its clock: when it goes back, the autopilot
/// rebooted, before any telemetry stream says so.
#[test]
fn system_time_going_back_is_a_reboot() {
    let mut resampler = Resampler::new(20.0);
    flight(&mut resampler, 10_000, 11_000, |_| false);
    let system_time = |ms| {
        MavMessage::SYSTEM_TIME(SYSTEM_TIME_DATA {
            time_unix_usec: 0,
            time_boot_ms: ms,
        })
    };
    assert!(
        resampler
            .feed(&system_time(11_000))
            .iter()
            .all(|p| matches!(p, GridPoint::Sample(_)))
    );
    assert_eq!(resampler.clock_resets(), 0);
    let points = resampler.feed(&system_time(300));
    assert!(
        matches!(points.first(), Some(GridPoint::ClockReset { .. })),
        "{points:?}"
    );
    assert_eq!(resampler.clock_resets(), 1);
    // The streams that follow, on the new clock, are no second reboot.
    flight(&mut resampler, 300, 1300, |_| false);
    assert_eq!(resampler.clock_resets(), 1);
}

/// PX4 in rates-only Offboard: ATTITUDE_TARGET's stamp is the last *attitude* setpoint's,
/// frozen at 1 s, while its rates change and every other clock moves on.
#[test]
fn an_attitude_target_clock_that_stands_still_is_no_reboot_and_loses_no_rates() {
    let mut resampler = Resampler::new(20.0);
    let mut out = flight(&mut resampler, 0, 1000, |_| false);
    for ms in (1000..6000u32).step_by(20) {
        out.extend(resampler.feed(&attitude(ms, 0.1, 0.0)));
        let rate = (ms as f32 / 1000.0).sin();
        out.extend(
            resampler.feed(&MavMessage::ATTITUDE_TARGET(ATTITUDE_TARGET_DATA {
                time_boot_ms: 980,
                thrust: 0.5,
                body_roll_rate: rate,
                ..Default::default()
            })),
        );
        if ms % 40 == 0 {
            out.extend(resampler.feed(&position(ms, 0.0, 0.0)));
        }
    }
    assert_eq!(resampler.clock_resets(), 0);
    assert!(
        !out.iter().any(|p| !matches!(p, GridPoint::Sample(_))),
        "no gap, no reset"
    );
    let grid = samples(&out);
    assert!(
        grid.len() >= 115,
        "{} samples over 6 s at 20 Hz",
        grid.len()
    );
    let late = grid.iter().find(|s| s.time_s > 4.0).unwrap();
    let flown = (late.time_s as f32).sin();
    assert!(
        (late.action.rates_rad_s.x as f32 - flown).abs() < 0.05,
        "the rates held at {} s are the ones sent then: {} vs {flown}",
        late.time_s,
        late.action.rates_rad_s.x
    );
}

/// A setpoint sent just after a grid point flies most of the period that follows: the
/// period's action is the time-weighted mean of what was in force, not the stale one at
/// its start.
#[test]
fn a_grid_period_s_action_is_the_mean_of_what_was_flown_over_it() {
    let mut resampler = Resampler::new(20.0);
    let mut out = Vec::new();
    for ms in (0..2000u32).step_by(10) {
        if ms % 20 == 0 {
            out.extend(resampler.feed(&attitude(ms, 0.1, 0.0)));
            out.extend(resampler.feed(&position(ms, 0.0, 0.0)));
        }
        // 0.5 until 1010 ms, then 0.7.
        let thrust = if ms < 1010 { 0.5 } else { 0.7 };
        out.extend(resampler.feed(&target(ms, thrust)));
    }
    let grid = samples(&out);
    let at = |t: f64| grid.iter().find(|s| (s.time_s - t).abs() < 1e-9).unwrap();
    let close = |have: f64, want: f64| (have - want).abs() < 1e-6;
    assert!(close(at(1.0).action.thrust, 0.5) && close(at(1.0).period_action.thrust, 0.5));
    let after = at(1.05);
    assert!(close(after.action.thrust, 0.7), "{after:?}");
    assert!(
        close(after.period_action.thrust, (0.01 * 0.5 + 0.04 * 0.7) / 0.05),
        "10 ms of 0.5 and 40 ms of 0.7: {after:?}"
    );
    assert!(close(at(1.1).period_action.thrust, 0.7));
    assert!(close(after.period_action.rates_rad_s.x, 0.2));
}

#[test]
fn odometry_alone_provides_attitude_and_position() {
    let mut resampler = Resampler::new(20.0);
    let mut out = Vec::new();
    for i in 0..40u32 {
        let ms = i * 20;
        out.extend(resampler.feed(&MavMessage::ODOMETRY(ODOMETRY_DATA {
            time_usec: u64::from(ms) * 1000,
            q: [1.0, 0.0, 0.0, 0.0],
            vx: 1.5,
            x: 1.5 * ms as f32 / 1000.0,
            ..Default::default()
        })));
        out.extend(resampler.feed(&target(ms, 0.4)));
    }
    let grid = samples(&out);
    assert!(grid.len() >= 15, "{} samples in 0.8 s at 20 Hz", grid.len());
    assert!((grid[5].state.velocity_body_m_s.x - 1.5).abs() < 1e-6);
}

#[test]
fn attitude_quaternion_wins_over_attitude_when_both_stream() {
    let mut resampler = Resampler::new(20.0);
    for i in 0..100u32 {
        let ms = i * 20;
        resampler.feed(&attitude(ms, 0.1, 0.0));
        // Streamed at the same rate but half a period later, as after a SET_MESSAGE_INTERVAL.
        resampler.feed(&MavMessage::ATTITUDE_QUATERNION(ATTITUDE_QUATERNION_DATA {
            time_boot_ms: ms + 10,
            q1: 1.0,
            ..Default::default()
        }));
    }
    let stats = resampler.stats(Stream::Attitude);
    assert!(
        (stats.rate_hz - 50.0).abs() < 1.0,
        "one grid of samples, not two interleaved: {stats:?}"
    );
}

/// A log's streams at their own rates, as PX4 logs them: position 10 Hz, attitude 20 Hz
/// 20 ms off the grid, body rates 50 Hz, each its own observation; rolling
/// at 0.3 rad/s, moving north at 2 m/s.
fn log_streams(to_ms: u32) -> Vec<Sample> {
    use nalgebra::{UnitQuaternion, Vector3};
    let mut resampler = Resampler::new(20.0);
    let mut out = Vec::new();
    for ms in 0..to_ms {
        let t = f64::from(ms) / 1000.0;
        let mut observations = Vec::new();
        if ms % 100 == 0 {
            observations.push(Observation::Position {
                time_s: t,
                position_ned_m: Vector3::new(2.0 * t, 0.0, -5.0),
                velocity_ned_m_s: Vector3::new(2.0, 0.0, 0.0),
                rank: Rank::Best,
            });
        }
        if ms % 50 == 20 {
            observations.push(Observation::Orientation {
                time_s: t,
                attitude: UnitQuaternion::from_euler_angles(0.3 * t, 0.0, 0.0),
                rank: Rank::Best,
            });
        }
        if ms % 20 == 0 {
            observations.push(Observation::Rates {
                time_s: t,
                rates_rad_s: Vector3::new(1.0, 0.0, 0.0),
                rank: Rank::Best,
            });
            observations.push(Observation::Applied {
                time_s: t,
                action: Action {
                    rates_rad_s: Vector3::new(1.0, 0.0, 0.0),
                    thrust: 0.5,
                },
            });
        }
        for observation in observations {
            out.extend(samples(&resampler.push(observation)));
        }
    }
    out
}

#[test]
fn a_slower_stream_is_interpolated_and_marked_as_not_measured() {
    let grid = log_streams(3000);
    assert!(grid.len() > 50, "{} samples", grid.len());
    for s in &grid {
        let on_a_position = (s.time_s * 10.0 - (s.time_s * 10.0).round()).abs() < 1e-6;
        assert_eq!(
            s.measured.all_of(Measured::POSITION),
            on_a_position,
            "position at {}",
            s.time_s
        );
        // Attitude 20 ms from every grid point: within half a period, so measured; rates
        // at 50 Hz always are.
        assert!(
            s.measured.all_of(Measured::ATTITUDE) && s.measured.all_of(Measured::RATES),
            "{:?}",
            s.measured
        );
        assert!((s.state.position_ned_m.x - 2.0 * s.time_s).abs() < 1e-9);
    }
}

#[test]
fn attitude_and_rates_logged_apart_are_each_interpolated_at_the_grid_point() {
    for s in log_streams(3000) {
        // The roll between two attitude samples, not the older one held.
        assert!(
            (s.state.euler_rad.x - 0.3 * s.time_s).abs() < 1e-9,
            "roll {} at {}",
            s.state.euler_rad.x,
            s.time_s
        );
        assert!((s.state.rates_body_rad_s.x - 1.0).abs() < 1e-12);
    }
}

#[test]
fn motor_outputs_are_the_newest_pwm_as_a_share_of_its_range_while_they_keep_coming() {
    let servo = |us: [u16; 4], port| {
        MavMessage::SERVO_OUTPUT_RAW(SERVO_OUTPUT_RAW_DATA {
            time_usec: 0,
            servo1_raw: us[0],
            servo2_raw: us[1],
            servo3_raw: us[2],
            servo4_raw: us[3],
            port,
            ..Default::default()
        })
    };
    let mut intake = Intake::new();
    intake.message(&attitude(1000, 0.0, 0.0));
    assert_eq!(intake.motor_outputs(), None);
    // Nothing for the grid.
    assert!(
        intake
            .message(&servo([1500, 1600, 1400, 1500], 0))
            .is_empty()
    );
    let [a, b, c, d] = intake.motor_outputs().expect("outputs");
    assert!(
        (a - 0.5).abs() < 1e-12 && (b - 0.6).abs() < 1e-12,
        "{a} {b}"
    );
    assert!(
        (c - 0.4).abs() < 1e-12 && (d - 0.5).abs() < 1e-12,
        "{c} {d}"
    );
    // Another port, or outputs not driven (0, or ArduPilot's 65535), are not the motors.
    intake.message(&servo([1900, 1900, 1900, 1900], 1));
    intake.message(&servo([0, 0, 0, 0], 0));
    intake.message(&servo([65535, 1500, 1500, 1500], 0));
    assert_eq!(intake.motor_outputs().map(|m| m[0]), Some(a));
    // A stream that stopped a second ago is no longer the vehicle's.
    intake.message(&attitude(2100, 0.0, 0.0));
    assert_eq!(intake.motor_outputs(), None);
}
