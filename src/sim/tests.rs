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
