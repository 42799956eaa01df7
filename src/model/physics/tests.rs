use super::*;
use crate::dynamics::{EulerState, Integrator, RigidBody, YawUnwrapper};
use burn::module::{ModuleMapper, Param};
use burn::tensor::TensorData;
use nalgebra::Vector3;
use rand::SeedableRng;

struct Zero;

impl ModuleMapper for Zero {
    fn map_float<const D: usize>(&mut self, param: Param<Tensor<D>>) -> Param<Tensor<D>> {
        param.map(|t| t * 0.0)
    }
}

/// A 0.5 kg vehicle with inertia five times below the reference airframe's.
fn small_vehicle() -> ModelConfig {
    ModelConfig {
        mass_kg: 0.5,
        inertia_kg_m2: [[0.0043, 0.0, 0.0], [0.0, 0.0043, 0.0], [0.0, 0.0, 0.008]],
        nominal: Some(Nominal {
            thrust_n: 10.0,
            hover_thrust: 0.49,
            drag_linear_n_s_m: [0.1, 0.12, 0.05],
            drag_quadratic_n_s2_m2: [0.01, 0.01, 0.02],
            rate_time_constant_s: [0.03, 0.04, 0.2],
            rate_gain: [1.0, 0.95, 1.1],
            rate_lag_gain: [0.2, 0.3, 0.1],
            start_gain: crate::model::nominal::RECORDED_START,
            force_offset_n: [0.0; 3],
            rate_offset_rad_s: [0.0; 3],
            fit_r2: [1.0; 6],
            samples: 0,
            groups: Vec::new(),
        }),
        ..ModelConfig::new(super::super::ModelKind::Physics)
    }
}

#[test]
fn with_the_residual_at_zero_the_model_is_the_nominal_model() {
    let device = crate::model::device();
    let config = small_vehicle();
    let scaling = Scaling {
        mean: vec![0.0; STATE + ACTION],
        std: vec![1.0; STATE + ACTION],
    };
    let mut rng = ChaCha8Rng::seed_from_u64(1);
    let model = PhysicsModel::new(&config, &scaling, &mut rng, &device).map(&mut Zero);
    let start = [
        0.0, 0.0, -5.0, 1.0, -0.5, 0.2, 0.1, -0.05, 0.3, 0.2, -0.1, 0.05,
    ];
    let actions: Vec<[f64; 4]> = (0..6)
        .map(|k| [0.3 - 0.1 * k as f64, 0.2, -0.1, 0.45 + 0.02 * k as f64])
        .collect();
    let dt = 0.05;
    let history = config.history;
    let tensor3 = |values: Vec<f32>, shape: [usize; 3]| {
        Tensor::<3>::from_data(TensorData::new(values, shape), &device)
    };
    let t = actions.len();
    let window = Window {
        history: tensor3(
            vec![0.0; history * (STATE + ACTION)],
            [1, history, STATE + ACTION],
        ),
        start: Tensor::from_data(
            TensorData::new(start.map(|v| v as f32).to_vec(), [1, STATE]),
            &device,
        ),
        actions: tensor3(
            actions.iter().flatten().map(|&v| v as f32).collect(),
            [1, t, ACTION],
        ),
        dt: tensor3(vec![dt as f32; t], [1, t, 1]),
        targets: tensor3(vec![0.0; t * STATE], [1, t, STATE]),
        weights: tensor3(vec![1.0; t * STATE], [1, t, STATE]),
    };
    // Every member flies the window: with no residual, each is the nominal model.
    let members = model.members();
    assert_eq!(members, 5);
    let got = model
        .rollout(&window.repeat(members))
        .into_data()
        .try_to_vec::<f32>()
        .unwrap();

    let inertia = nalgebra::Matrix3::from_fn(|r, c| config.inertia_kg_m2[r][c]);
    let body = RigidBody::new(config.mass_kg, inertia).unwrap();
    let nominal = config.nominal.as_ref().unwrap();
    let physics = super::rows::RowPhysics::<f64>::new(nominal, config.mass_kg, &inertia);
    let v3 = |i: usize| Vector3::new(start[i], start[i + 1], start[i + 2]);
    let mut x = EulerState {
        position_ned_m: v3(0),
        velocity_body_m_s: v3(3),
        euler_rad: v3(6),
        rates_body_rad_s: v3(9),
    };
    let mut unwrap = YawUnwrapper::default();
    unwrap.unwrap(start[8]);
    for (k, a) in actions.iter().enumerate() {
        // The window's history holds actions of zero.
        let before = k.checked_sub(1).map_or([0.0; ACTION], |j| actions[j]);
        let (w, _) = physics.prior(&x.to_array(), a, &before, dt);
        let wrench = crate::dynamics::Wrench {
            force_body_n: Vector3::new(w[0], w[1], w[2]),
            moment_body_nm: Vector3::new(w[3], w[4], w[5]),
        };
        let next = body.step(&x.to_rigid_body(), &wrench, dt, Integrator::Rk4);
        x = EulerState::from_rigid_body(&next, &mut unwrap);
        for (i, want) in x.to_array().iter().enumerate() {
            for m in 0..members {
                let have = f64::from(got[(m * t + k) * STATE + i]);
                assert!(
                    (have - want).abs() <= 1e-4 * want.abs().max(1.0),
                    "member {m} step {k} component {i}: model {have} vs nominal {want}"
                );
            }
        }
    }
}

#[test]
fn a_physics_window_starts_from_the_observer_s_estimate_and_the_rnn_s_from_the_record() {
    use crate::model::start::Observer;
    use crate::model::synthetic::{synthetic_body, synthetic_buffer, synthetic_nominal};
    use crate::model::{ModelKind, WorldModel};
    let device = crate::model::device();
    let buffer = synthetic_buffer(200);
    let scaling = Scaling::from_normaliser(buffer.normaliser());
    let nominal = Nominal {
        start_gain: [0.2; 3],
        force_offset_n: [0.0; 3],
        rate_offset_rad_s: [0.0; 3],
        ..synthetic_nominal()
    };
    let config = ModelConfig {
        nominal: Some(nominal.clone()),
        ..ModelConfig::new(ModelKind::Physics)
    };
    let history = config.history;
    let mut rng = ChaCha8Rng::seed_from_u64(2);
    let sequences = buffer.sample(Window::length(history, 4), 8, &mut rng);
    let body = synthetic_body();
    let observer = Observer::new(&nominal, &body);
    let physics = WorldModel::new(&config, &scaling, &device).window_values(&sequences, history);
    let rnn = WorldModel::new(&ModelConfig::new(ModelKind::Rnn), &scaling, &device)
        .window_values(&sequences, history);
    let mut moved = 0.0f64;
    for (s, (estimated, recorded)) in sequences
        .iter()
        .zip(physics.start.chunks(STATE).zip(rnn.start.chunks(STATE)))
    {
        let want = observer.estimate(&s[..=history]);
        for c in 0..STATE {
            assert!(
                (f64::from(estimated[c]) - want[c]).abs() < 1e-5,
                "component {c}"
            );
            assert_eq!(
                f64::from(recorded[c]),
                f64::from(s[history].state[c] as f32)
            );
            moved = moved.max((want[c] - s[history].state[c]).abs());
        }
    }
    // The synthetic flight is not the nominal model's exactly, so the estimate moves.
    assert!(moved > 1e-3, "the estimate is the record ({moved})");
}
