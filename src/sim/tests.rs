//! Behaviour of the whole simulated vehicle under its own controllers.

use super::control::{Setpoint, TrajectorySetpoint};
use super::environment::{Gust, WindConfig};
use super::*;

fn hovering(seed: u64) -> Sim {
    Sim::new(SimConfig {
        seed,
        start: Start::Hovering { altitude_m: 5.0 },
        ..Default::default()
    })
    .unwrap()
}

/// RMS of the true position error from `target` over `seconds`, sampled every 10 ms.
fn position_rms(sim: &mut Sim, target: Vector3<f64>, seconds: f64) -> f64 {
    let samples = (seconds / 0.01) as usize;
    let mut sum = 0.0;
    for _ in 0..samples {
        sim.run_for(0.01).unwrap();
        sum += (sim.truth().position_ned_m - target).norm_squared();
    }
    (sum / samples as f64).sqrt()
}

#[test]
fn holds_hover_within_five_centimetres_rms_in_still_air() {
    let mut sim = hovering(1);
    sim.run_for(2.0).unwrap();
    let rms = position_rms(&mut sim, Vector3::new(0.0, 0.0, -5.0), 20.0);
    assert!(rms < 0.05, "hover RMS {rms} m");
    assert!(rms > 0.0, "sensor noise must move the vehicle a little");
}

#[test]
fn tracks_a_five_metre_per_second_forward_command() {
    let mut sim = hovering(2);
    let forward = TrajectorySetpoint {
        position_ned_m: [None, Some(0.0), Some(-5.0)],
        velocity_ned_m_s: [Some(5.0), None, None],
        acceleration_ned_m_s2: [0.0; 3],
        yaw_rad: 0.0,
    };
    sim.set_setpoint(Setpoint::Trajectory(forward)).unwrap();
    sim.run_for(8.0).unwrap();
    let mut speed_sq = 0.0;
    let mut altitude_sq = 0.0;
    let mut pitch_sum = 0.0;
    let samples = 500;
    for _ in 0..samples {
        sim.run_for(0.01).unwrap();
        speed_sq += (sim.truth().velocity_ned_m_s().x - 5.0).powi(2);
        altitude_sq += (sim.truth().position_ned_m.z + 5.0).powi(2);
        pitch_sum += sim.truth().attitude_unit().euler_angles().1;
    }
    let speed_rms = (speed_sq / samples as f64).sqrt();
    let altitude_rms = (altitude_sq / samples as f64).sqrt();
    let mean_pitch = pitch_sum / samples as f64;
    assert!(speed_rms < 0.1, "speed error RMS {speed_rms} m/s");
    assert!(altitude_rms < 0.1, "altitude error RMS {altitude_rms} m");
    // Drag must be overcome by leaning into the flight: nose down by a few degrees.
    assert!(
        mean_pitch < -2f64.to_radians(),
        "mean pitch {} deg",
        mean_pitch.to_degrees()
    );
}

#[test]
fn rejects_a_three_metre_per_second_gust() {
    let gust = Gust {
        start_s: 3.0,
        ramp_s: 0.5,
        hold_s: 4.0,
        peak_ned_m_s: [0.0, 3.0, 0.0],
    };
    let mut sim = Sim::new(SimConfig {
        seed: 3,
        start: Start::Hovering { altitude_m: 5.0 },
        wind: WindConfig {
            gust: Some(gust),
            ..Default::default()
        },
        ..Default::default()
    })
    .unwrap();
    let home = Vector3::new(0.0, 0.0, -5.0);
    let mut worst: f64 = 0.0;
    let mut felt = false;
    while sim.time_s() < 12.0 {
        sim.run_for(0.01).unwrap();
        worst = worst.max((sim.truth().position_ned_m - home).norm());
        felt |= sim.wind_ned_m_s().y > 2.9;
    }
    assert!(felt, "the gust never reached full strength");
    assert!(
        worst > 0.05,
        "a 3 m/s gust must push the vehicle ({worst} m)"
    );
    assert!(worst < 1.0, "pushed {worst} m off station");
    let settled = position_rms(&mut sim, home, 3.0);
    assert!(
        settled < 0.1,
        "still {settled} m off station after the gust"
    );
}

