use super::*;
use crate::replay::Source;

/// A vehicle that obeys the identified equations exactly, on a grid of `dt`.
fn flown(nominal: &Nominal, mass_kg: f64, steps: usize, dt: f64) -> Vec<Transition> {
    let mut state = [0.0; 12];
    let mut out = Vec::with_capacity(steps);
    for k in 0..steps {
        let t = k as f64 * dt;
        // Several sines per channel, so every regressor moves.
        let wave = |f: f64, phase: f64| (2.0 * std::f64::consts::PI * f * t + phase).sin();
        let action = [
            0.6 * wave(0.7, 0.0) + 0.3 * wave(2.3, 1.0),
            0.5 * wave(0.9, 2.0) + 0.3 * wave(1.7, 0.5),
            0.4 * wave(0.5, 1.0) + 0.2 * wave(2.9, 0.2),
            nominal.hover_thrust * (1.0 + 0.2 * wave(0.4, 0.3) + 0.1 * wave(1.3, 0.0)),
        ];
        let before = out.last().map_or(action, |t: &Transition| t.action);
        out.push(Transition {
            time_s: t,
            state,
            action,
            dt_s: dt,
            source: Source::Chirp,
            segment: 0,
        });
        // Semi-implicit small steps between grid points.
        let sub = 50;
        let h = dt / f64::from(sub);
        for _ in 0..sub {
            let v = Vector3::new(state[3], state[4], state[5]);
            let w = Vector3::new(state[9], state[10], state[11]);
            let (roll, pitch) = (state[6], state[7]);
            let g = STANDARD_GRAVITY_M_S2
                * Vector3::new(
                    -pitch.sin(),
                    roll.sin() * pitch.cos(),
                    roll.cos() * pitch.cos(),
                );
            let coriolis = w.cross(&v);
            for axis in 0..3 {
                let mut f = -nominal.drag_linear_n_s_m[axis] * v[axis]
                    - nominal.drag_quadratic_n_s2_m2[axis] * v[axis] * v[axis].abs();
                if axis == 2 {
                    f -= nominal.thrust_n * action[3];
                }
                state[3 + axis] += h * (f / mass_kg - coriolis[axis] + g[axis]);
                let tau = nominal.rate_time_constant_s[axis];
                let lag = nominal.rate_lag_gain[axis];
                let setpoint = (nominal.rate_gain[axis] - lag) * action[axis] + lag * before[axis];
                state[9 + axis] += h * (setpoint - state[9 + axis]) / tau;
            }
            // Roll and pitch follow the rates (small angles are enough here).
            state[6] += h * state[9];
            state[7] += h * state[10];
            state[8] += h * state[11];
        }
    }
    out
}

#[test]
fn a_vehicle_that_obeys_the_equations_is_identified_to_its_parameters() {
    let truth = Nominal {
        thrust_n: 12.0,
        hover_thrust: 0.5 * STANDARD_GRAVITY_M_S2 / 12.0,
        drag_linear_n_s_m: [0.20, 0.25, 0.10],
        drag_quadratic_n_s2_m2: [0.02, 0.03, 0.05],
        rate_time_constant_s: [0.08, 0.10, 0.20],
        rate_gain: [1.0; 3],
        rate_lag_gain: [0.2, 0.3, 0.1],
        start_gain: crate::model::start::RECORDED,
        fit_r2: [1.0; 6],
        samples: 0,
    };
    // A 0.5 kg vehicle: nothing assumes the reference airframe.
    let found = least_squares_fits(&flown(&truth, 0.5, 3000, 0.01), 0.5).unwrap();
    let close = |got: f64, want: f64, what: &str| {
        assert!(
            (got - want).abs() <= 0.05 * want.abs(),
            "{what}: identified {got}, true {want}\n{found}"
        );
    };
    close(found.thrust_n, truth.thrust_n, "thrust");
    close(found.hover_thrust, truth.hover_thrust, "hover thrust");
    for axis in 0..3 {
        close(
            found.drag_linear_n_s_m[axis],
            truth.drag_linear_n_s_m[axis],
            "linear drag",
        );
        close(
            found.rate_time_constant_s[axis],
            truth.rate_time_constant_s[axis],
            "time constant",
        );
        close(
            found.rate_lag_gain[axis],
            truth.rate_lag_gain[axis],
            "the gain a period late",
        );
    }
}

#[test]
fn too_little_flight_or_none_across_a_segment_is_refused() {
    let mut few = vec![
        Transition {
            time_s: 0.0,
            state: [0.0; 12],
            action: [0.0; 4],
            dt_s: 0.05,
            source: Source::Chirp,
            segment: 0,
        };
        400
    ];
    // Every transition its own segment: no derivative can be taken.
    for (k, t) in few.iter_mut().enumerate() {
        t.segment = k as u32;
    }
    assert!(matches!(
        identify(
            &few,
            &crate::config::VehicleSection::default()
                .rigid_body()
                .unwrap()
        ),
        Err(IdentifyError::TooFew { found: 0, .. })
    ));
}
