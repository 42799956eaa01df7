use super::*;
use crate::model::identify::identify;
use crate::sim::recorded::square;
use crate::sim::{SimConfig, SimError};

#[test]
fn after_a_payload_the_online_estimate_brings_the_15_step_error_back_within_seconds() {
    let payload = &scripted()[0];
    assert!(payload.changes.payload.is_some(), "{}", payload.name);
    let config = SimConfig {
        seed: 11,
        changes: payload.changes,
        ..SimConfig::default()
    };
    let (sim, flight) = square(config, 110.0)
        .map_err(|e: SimError| e.to_string())
        .unwrap();
    let body = sim.vehicle().body;
    let before = identify(&flight[..700], &body).unwrap();
    let trace = trace(&flight, &[], &body, &before, 10);
    let level = trace.level(20.0, 39.0);
    let fixed_after = trace
        .fixed_m
        .iter()
        .zip(&trace.second_s)
        .filter(|(_, t)| **t >= 50.0)
        .map(|(e, _)| *e)
        .sum::<f64>()
        / 60.0;
    // The change matters: the model of before is several times worse after it.
    assert!(fixed_after > 2.0 * level, "{fixed_after} against {level}");
    let within = |factor| trace.back_within(40.0, level, factor);
    assert!(
        within(1.2).is_some_and(|s| s <= 3.0),
        "{:?} ({level} m)",
        within(1.2)
    );
    assert!(
        trace.changes.iter().any(|c| (40.0..41.0).contains(&c.at_s)),
        "{:?}",
        trace.changes
    );
}

/// A weak motor and a change of the wind are a moment and a force no vehicle
/// parameter carries: the online estimate's steady offsets fly them.
#[test]
fn after_a_weak_motor_or_a_wind_change_the_online_offsets_hold_the_error_down() {
    for scripted in scripted().into_iter().filter(|s| {
        s.changes.wind_change.is_some()
            || s.changes.motor_wear.is_some_and(|wear| wear.ramp_s < 1.0)
    }) {
        let config = SimConfig {
            seed: 5,
            changes: scripted.changes,
            ..SimConfig::default()
        };
        let (sim, flight) = square(config, 90.0)
            .map_err(|e: SimError| e.to_string())
            .unwrap();
        let body = sim.vehicle().body;
        let before = identify(&flight[..700], &body).unwrap();
        let trace = trace(&flight, &[], &body, &before, 10);
        let after = |errors: &[f64]| {
            let inside: Vec<f64> = errors
                .iter()
                .zip(&trace.second_s)
                .filter(|(_, t)| (50.0..80.0).contains(*t))
                .map(|(e, _)| *e)
                .collect();
            inside.iter().sum::<f64>() / inside.len() as f64
        };
        let (fixed, online) = (after(&trace.fixed_m), after(&trace.online_m));
        let level = trace.level(20.0, 39.0);
        assert!(
            online < 0.5 * fixed && online < 1.5 * level,
            "{}: online {online} m, fixed {fixed} m, before {level} m",
            scripted.name
        );
    }
}
