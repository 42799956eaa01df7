use super::*;
use crate::model::synthetic::synthetic_nominal;
use crate::sim::changes::{Changes, Payload};
use crate::sim::environment::{Gust, WindConfig};
use crate::sim::recorded::{Flown, PERIOD_S, square, square_flown};
use crate::sim::{Sim, SimConfig};

/// The identifier that starts from a nominal model 20 % off in thrust, fed `flight` (and
/// the motor outputs in `motors`, one per transition, where given): the changes it
/// reports, and its estimate of the thrust per command at each second.
fn identified(sim: &Sim, flight: &[Transition], motors: &[[f64; 4]]) -> (Vec<Change>, Vec<f64>) {
    let mass = sim.vehicle().body.mass_kg();
    let mut nominal = synthetic_nominal();
    nominal.thrust_n = 0.8 * 4.0 * sim.vehicle().max_rotor_thrust_n;
    nominal.hover_thrust = mass * STANDARD_GRAVITY_M_S2 / nominal.thrust_n;
    let mut online = OnlineIdentifier::new(&nominal, mass, PERIOD_S);
    let mut changes = Vec::new();
    let mut thrust = Vec::new();
    for (k, t) in flight.iter().enumerate() {
        if let Some(outputs) = motors.get(k) {
            online.motors(*outputs);
        }
        changes.extend(online.step(t));
        if k % 20 == 19 {
            thrust.push(online.estimate().thrust_n);
        }
    }
    assert!(online.rows() as usize > flight.len() - 3);
    (changes, thrust)
}

#[test]
fn the_thrust_per_command_converges_to_the_sitl_s_and_a_payload_is_seen_within_a_second() {
    let (sim, flown) = square(
        SimConfig {
            seed: 11,
            changes: Changes {
                payload: Some(Payload {
                    at_s: 40.0,
                    mass_fraction: 0.3,
                    offset_m: [0.0; 3],
                }),
                ..Changes::default()
            },
            ..SimConfig::default()
        },
        70.0,
    )
    .unwrap();
    let (changes, thrust) = identified(&sim, &flown, &[]);
    // At the configured mass: the rotors' whole thrust, then that over 1.3 (the same
    // command lifts the heavier vehicle 1/1.3 as fast).
    let truth = 4.0 * sim.vehicle().max_rotor_thrust_n;
    let near = |estimate: f64, truth: f64| (estimate / truth - 1.0).abs() < 0.1;
    assert!(near(thrust[30], truth), "{} against {truth}", thrust[30]);
    assert!(
        near(thrust[65], truth / 1.3),
        "{} against {}",
        thrust[65],
        truth / 1.3
    );
    let [change] = changes[..] else {
        panic!("one change, at the payload: {changes:?}");
    };
    assert_eq!(change.parameter, Watched::Thrust);
    assert!((40.0..41.0).contains(&change.at_s), "{change:?}");
    assert!(change.relative < -0.1, "{change}");
    assert!(
        change
            .to_string()
            .starts_with("vehicle changed: thrust per command -")
    );
}

#[test]
fn ten_minutes_of_nominal_flight_in_turbulence_and_gusts_raise_no_alarm() {
    let gust = |start_s: f64, peak: [f64; 3]| Gust {
        start_s,
        ramp_s: 1.0,
        hold_s: 1.0,
        peak_ned_m_s: peak,
    };
    let (sim, flown) = square_flown(
        SimConfig {
            seed: 12,
            wind: WindConfig {
                steady_ned_m_s: [2.0, 1.0, 0.0],
                turbulence_std_m_s: 1.0,
                turbulence_time_constant_s: 2.0,
                gust: Some(gust(200.0, [3.0, 0.0, 0.0])),
            },
            ..SimConfig::default()
        },
        600.0,
    )
    .unwrap();
    let (changes, thrust) = identified(&sim, &flown.transitions, &flown.motors);
    assert_eq!(changes, [], "false alarms");
    let truth = 4.0 * sim.vehicle().max_rotor_thrust_n;
    assert!((thrust[599] / truth - 1.0).abs() < 0.1, "{}", thrust[599]);
}

/// `seconds` of the square with motor 1 losing 30 % of its thrust over `ramp_s` from
/// 40 s.
fn weakening(ramp_s: f64, seconds: f64) -> (Sim, Flown) {
    use crate::sim::changes::MotorWear;
    square_flown(
        SimConfig {
            seed: 13,
            changes: Changes {
                motor_wear: Some(MotorWear {
                    start_s: 40.0,
                    ramp_s,
                    motor: 1,
                    thrust_fraction: 0.7,
                }),
                ..Changes::default()
            },
            ..SimConfig::default()
        },
        seconds,
    )
    .unwrap()
}

#[test]
fn one_motor_losing_thrust_is_seen_in_the_rate_offsets_within_a_second_of_a_step() {
    let (sim, flown) = weakening(0.05, 50.0);
    let (changes, _) = identified(&sim, &flown.transitions, &[]);
    let Some(first) = changes.first() else {
        panic!("no change told of a step loss");
    };
    assert!((40.0..41.0).contains(&first.at_s), "{changes:?}");
    assert!(first.to_string().contains("rate offset"), "{first}");
    assert!(first.to_string().ends_with("rad/s"), "{first}");
}

/// A slow loss hides in the rate loops' integrators until they reach their limit; the
/// motor the loops drive harder tells it long before.
#[test]
fn a_motor_wearing_out_is_seen_in_its_share_of_the_output_within_10_s_of_the_wear_s_start() {
    let (sim, flown) = weakening(60.0, 70.0);
    let (changes, _) = identified(&sim, &flown.transitions, &flown.motors);
    let Some(first) = changes.first() else {
        panic!("no change told of a 60 s loss");
    };
    assert!((40.0..50.0).contains(&first.at_s), "{changes:?}");
    assert_eq!(first.parameter, Watched::MotorShare(0), "{first}");
    assert!(first.relative > 0.0, "{first}");
    assert!(
        first
            .to_string()
            .starts_with("vehicle changed: motor 1 output +"),
        "{first}"
    );
    // Without the outputs, only the rates can tell, and they do not in time.
    let (blind, _) = identified(&sim, &flown.transitions, &[]);
    assert!(blind.first().is_none_or(|c| c.at_s >= 50.0), "{blind:?}");
}