#[test]
fn roll_rate_step_reaches_ninety_percent_within_the_designed_rise_time() {
    // The rise time is a property of the loop; gyro noise would move the 90 % crossing by
    // a millisecond either way, so the check flies with exact sensors.
    let mut sim = Sim::new(SimConfig {
        noise: SensorNoise::NONE,
        start: Start::Hovering { altitude_m: 5.0 },
        ..Default::default()
    })
    .unwrap();
    sim.run_for(1.0).unwrap();
    let hover = sim.vehicle().hover_thrust();
    let p = sim.config().controllers;
    let rate_period = 1.0 / f64::from(p.loop_rates.rate_hz);
    let designed = p.rate.designed_rise_time_s(
        0,
        sim.config().airframe.motor_time_constant_s,
        rate_period,
        sim.dt_s(),
    );
    let step_rad_s = 1.0;
    sim.set_setpoint(Setpoint::Rates {
        rates_rad_s: Vector3::new(step_rad_s, 0.0, 0.0),
        thrust: hover,
    })
    .unwrap();
    let start = sim.time_s();
    while sim.truth().rates_body_rad_s.x < 0.9 * step_rad_s {
        assert!(sim.time_s() - start < 1.0, "never reached 90 %");
        sim.step().unwrap();
    }
    let rise = sim.time_s() - start;
    // One rate-loop period of slack: the step lands between two loop runs.
    assert!(
        rise <= designed + rate_period,
        "rose in {rise} s, designed {designed} s"
    );
    assert!(
        rise >= 0.5 * designed,
        "rose in {rise} s, implausibly faster than the designed {designed} s"
    );
}

#[test]
fn stays_on_the_ground_at_zero_thrust() {
    let mut sim = Sim::new(SimConfig {
        seed: 5,
        ..Default::default()
    })
    .unwrap();
    sim.set_setpoint(Setpoint::Rates {
        rates_rad_s: Vector3::zeros(),
        thrust: 0.0,
    })
    .unwrap();
    for _ in 0..500 {
        sim.run_for(0.01).unwrap();
        assert!(sim.landed());
        assert_eq!(sim.truth().position_ned_m, Vector3::zeros());
        assert_eq!(sim.truth().velocity_body_m_s, Vector3::zeros());
    }
}

#[test]
fn takes_off_from_the_ground_when_asked_to_climb() {
    let mut sim = Sim::new(SimConfig {
        seed: 6,
        ..Default::default()
    })
    .unwrap();
    sim.set_setpoint(Setpoint::Trajectory(TrajectorySetpoint::hold(
        [0.0, 0.0, -2.0],
        0.0,
    )))
    .unwrap();
    sim.run_for(8.0).unwrap();
    assert!(!sim.landed());
    assert!(
        (sim.truth().position_ned_m.z + 2.0).abs() < 0.1,
        "{}",
        sim.truth().position_ned_m
    );
}

#[test]
fn same_seed_flies_the_same_flight() {
    let fly = |seed| {
        let mut sim = hovering(seed);
        sim.run_for(3.0).unwrap();
        *sim.truth()
    };
    assert_eq!(fly(9), fly(9));
    assert_ne!(fly(9), fly(10));
}

#[test]
fn nan_setpoint_is_refused_and_the_vehicle_keeps_flying() {
    let mut sim = hovering(7);
    let bad = Setpoint::Rates {
        rates_rad_s: Vector3::new(f64::NAN, 0.0, 0.0),
        thrust: 0.5,
    };
    assert!(sim.set_setpoint(bad).is_err());
    sim.run_for(2.0).unwrap();
    assert!(sim.truth().is_finite());
    assert!((sim.truth().position_ned_m.z + 5.0).abs() < 0.1);
}

