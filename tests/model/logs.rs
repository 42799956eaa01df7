//! The nominal model identified from the SITL's chirps, and models trained on logs this project did not fly: PX4's, and the SITL recorded as a real log.

use super::*;

/// The nominal model's least squares, on a hundred seconds of chirps from the built-in
/// SITL: the thrust, the rotor drag and the rate loop's tracking of the airframe it flies,
/// for the reference airframe and for one of a quarter its mass and a fifth its inertia
/// (nothing assumes the reference).
#[tokio::test]
async fn the_nominal_model_identified_from_sitl_chirps_recovers_the_airframe() {
    use falcon_companion::sim::airframe::Airframe;
    let reference = Airframe::default();
    let small = Airframe {
        mass_kg: 0.5,
        inertia_kg_m2: reference.inertia_kg_m2.map(|row| row.map(|v| v / 5.0)),
        // The same thrust-to-weight ratio of 2.
        thrust_coefficient: reference.thrust_coefficient / 4.0,
        torque_coefficient: reference.torque_coefficient / 4.0,
        ..reference
    };
    for (name, airframe) in [("reference", reference), ("small", small)] {
        identifies(name, airframe).await;
    }
}

async fn identifies(name: &str, airframe: falcon_companion::sim::airframe::Airframe) {
    let dir = temp_dir(&format!("identify-{name}"));
    let options = falcon_companion::flight::FlightOptions {
        duration_s: 100.0,
        ..Default::default()
    };
    let mut sitl = falcon_companion::sim::endpoint::SitlConfig::default();
    sitl.sim.airframe = airframe;
    common::fly_in_process(&dir, sitl, &options, false).await;
    let recorded = falcon_companion::replay::read_recorded(&dir).unwrap();
    let inertia = nalgebra::Matrix3::from_fn(|r, c| airframe.inertia_kg_m2[r][c]);
    let body = falcon_companion::dynamics::RigidBody::new(airframe.mass_kg, inertia).unwrap();
    let found = falcon_companion::model::identify::identify(&recorded, &body).unwrap();
    let within = |got: f64, want: f64, what: &str| {
        assert!(
            (got - want).abs() <= 0.10 * want.abs(),
            "{name}: {what}: identified {got:.4}, the airframe's {want:.4}\n{found}"
        );
    };
    // Thrust is linear in the command: all rotors at full speed is one unit.
    let full_thrust = 4.0 * airframe.thrust_coefficient * airframe.max_rotor_speed_rad_s.powi(2);
    within(found.thrust_n, full_thrust, "thrust per unit command");
    // Rotor drag k_d (sum of rotor speeds) v, the rotors near their hover speed.
    let hover_speed = airframe.max_rotor_speed_rad_s * (found.hover_thrust).sqrt();
    let rotor_drag = airframe.rotor_drag_coefficient * 4.0 * hover_speed;
    within(
        found.drag_linear_n_s_m[0],
        rotor_drag,
        "forward linear drag",
    );
    within(found.drag_linear_n_s_m[1], rotor_drag, "right linear drag");
    // The rate loop tracks its setpoint (an integrator: a held setpoint is met), lagging
    // by the motors' 20 ms and its own dynamics: the identified response to a step rises
    // as the loop was designed to, within half a grid period.
    let gains = falcon_companion::sim::control::RateGains::default();
    for axis in 0..3 {
        assert!(
            found.rate_gain[axis] >= 0.95,
            "{name}: axis {axis}\n{found}"
        );
    }
    for axis in 0..2 {
        let designed =
            gains.designed_rise_time_s(axis, airframe.motor_time_constant_s, 0.002, 0.001);
        let identified = rise_time_s(&found, axis, 0.05);
        assert!(
            (identified - designed).abs() <= 0.025,
            "{name}: axis {axis} rises to 90 % in {identified:.3} s, designed {designed:.3} s\n\
             {found}"
        );
    }
}

/// When the identified rate loop on `axis`, stepped on a grid of `period_s`, first reaches
/// 90 % of a unit step in its setpoint (interpolated between grid points).
fn rise_time_s(
    nominal: &falcon_companion::model::nominal::Nominal,
    axis: usize,
    period_s: f64,
) -> f64 {
    let alpha = (-period_s / nominal.rate_time_constant_s[axis]).exp();
    let (gain, lag) = (nominal.rate_gain[axis], nominal.rate_lag_gain[axis]);
    let (mut rate, mut before) = (0.0, 0.0);
    for k in 0..100 {
        let next = alpha * rate + (1.0 - alpha) * ((gain - lag) + lag * before);
        if next >= 0.9 {
            return period_s * (f64::from(k) + (0.9 - rate) / (next - rate));
        }
        (rate, before) = (next, 1.0);
    }
    f64::INFINITY
}

