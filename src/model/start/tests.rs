use super::*;
use crate::model::synthetic::{synthetic_body, synthetic_buffer, synthetic_nominal};
use crate::telemetry::Measured;
use rand::SeedableRng;
use rand_distr::{Distribution, Normal};

/// The first 10 s of the synthetic flight (it obeys [`synthetic_nominal`]'s forces; later
/// it tumbles to tens of m/s), as recorded and with an estimate's noise on every state:
/// 0.01 m, 0.02 m/s, 0.002 rad and 0.005 rad/s per axis, the SITL's.
fn flights() -> (Vec<Transition>, Vec<Transition>) {
    let exact: Vec<Transition> = synthetic_buffer(200).iter().copied().collect();
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(5);
    let mut noisy = exact.clone();
    for t in &mut noisy {
        for (c, x) in t.state.iter_mut().enumerate() {
            let std = [0.01, 0.02, 0.002, 0.005][c / 3];
            *x += Normal::new(0.0, std).unwrap().sample(&mut rng);
        }
    }
    (exact, noisy)
}

/// RMS error of the estimated starts of windows of `history` ending every 3 steps, in
/// velocity and attitude, against the exact flight.
fn start_error(observer: &Observer, exact: &[Transition], noisy: &[Transition]) -> [f64; 2] {
    let history = 10;
    let (mut sum, mut count) = ([0.0; 2], 0);
    for end in (history..exact.len()).step_by(3) {
        let estimate = observer.estimate(&noisy[end - history..=end]);
        for c in 3..9 {
            sum[c / 6] += (estimate[c] - exact[end].state[c]).powi(2);
        }
        count += 3;
    }
    sum.map(|s| (s / count as f64).sqrt())
}

#[test]
fn the_start_is_estimated_closer_to_the_truth_than_the_noisy_record() {
    let (exact, noisy) = flights();
    let (nominal, body) = (synthetic_nominal(), synthetic_body());
    let gain = fit_gain(&nominal, &body, &noisy);
    assert!(gain.iter().all(|&g| g < 1.0), "gains {gain:?}");
    let fitted = Nominal {
        start_gain: gain,
        force_offset_n: [0.0; 3],
        rate_offset_rad_s: [0.0; 3],
        ..nominal.clone()
    };
    let [velocity, attitude] = start_error(&Observer::new(&fitted, &body), &exact, &noisy);
    let [v0, a0] = start_error(&Observer::new(&nominal, &body), &exact, &noisy);
    // Started as recorded, the error is the noise (0.02 m/s, 0.002 rad); the observer
    // takes it to 0.013 m/s and 0.0008 rad. (This flight's velocities reach 20 m/s, where
    // the rates' noise turns in `w x v`, so the fit keeps more of the record here than
    // on the reference SITL's flights.)
    assert!(
        (0.018..0.022).contains(&v0) && (0.0018..0.0022).contains(&a0),
        "{v0} {a0}"
    );
    assert!(velocity < 0.75 * v0, "velocity {velocity} m/s against {v0}");
    assert!(attitude < 0.5 * a0, "attitude {attitude} rad against {a0}");
}

#[test]
fn an_exact_record_is_started_from_as_recorded() {
    let (exact, _) = flights();
    let gain = fit_gain(&synthetic_nominal(), &synthetic_body(), &exact);
    assert!(gain.iter().all(|&g| g >= 0.5), "gains {gain:?}");
}

#[test]
fn a_nominal_model_from_before_the_observer_starts_as_recorded() {
    // JSON has no infinity: a time constant a checkpoint could hold.
    let nominal = Nominal {
        rate_time_constant_s: [0.05; 3],
        ..synthetic_nominal()
    };
    let mut json = serde_json::to_value(nominal).unwrap();
    json.as_object_mut().unwrap().remove("start_gain");
    let old: Nominal = serde_json::from_value(json).unwrap();
    assert_eq!(old.start_gain, RECORDED_START);
}

#[test]
fn a_quantity_interpolated_between_measurements_corrects_no_estimate() {
    let (_, noisy) = flights();
    // A filtering observer: each estimate carries what the ones before it saw.
    let nominal = Nominal {
        start_gain: [0.3; 3],
        force_offset_n: [0.0; 3],
        rate_offset_rad_s: [0.0; 3],
        ..synthetic_nominal()
    };
    let body = synthetic_body();
    let observer = Observer::new(&nominal, &body);
    let mut past = noisy[..=20].to_vec();
    for t in past.iter_mut().skip(1).step_by(2) {
        t.measured.set(Measured::POSITION, false);
        t.measured.set(Measured::VELOCITY, false);
    }
    let estimate = observer.estimate(&past);
    // What lies between the measurements 50 m and 5 m/s off: the estimate does not move.
    for t in past
        .iter_mut()
        .filter(|t| !t.measured.all_of(Measured::POSITION))
    {
        t.state[0] += 50.0;
        t.state[3] += 5.0;
    }
    assert_eq!(observer.estimate(&past), estimate);
}