#[test]
fn refuses_bad_configuration_with_a_clear_error() {
    let negative_mass = SimConfig {
        airframe: airframe::Airframe {
            mass_kg: -2.0,
            ..Default::default()
        },
        ..Default::default()
    };
    let message = Sim::new(negative_mass).unwrap_err().to_string();
    assert!(
        message.contains("mass") && message.contains("-2"),
        "{message}"
    );
    let zero_inertia = SimConfig {
        airframe: airframe::Airframe {
            inertia_kg_m2: [[0.0; 3]; 3],
            ..Default::default()
        },
        ..Default::default()
    };
    assert!(
        Sim::new(zero_inertia)
            .unwrap_err()
            .to_string()
            .contains("inertia")
    );
    let mut odd_rates = SimConfig::default();
    odd_rates.controllers.loop_rates.rate_hz = 300;
    assert!(matches!(
        Sim::new(odd_rates),
        Err(SimError::LoopRate { name: "rate", .. })
    ));
}

#[test]
fn demo_flight_lands_where_it_went() {
    let mut sim = Sim::new(SimConfig::default()).unwrap();
    let report = mission::fly_demo(&mut sim, &mission::DemoPlan::default()).unwrap();
    let names: Vec<_> = report.phases.iter().map(|p| p.name).collect();
    assert_eq!(names, ["takeoff", "hover", "forward", "hover", "land"]);
    assert!(report.landed);
    assert!(
        (report.landing_position_ned_m[0] - 60.0).abs() < 0.5,
        "{:?}",
        report.landing_position_ned_m
    );
    let forward = &report.phases[2];
    assert!(
        (forward.peak_speed_m_s - 5.0).abs() < 0.5,
        "peak {}",
        forward.peak_speed_m_s
    );
    for phase in &report.phases {
        assert!(phase.position_rms_m < 0.5, "{phase:?}");
    }
}

/// A hover at 5 m under `changes`, seeded.
fn hovering_with(changes: Changes) -> Sim {
    Sim::new(SimConfig {
        seed: 5,
        start: Start::Hovering { altitude_m: 5.0 },
        changes,
        ..Default::default()
    })
    .unwrap()
}

/// The mean over `seconds` of each motor's command, and the lowest the vehicle went
/// (the largest D) meanwhile.
fn commands_over(sim: &mut Sim, seconds: f64) -> ([f64; 4], f64) {
    let steps = (seconds / sim.dt_s()).round() as usize;
    let mut sum = [0.0; 4];
    let mut lowest = f64::NEG_INFINITY;
    for _ in 0..steps {
        sim.step().unwrap();
        for (s, c) in sum.iter_mut().zip(sim.motor_commands()) {
            *s += c;
        }
        lowest = lowest.max(sim.truth().position_ned_m.z);
    }
    (sum.map(|s| s / steps as f64), lowest)
}

fn mean(commands: [f64; 4]) -> f64 {
    commands.iter().sum::<f64>() / 4.0
}

#[test]
fn a_payload_picked_up_in_hover_sinks_the_vehicle_until_the_autopilot_carries_it() {
    use changes::Payload;
    let mut sim = hovering_with(Changes {
        payload: Some(Payload {
            at_s: 10.0,
            mass_fraction: 0.3,
            offset_m: [0.02, 0.0, 0.05],
        }),
        ..Changes::default()
    });
    let mass = sim.vehicle().body.mass_kg();
    let (_, _) = commands_over(&mut sim, 9.0);
    assert_eq!(sim.body().0.mass_kg(), mass, "nothing on board before 10 s");
    let (before, _) = commands_over(&mut sim, 1.0);
    // The autopilot is not told: the vehicle sinks until its velocity integrator has
    // found the thrust the new weight needs.
    let (_, lowest) = commands_over(&mut sim, 10.0);
    assert!(lowest > -5.0 + 0.05, "sank only to D = {lowest:.3} m");
    let (_, _) = commands_over(&mut sim, 19.0);
    let (after, _) = commands_over(&mut sim, 1.0);
    assert!((sim.body().0.mass_kg() / mass - 1.3).abs() < 1e-12);
    let ratio = mean(after) / mean(before);
    assert!((ratio - 1.3).abs() < 0.03, "hover command rose {ratio:.3}x");
    // The payload hangs ahead of the centre: the front motors carry more of it.
    assert!(after[0] + after[2] > after[1] + after[3], "{after:?}");
    let altitude = sim.truth().position_ned_m.z;
    assert!((altitude + 5.0).abs() < 0.1, "back at D = {altitude:.3} m");
}