/// Trains a physics model from `log` alone into `dir` (no replay of its own there), then
/// judges it on that log: its nominal model is physical in every group (or says the prior
/// flies, and why) and every table is numbers.
fn trained_from_a_log_stays_physical_and_finite(dir: &Path, log: &str) {
    let meta = train_from(dir, &[], log, "10", "2");
    let nominal = &meta["model"]["nominal"];
    let hover = nominal["hover_thrust"].as_f64().unwrap();
    assert!((0.1..=0.9).contains(&hover), "{nominal}");
    for key in ["drag_linear_n_s_m", "drag_quadratic_n_s2_m2"] {
        for d in nominal[key].as_array().unwrap() {
            assert!(d.as_f64().unwrap() >= 0.0, "{key}: {nominal}");
        }
    }
    for tau in nominal["rate_time_constant_s"].as_array().unwrap() {
        assert!((0.01..=1.0).contains(&tau.as_f64().unwrap()), "{nominal}");
    }
    let groups = nominal["groups"].as_array().unwrap();
    assert_eq!(groups.len(), 8, "{nominal}");
    for group in groups {
        match group["source"].as_str() {
            Some("fit") => {}
            Some("prior") => assert!(group["why"].is_string(), "{group}"),
            other => panic!("source {other:?} in {group}"),
        }
    }
    let args = [
        "eval",
        "--model",
        "physics",
        "--json",
        "--rollouts",
        "8",
        "--test",
        log,
        "--ood",
        log,
    ];
    let report = json(&falcon(dir, &args));
    for table in [
        &report["id"],
        &report["id_short"],
        &report["held_out"]["id"],
        &report["ood"],
    ] {
        assert_table(table);
        assert!(
            table["divergence"]["rollouts"].as_u64().unwrap() >= 1,
            "{table}"
        );
    }
    assert_table(&report["id_on_recorded_rates"]);
    assert_table(&report["id_nominal"]);
}

#[test]
fn a_model_trained_from_a_px4_log_is_judged_on_it_with_physical_groups_and_finite_tables() {
    let log =
        Path::new(env!("CARGO_MANIFEST_DIR")).join("../shared/data/px4-logs/sample_px4_events.ulg");
    trained_from_a_log_stays_physical_and_finite(&temp_dir("px4-log"), log.to_str().unwrap());
}

/// The SITL recorded as a real log is (`sim --sensors real-log`: position at 10 Hz and
/// attitude at 20 Hz from an estimator that lags and wanders, vibration on the rates),
/// flown by a scripted pilot: takeoff, a square in Position, tilts in Stabilized.
#[test]
fn a_sitl_recording_like_a_real_log_trains_a_model_that_stays_physical_and_finite() {
    let dir = temp_dir("real-log");
    let pilot = dir.join("pilot.toml");
    std::fs::write(
        &pilot,
        "[pilot]\ntakeoff_at_s = 3.0\ntakeoff_m = 5.0\nposition_pattern_at_s = 15.0\n\
         manual_pattern_at_s = 35.0\n",
    )
    .unwrap();
    let log = dir.join("real-log.tlog");
    let flown = Command::new(env!("CARGO_BIN_EXE_falcon-companion"))
        .args([
            "sim",
            "--listen",
            "udpin:127.0.0.1:0",
            "--sensors",
            "real-log",
        ])
        .args(["--speed", "20", "--duration", "60", "--seed", "3", "--json"])
        .arg("--faults")
        .arg(&pilot)
        .arg("--record")
        .arg(&log)
        .env("FALCON_LOG", "warn")
        .output()
        .unwrap();
    assert!(flown.status.success(), "{flown:?}");
    let data = temp_dir("real-log-import");
    let imported = json(&falcon(
        &data,
        &["replay", "import", log.to_str().unwrap(), "--json"],
    ));
    // 60 s of it: position at 10 Hz and attitude at 20 Hz, as a real log has them.
    let messages = &imported["messages"];
    let rate = |name: &str| messages[name].as_f64().unwrap() / 60.0;
    assert!(
        (9.5..=10.5).contains(&rate("LOCAL_POSITION_NED")),
        "{messages}"
    );
    assert!(
        (19.0..=21.0).contains(&rate("ATTITUDE_QUATERNION")),
        "{messages}"
    );
    assert!(
        imported["transitions"].as_u64().unwrap() > 1000,
        "{imported}"
    );
    trained_from_a_log_stays_physical_and_finite(&dir, log.to_str().unwrap());
}

