use super::*;
use crate::model::nominal::Source;
use crate::telemetry::Measured;
use nalgebra::Vector3;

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
            source: crate::replay::Source::Chirp,
            segment: 0,
            measured: crate::telemetry::Measured::ALL,
            saturated: false,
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
    let truth = small_truth();
    // A 0.5 kg vehicle: nothing assumes the reference airframe.
    let found = identify(&flown(&truth, 0.5, 3000, 0.01), &small_body()).unwrap();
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
fn a_proportional_rate_loop_is_identified_with_the_gain_its_damping_leaves() {
    // RotorPy's body-rate abstraction: a proportional loop that the rotors' inflow damps,
    // so a held setpoint settles at a third of itself in roll; yaw tracks.
    let truth = Nominal {
        rate_time_constant_s: [0.36, 0.5, 0.2],
        rate_gain: [0.36, 0.5, 1.0],
        rate_lag_gain: [0.036, 0.05, 0.1],
        ..small_truth()
    };
    let found = identify(&flown(&truth, 0.5, 3000, 0.01), &small_body()).unwrap();
    for axis in 0..3 {
        let (got, want) = (found.rate_gain[axis], truth.rate_gain[axis]);
        assert!(
            (got - want).abs() <= 0.05 * want,
            "gain {axis}: {got}, true {want}\n{found}"
        );
        let (got, want) = (
            found.rate_time_constant_s[axis],
            truth.rate_time_constant_s[axis],
        );
        assert!(
            (got - want).abs() <= 0.05 * want,
            "tau {axis}: {got}, true {want}\n{found}"
        );
    }
}

#[test]
fn no_rate_loop_is_identified_as_outrunning_its_setpoint() {
    let truth = Nominal {
        rate_gain: [1.3, 1.0, 1.0],
        rate_lag_gain: [0.26, 0.3, 0.1],
        ..small_truth()
    };
    let found = identify(&flown(&truth, 0.5, 3000, 0.01), &small_body()).unwrap();
    assert_eq!(found.rate_gain[0], prior::RATE_GAIN[1], "{found}");
}

/// A 0.5 kg quad.
fn small_body() -> RigidBody {
    RigidBody::new(
        0.5,
        nalgebra::Matrix3::from_diagonal(&Vector3::new(0.002, 0.002, 0.004)),
    )
    .unwrap()
}

/// The least-squares drag of `axis` on `flight`, without bounds or prior (what
/// identification was before physics bounded it).
fn unbounded_drag(flight: &[Transition], mass_kg: f64, axis: usize) -> [f64; 2] {
    let rows = super::rows::Rows::new(flight, mass_kg);
    let x = nalgebra::DMatrix::from_columns(&rows.translation(axis));
    let beta = x.svd(true, true).solve(&rows.force[axis], 1e-12).unwrap();
    let drag = if axis == 2 {
        &beta.as_slice()[1..]
    } else {
        beta.as_slice()
    };
    [drag[0], drag[1]]
}

#[test]
fn a_flight_whose_least_squares_drag_is_negative_is_identified_with_no_negative_drag() {
    // A flight that reads as drag growing weaker with speed across the body (as a real
    // log's lagging estimate or a gust can make it read): least squares finds negative
    // quadratic drag, energy from nowhere.
    let truth = Nominal {
        drag_linear_n_s_m: [0.3, 0.3, 0.1],
        drag_quadratic_n_s2_m2: [-0.02, -0.02, 0.05],
        ..small_truth()
    };
    let flight = flown(&truth, 0.5, 1200, 0.05);
    let negative = unbounded_drag(&flight, 0.5, 0);
    assert!(
        negative[1] < -0.01,
        "the flight's least squares: {negative:?}"
    );
    let found = identify(&flight, &small_body()).unwrap();
    for axis in 0..3 {
        assert!(
            found.drag_linear_n_s_m[axis] >= 0.0 && found.drag_quadratic_n_s2_m2[axis] >= 0.0,
            "{found}"
        );
    }
    let drag_f = found.groups.iter().find(|g| g.name == "drag F").unwrap();
    assert_eq!(drag_f.at_bound, [false, true], "{found}");
    // And the nominal model flown on the recorded rates stays finite over the paper's
    // 128 steps.
    let mut buffer = crate::replay::ReplayBuffer::new(flight.len());
    for t in &flight {
        buffer.push(*t).unwrap();
    }
    let windows = crate::eval::id_windows(&buffer, 2, 128, 16, 1).unwrap();
    let table = crate::eval::reference::on_recorded_rates(&found, &small_body(), &windows, 2);
    assert_eq!(table.divergence.diverged, 0, "{table:?}");
    assert!(table.overall().iter().all(|v| v.is_finite()), "{table:?}");
}