#[test]
fn a_lost_efficiency_a_sagging_battery_and_a_worn_motor_ask_for_more_command() {
    use changes::{BatterySag, EfficiencyLoss, MotorWear};
    let hover_ratio = |changes: Changes, settle_s: f64| {
        let mut sim = hovering_with(changes);
        let (_, _) = commands_over(&mut sim, 4.0);
        let (before, _) = commands_over(&mut sim, 1.0);
        let (_, _) = commands_over(&mut sim, settle_s);
        let (after, _) = commands_over(&mut sim, 1.0);
        (before, after, sim.motor_efficiency())
    };
    let loss = Changes {
        efficiency_loss: Some(EfficiencyLoss {
            at_s: 5.0,
            thrust_fraction: 0.8,
        }),
        ..Changes::default()
    };
    let (before, after, efficiency) = hover_ratio(loss, 20.0);
    assert_eq!(efficiency, [0.8; 4]);
    let ratio = mean(after) / mean(before);
    assert!((ratio - 1.25).abs() < 0.03, "{ratio:.3}");
    // 6 % a minute for two minutes.
    let sag = Changes {
        battery_sag: Some(BatterySag {
            start_s: 5.0,
            thrust_loss_per_min: 0.06,
            min_thrust_fraction: 0.7,
        }),
        ..Changes::default()
    };
    let (before, after, efficiency) = hover_ratio(sag, 119.5);
    let expected = 1.0 - 0.06 * 120.5 / 60.0;
    assert!((efficiency[0] - expected).abs() < 1e-9, "{efficiency:?}");
    let ratio = mean(after) / mean(before);
    assert!((ratio - 1.0 / expected).abs() < 0.03, "{ratio:.3}");
    // Motor 1 down to 70 % over 20 s: the autopilot holds the attitude by commanding it
    // what gives the others' thrust.
    let wear = Changes {
        motor_wear: Some(MotorWear {
            start_s: 5.0,
            ramp_s: 20.0,
            motor: 1,
            thrust_fraction: 0.7,
        }),
        ..Changes::default()
    };
    let (_, after, efficiency) = hover_ratio(wear, 30.0);
    assert_eq!(efficiency, [0.7, 1.0, 1.0, 1.0]);
    let others = (after[1] + after[2] + after[3]) / 3.0;
    let ratio = after[0] / others;
    assert!(
        (ratio - 1.0 / 0.7).abs() < 0.05,
        "motor 1 at {ratio:.3}x the others"
    );
}

#[test]
fn a_wind_change_blows_from_its_time_on_and_the_vehicle_holds_its_place() {
    let mut sim = hovering_with(Changes {
        wind_change: Some(changes::WindChange {
            at_s: 5.0,
            steady_ned_m_s: [5.0, 0.0, 0.0],
            ramp_s: 0.0,
        }),
        ..Changes::default()
    });
    sim.run_for(4.9).unwrap();
    assert_eq!(sim.wind_ned_m_s(), Vector3::zeros());
    sim.run_for(0.2).unwrap();
    assert_eq!(sim.wind_ned_m_s(), Vector3::new(5.0, 0.0, 0.0));
    // Air moving north pushes it north: nose up, it leans back against the push, and is
    // back over its place within 20 s.
    sim.run_for(20.0).unwrap();
    let (_, pitch, _) = sim.truth().attitude_unit().euler_angles();
    assert!(pitch > 0.01, "leans against the push: pitch {pitch:.3} rad");
    let drift = sim.truth().position_ned_m.xy().norm();
    assert!(drift < 0.2, "{drift:.3} m off its place");
}