/// A flight of RotorPy's AscTec Hummingbird (`tests/data/rotorpy-hummingbird.tlog`, made
/// by `scripts/rotorpy-flight.py`): a simulator this project did not write, whose body-rate
/// abstraction is a proportional loop (`dw/dt = k_w (w_sp - w)`, `k_w` = 1) that the rotors'
/// inflow and drag damp as the vehicle turns. Its rate loop is identified with the gain
/// and time constant those make, so the identified physics alone flies its 128 steps.
#[test]
fn a_rotorpy_flight_is_identified_with_the_rate_loop_its_aerodynamics_make() {
    let dir = temp_dir("rotorpy");
    let config = dir.join("config.toml");
    std::fs::write(
        &config,
        "[vehicle]\nmass_kg = 0.5\n\
         inertia_kg_m2 = [[0.00365, 0.0, 0.0], [0.0, 0.00368, 0.0], [0.0, 0.0, 0.00703]]\n",
    )
    .unwrap();
    let log = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/data/rotorpy-hummingbird.tlog");
    let (config, log) = (config.to_str().unwrap(), log.to_str().unwrap());
    let meta = train_from(&dir, &["--config", config], log, "1", "1");
    let nominal = &meta["model"]["nominal"];
    let number = |key: &str, axis: usize| nominal[key][axis].as_f64().unwrap();
    // RotorPy's hummingbird_params: k_eta 5.57e-6 N/(rad/s)^2, k_d 1.19e-4 and k_z
    // 2.32e-4 kg/rad, arms of 0.17 m on the diagonals, mass 0.5 kg. At hover each rotor
    // turns at w_h = sqrt(m g / (4 k_eta)); turning at p moves the rotors through the air,
    // and the inflow (k_z, roll and pitch) or the rotor drag (k_d, yaw) opposes it with a
    // damping of 4 k w_h r^2 / I per unit rate.
    let hover_speed = (0.5 * 9.81 / (4.0 * 5.57e-6_f64)).sqrt();
    let arm = 0.17 * std::f64::consts::FRAC_1_SQRT_2;
    let damping = [
        4.0 * 2.32e-4 * hover_speed * arm * arm / 0.00365,
        4.0 * 2.32e-4 * hover_speed * arm * arm / 0.00368,
        4.0 * 1.19e-4 * hover_speed * 0.17 * 0.17 / 0.00703,
    ];
    for (axis, d) in damping.iter().enumerate() {
        // dw/dt = k_w w_sp - (k_w + d) w: gain and time constant both 1 / (1 + d).
        let want = 1.0 / (1.0 + d);
        for key in ["rate_gain", "rate_time_constant_s"] {
            let got = number(key, axis);
            assert!(
                (got - want).abs() <= 0.08 * want,
                "{key}[{axis}]: {got:.3}, RotorPy's {want:.3}\n{nominal}"
            );
        }
    }
    // The log's thrust command is a share of 2.5 weights.
    let thrust = nominal["thrust_n"].as_f64().unwrap();
    assert!(
        (thrust / (2.5 * 0.5 * 9.81) - 1.0).abs() < 0.03,
        "{nominal}"
    );
    let report = json(&falcon(
        &dir,
        &[
            "--config", config, "eval", "--model", "physics", "--json", "--test", log,
        ],
    ));
    // With the rate loop's gain held at 1 the nominal model is 6 m off here.
    let alone = &report["held_out"]["nominal"];
    assert_table(alone);
    let position = alone["position"]["overall"].as_f64().unwrap();
    assert!(position < 0.4, "the nominal model alone: {alone}");
}

/// `train --model physics --from log` for `updates` with an ensemble of `members` (after
/// the global flags `before`): its checkpoint's metadata.
fn train_from(
    dir: &Path,
    before: &[&str],
    log: &str,
    updates: &str,
    members: &str,
) -> serde_json::Value {
    let mut args = before.to_vec();
    args.extend([
        "train",
        "--model",
        "physics",
        "--updates",
        updates,
        "--ensemble",
        members,
        "--from",
        log,
        "--json",
    ]);
    let trained = json(&falcon(dir, &args));
    serde_json::from_slice(
        &std::fs::read(Path::new(trained["checkpoint"].as_str().unwrap()).join("checkpoint.json"))
            .unwrap(),
    )
    .unwrap()
}