/// A 0.5 kg vehicle's parameters.
fn small_truth() -> Nominal {
    Nominal {
        thrust_n: 12.0,
        hover_thrust: 0.5 * STANDARD_GRAVITY_M_S2 / 12.0,
        drag_linear_n_s_m: [0.20, 0.25, 0.10],
        drag_quadratic_n_s2_m2: [0.02, 0.03, 0.05],
        rate_time_constant_s: [0.08, 0.10, 0.20],
        rate_gain: [1.0; 3],
        rate_lag_gain: [0.2, 0.3, 0.1],
        start_gain: crate::model::nominal::RECORDED_START,
        force_offset_n: [0.0; 3],
        rate_offset_rad_s: [0.0; 3],
        fit_r2: [1.0; 6],
        samples: 0,
        groups: Vec::new(),
    }
}

#[test]
fn a_fit_the_held_out_flight_contradicts_keeps_the_prior_and_says_why() {
    // A yaw loop four times faster than the prior's, except where the gyro's yaw reads
    // zero throughout: the part held out. Fitted on the rest, the fast loop predicts
    // that part worse than the prior's slow one does.
    let truth = Nominal {
        rate_time_constant_s: [0.08, 0.10, 0.05],
        ..small_truth()
    };
    let mut flight = flown(&truth, 0.5, 3000, 0.05);
    for (k, t) in flight.iter_mut().enumerate() {
        if rows::held_out(k) {
            t.state[11] = 0.0;
        }
    }
    let found = identify(&flight, &small_body()).unwrap();
    let yaw = found.groups.iter().find(|g| g.name == "rate r").unwrap();
    assert!(matches!(yaw.source, Source::Prior { .. }), "{found}");
    assert!(yaw.held_out_error.unwrap() > yaw.prior_error, "{found}");
    // A checkpoint carries the groups and reads them back.
    let json = serde_json::to_string(&found).unwrap();
    assert_eq!(serde_json::from_str::<Nominal>(&json).unwrap(), found);
    assert_eq!(
        found.rate_time_constant_s[2],
        Prior::new(0.5, 0.5).rate_time_constant_s(2)
    );
    assert!(found.to_string().contains("rate r    0.2000"), "{found}");
    // The axes the held-out flight agrees on were identified.
    let roll = found.groups.iter().find(|g| g.name == "rate p").unwrap();
    assert_eq!(roll.source, Source::Fit, "{found}");
}

#[test]
fn too_little_flight_or_none_across_a_segment_is_refused() {
    let mut few = vec![
        Transition {
            time_s: 0.0,
            state: [0.0; 12],
            action: [0.0; 4],
            dt_s: 0.05,
            source: crate::replay::Source::Chirp,
            segment: 0,
            measured: crate::telemetry::Measured::ALL,
            saturated: false,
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

#[test]
fn steps_flown_saturated_or_between_measurements_are_left_out_of_the_fit() {
    let truth = small_truth();
    let mut flight = flown(&truth, 0.5, 3000, 0.01);
    for k in 0..flight.len() - 1 {
        // A quarter of the flight with a motor at its limit: the rates after each such
        // step do not follow their setpoint.
        if (k / 25) % 4 == 1 {
            flight[k].saturated = true;
            for axis in 9..12 {
                flight[k + 1].state[axis] = flight[k].state[axis];
            }
        }
        // Velocity logged at half the grid's rate, and what lies between interpolated
        // (here: off by what an interpolation of a turning vehicle can be).
        if k % 2 == 1 {
            flight[k].measured.set(Measured::POSITION, false);
            flight[k].measured.set(Measured::VELOCITY, false);
            for axis in 3..6 {
                flight[k].state[axis] += 0.3;
            }
        }
    }
    let body = small_body();
    let marked = identify(&flight, &body).unwrap();
    let unmarked: Vec<Transition> = flight
        .iter()
        .map(|t| Transition {
            measured: crate::telemetry::Measured::ALL,
            saturated: false,
            ..*t
        })
        .collect();
    let unmarked = identify(&unmarked, &body).unwrap();
    let off = |found: &Nominal| {
        let rate = (0..3)
            .map(|a| (found.rate_time_constant_s[a] / truth.rate_time_constant_s[a] - 1.0).abs());
        let drag = (0..3).map(|a| {
            (found.drag_linear_n_s_m[a] - truth.drag_linear_n_s_m[a]).abs()
                / truth.drag_linear_n_s_m[a]
        });
        rate.chain(drag).fold(0.0, f64::max)
    };
    assert!(off(&marked) <= 0.05, "marked: {}\n{marked}", off(&marked));
    assert!(
        off(&unmarked) > 0.2,
        "unmarked: {}\n{unmarked}",
        off(&unmarked)
    );
}
