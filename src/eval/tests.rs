use super::*;
use crate::model::synthetic::{synthetic_buffer, synthetic_nominal};
use crate::model::{ModelConfig, ModelKind, Scaling};
use crate::telemetry::Measured;

/// A one-member physics model of the synthetic flight on `nominal`.
fn physics_model(nominal: crate::model::nominal::Nominal, buffer: &ReplayBuffer) -> WorldModel {
    let config = ModelConfig {
        hidden: 8,
        history: 4,
        action_memory: 2,
        members: 1,
        nominal: Some(nominal),
        ..ModelConfig::new(ModelKind::Physics)
    };
    let scaling = Scaling::from_normaliser(buffer.normaliser());
    WorldModel::new(&config, &scaling, &crate::model::device())
}

#[test]
fn a_rollout_that_runs_away_is_counted_and_left_out_of_the_table() {
    let buffer = synthetic_buffer(2000);
    // Negative quadratic drag: a speed that feeds itself, unbounded in a second.
    let running_away = crate::model::nominal::Nominal {
        drag_quadratic_n_s2_m2: [-5.0; 3],
        ..synthetic_nominal()
    };
    let windows = id_windows(&buffer, 4, ID_STEPS, 16, 2).unwrap();
    let evaluation = evaluate(&physics_model(running_away, &buffer), &windows, 4);
    let divergence = evaluation.table.divergence;
    assert!(divergence.diverged > 0, "{divergence:?}");
    assert_eq!(divergence.rollouts, 16);
    assert!(divergence.first_step.is_some_and(|k| k <= ID_STEPS));
    assert!(
        evaluation.table.overall().iter().all(|v| v.is_finite()),
        "{:?}",
        evaluation.table
    );
    assert!(evaluation.table.render().contains("diverged"));
    // The vehicle's own forces over a short horizon: nothing left out.
    let windows = id_windows(&buffer, 4, 15, 16, 2).unwrap();
    let evaluation = evaluate(&physics_model(synthetic_nominal(), &buffer), &windows, 4);
    assert_eq!(evaluation.table.divergence.diverged, 0);
    assert!(!evaluation.table.render().contains("diverged"));
}

#[test]
fn a_state_past_what_a_multirotor_flies_is_not_physical() {
    let recorded = [0.0; STATE];
    assert!(physical(&[0.1; STATE], &recorded));
    let mut fast = [0.0; STATE];
    fast[3] = 60.0;
    assert!(!physical(&fast, &recorded));
    let mut spinning = [0.0; STATE];
    spinning[11] = -40.0;
    assert!(!physical(&spinning, &recorded));
    let mut lost = [0.0; STATE];
    lost[1] = f64::NAN;
    assert!(!physical(&lost, &recorded));
}

#[test]
fn the_overall_is_the_rms_of_the_group_as_in_the_paper() {
    // The paper's Table 1, attitude: 0.098, 0.103, 0.253 -> 0.168.
    let mut c = [0.0; STATE];
    c[6..9].copy_from_slice(&[0.098, 0.103, 0.253]);
    let table = RmseTable::from_components(&c);
    assert!((table.attitude.overall - 0.168).abs() < 5e-4);
    let json = serde_json::to_value(table).unwrap();
    for (group, keys) in [
        ("position", ["n", "e", "d", "overall"]),
        ("velocity", ["f", "r", "d", "overall"]),
        ("attitude", ["x", "y", "z", "overall"]),
        ("rates", ["x", "y", "z", "overall"]),
    ] {
        for key in keys {
            assert!(json[group][key].is_number(), "{group}.{key}");
        }
    }
}

#[test]
fn only_what_was_measured_is_scored() {
    let buffer = synthetic_buffer(2000);
    let model = physics_model(synthetic_nominal(), &buffer);
    let history = 4;
    let windows = crate::model::train::tests::partly_measured(
        id_windows(&buffer, history, 15, 16, 2).unwrap(),
    );
    let score = |windows: &[Sequence]| evaluate(&model, windows, history).table;
    let honest = score(&windows);
    // Every interpolated target 50 m off: the scores do not move; a measured one: they do.
    let mut off = windows.clone();
    for t in off.iter_mut().flat_map(|w| w[history + 1..].iter_mut()) {
        if !t.measured.all_of(Measured::POSITION) {
            t.state[0] += 50.0;
        }
    }
    assert_eq!(score(&off), honest);
    let wrong = off[0]
        .iter()
        .skip(history + 1)
        .position(|t| !t.measured.all_of(Measured::POSITION));
    off[0][history + 1 + wrong.unwrap()]
        .measured
        .set(Measured::POSITION, true);
    assert!(score(&off).position.overall > honest.position.overall + 1.0);
}

#[test]
fn a_component_no_flight_measured_is_not_scored_rather_than_perfect() {
    let buffer = synthetic_buffer(2000);
    let model = physics_model(synthetic_nominal(), &buffer);
    let mut windows = id_windows(&buffer, 4, 15, 8, 2).unwrap();
    // An EKF without GPS: the horizontal position of every target held, no measurement.
    for t in windows.iter_mut().flatten() {
        t.measured.set(Measured::HORIZONTAL, false);
    }
    let table = evaluate(&model, &windows, 4).table;
    assert!(table.position.n.is_nan() && table.position.e.is_nan());
    assert!(table.position.d.is_finite());
    assert!((table.position.overall - table.position.d).abs() < 1e-12);
    let text = table.render();
    assert!(text.contains("not measured"), "{text}");
    let json = serde_json::to_value(table).unwrap();
    assert!(json["position"]["n"].is_null(), "{json}");
    assert!(json["position"]["d"].is_f64());
}
