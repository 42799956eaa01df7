//! The world models from the command line: `run` (the paper's pipeline) in-process and
//! over UDP, `train` with checkpoints and resume, `eval` with the paper's tables.

mod common;

use std::path::Path;
use std::process::{Command, Output};

fn falcon(dir: &Path, args: &[&str]) -> Output {
    falcon_with(dir, &[], args)
}

/// [`falcon`] with `env` set as well.
fn falcon_with(dir: &Path, env: &[(&str, &str)], args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_falcon-companion"))
        .arg("--data-dir")
        .arg(dir)
        .args(args)
        .env("FALCON_LOG", "warn")
        // The policy has its own test; here only the world models train.
        .env("FALCON_POLICY_UPDATES", "0")
        // A SITL over UDP is a real link to the daemon: it would wait for a pilot.
        .env("FALCON_FLIGHT_ENGAGE", "auto")
        .envs(env.iter().copied())
        .output()
        .expect("the binary runs")
}

fn temp_dir(name: &str) -> common::Scratch {
    common::fresh_dir("model", name)
}

fn json(output: &Output) -> serde_json::Value {
    common::json_of(output)
}

/// The paper's table layout.
fn assert_table(table: &serde_json::Value) {
    for (group, keys) in [
        ("position", ["n", "e", "d", "overall"]),
        ("velocity", ["f", "r", "d", "overall"]),
        ("attitude", ["x", "y", "z", "overall"]),
        ("rates", ["x", "y", "z", "overall"]),
    ] {
        for key in keys {
            let v = table[group][key].as_f64();
            assert!(v.is_some_and(|v| v >= 0.0), "{group}.{key} in {table}");
        }
    }
}

#[test]
fn run_collects_trains_both_models_while_flying_and_reports_both_tables() {
    let dir = temp_dir("run");
    let report = json(&falcon(
        &dir,
        &["run", "--fill", "30", "--updates", "300", "--json"],
    ));
    let collected = report["collect"]["transitions"].as_u64().unwrap();
    assert!(collected >= 570, "30 s at 20 Hz: {collected}");
    let training = report["training"].as_array().unwrap();
    assert_eq!(training.len(), 2);
    for t in training {
        assert_eq!(t["updates"], 300);
        assert!(
            Path::new(t["checkpoint"].as_str().unwrap())
                .join("checkpoint.json")
                .exists()
        );
    }
    let eval = report["eval"].as_array().unwrap();
    let models: Vec<&str> = eval.iter().map(|e| e["model"].as_str().unwrap()).collect();
    assert_eq!(models, ["physics", "rnn"]);
    for e in eval {
        assert_table(&e["id"]);
        assert_table(&e["ood"]);
        // The chirps flown after training, which no model saw.
        assert_table(&e["held_out"]["id"]);
        // Bounds measured three times each on this machine with the coverage excitation
        // (trims to 4.9 m/s, three legs a sortie). The rnn at the policy's 15 steps: after
        // 300 updates attitude 0.034-0.038 rad and rates 0.23-0.24 rad/s; after 30 (its
        // loss not yet down) 0.07 and 0.40. At 128 steps 30 s of such flight leaves it far
        // from trained either way (velocity 1.1-1.5 m/s), so no bound is put there. The
        // physics model is its nominal model's from the start (300 updates: velocity
        // 0.30-0.32 m/s, attitude 0.018 rad; 30: 0.31 and 0.019): its bounds hold the
        // identified prior and the integrator to account, not the residual's learning,
        // which the unit tests and the calibration bound below do.
        let (table, bounds): (&str, &[(&str, f64)]) = match e["model"].as_str().unwrap() {
            "physics" => ("id", &[("velocity", 0.45), ("attitude", 0.026)]),
            _ => ("id_short", &[("attitude", 0.052), ("rates", 0.32)]),
        };
        for &(group, bound) in bounds {
            let overall = e[table][group]["overall"].as_f64().unwrap();
            assert!(
                overall < bound,
                "{} {table} {group} RMSE {overall} >= {bound}",
                e["model"]
            );
        }
        // The physics model is a five-member ensemble whose spread is calibrated on the
        // replay when training ends (raw, its members' spread holds under half the errors
        // inside two sigma); the rnn is one model.
        if e["model"] == "physics" {
            // Its nominal part flown on the recorded rates, beside each 128-step table.
            for reference in [
                &e["id_on_recorded_rates"],
                &e["held_out"]["on_recorded_rates"],
            ] {
                assert_table(reference);
                assert_eq!(reference["rates"]["overall"], 0.0);
            }
            assert_eq!(e["members"], 5);
            let within = e["calibration"]["held_out"]["within_2_sigma"]
                .as_f64()
                .unwrap();
            assert!(within >= 0.8, "held-out errors inside 2 sigma: {within}");
        } else {
            assert_eq!(e["members"], 1);
            assert!(e["calibration"].is_null());
            assert!(e["id_on_recorded_rates"].is_null());
        }
        assert_eq!(e["id_steps"], 128);
        assert_eq!(e["ood_steps"], 50);
        // Scored on the replay the model trained on: its buffer's stretch, all of it here.
        assert_eq!(e["id_trained_on"], true);
        let trained = &training[if e["model"] == "physics" { 0 } else { 1 }];
        assert_eq!(e["id_transitions"], trained["transitions"]);
        for plot in e["plots"].as_array().unwrap() {
            let bytes = std::fs::read(plot.as_str().unwrap()).unwrap();
            assert_eq!(&bytes[1..4], b"PNG");
        }
    }
}

#[test]
fn the_main_job_says_it_flies_the_built_in_sitl_and_prints_the_tables() {
    let dir = temp_dir("text");
    let output = falcon(
        &dir,
        &[
            "run",
            "--fill",
            "20",
            "--updates",
            "10",
            "--models",
            "physics",
        ],
    );
    assert!(
        output.status.success(),
        "{}",
        String::from_utf8_lossy(&output.stderr)
    );
    let text = String::from_utf8_lossy(&output.stdout);
    assert!(
        text.lines().next().unwrap().contains("built-in SITL"),
        "{text}"
    );
    for row in [
        "Position (Earth) [m]",
        "Velocity (Body) [m/s]",
        "Attitude [rad]",
        "Angular velocity [rad/s]",
        "In-distribution",
        "Out-of-distribution",
    ] {
        assert!(text.contains(row), "no {row} in:\n{text}");
    }
}

#[test]
fn train_checkpoints_resumes_and_eval_reads_the_newest() {
    let dir = temp_dir("train");
    let collected = falcon(&dir, &["collect", "--duration", "30"]);
    assert!(collected.status.success());
    let first = json(&falcon(
        &dir,
        &[
            "train",
            "--model",
            "rnn",
            "--updates",
            "20",
            "--checkpoint-every",
            "10",
            "--json",
        ],
    ));
    assert_eq!(first["updates"], 20);
    let resumed = json(&falcon(
        &dir,
        &[
            "train",
            "--model",
            "rnn",
            "--updates",
            "30",
            "--resume",
            "--json",
        ],
    ));
    assert_eq!(resumed["updates"], 30, "a resumed run counts what was done");
    assert!(
        resumed["checkpoint"]
            .as_str()
            .unwrap()
            .ends_with("rnn-u0000030")
    );
    let report = json(&falcon(&dir, &["eval", "--json", "--rollouts", "8"]));
    assert_eq!(report["model"], "rnn");
    assert_eq!(report["updates"], 30);
    assert_table(&report["id"]);
    assert_table(&report["id_short"]);
    assert_eq!(report["id_short_steps"], 15);
    assert_table(&report["ood"]);
    assert_table(&report["unseen"]["table"]);
    assert!(report["held_out"].is_null());

    // A second flight the model never saw: held out, and a recorded test flight whose
    // scored window is said.
    let other = temp_dir("train-held-out");
    let flown = falcon(&other, &["collect", "--duration", "30", "--seed", "1"]);
    assert!(flown.status.success());
    let flight = other.join("replay.bin");
    let flight = flight.to_str().unwrap();
    let args = [
        "eval",
        "--json",
        "--rollouts",
        "8",
        "--test",
        flight,
        "--ood",
        flight,
    ];
    let report = json(&falcon(&dir, &args));
    assert_table(&report["held_out"]["id"]);
    assert_table(&report["held_out"]["id_short"]);
    assert_eq!(report["held_out"]["flight"], flight);
    let window = report["ood_window_s"].as_array().unwrap();
    assert!(window[1].as_f64().unwrap() > window[0].as_f64().unwrap());
    let late = (window[0].as_f64().unwrap() + 3.0).to_string();
    let args = ["eval", "--rollouts", "8", "--ood", flight, "--from", &late];
    let report = json(&falcon(&dir, &[&args[..], &["--json"]].concat()));
    let window = report["ood_window_s"].as_array().unwrap();
    assert!(window[0].as_f64().unwrap() >= late.parse::<f64>().unwrap());
    let said = String::from_utf8_lossy(&falcon(&dir, &args).stdout).into_owned();
    assert!(said.contains("scored from"), "{said}");

    // A model of another vehicle: the built-in flights fly the reference airframe, so
    // they are not its test, and eval says so rather than scoring them.
    let small = [("FALCON_VEHICLE_MASS_KG", "0.5")];
    let trained = falcon_with(
        &dir,
        &small,
        &["train", "--model", "physics", "--updates", "5"],
    );
    assert!(trained.status.success(), "{trained:?}");
    let args = ["eval", "--model", "physics", "--json", "--rollouts", "8"];
    let output = falcon_with(&dir, &small, &args);
    let report = json(&output);
    assert_table(&report["id"]);
    assert!(
        report["ood"].is_null() && report["unseen"].is_null(),
        "{report}"
    );
    let said = String::from_utf8_lossy(&output.stderr);
    assert!(said.contains("reference airframe"), "{said}");
}

#[test]
fn eval_without_a_checkpoint_and_train_without_data_are_bad_usage() {
    let dir = temp_dir("empty");
    let output = falcon(&dir, &["eval"]);
    assert_eq!(output.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&output.stderr).contains("train one first"));
    let output = falcon(&dir, &["train", "--updates", "5"]);
    assert_eq!(output.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&output.stderr).contains("collect"));
}

#[test]
fn run_drives_a_sitl_over_udp_like_a_real_vehicle() {
    let dir = temp_dir("udp");
    let sim = common::spawn_sim_process("4", &[]);
    let address = format!("udpout:127.0.0.1:{}", sim.port);
    let output = falcon(
        &dir,
        &[
            "--connect",
            &address,
            "run",
            "--fill",
            "20",
            "--updates",
            "10",
            "--models",
            "physics",
            "--json",
        ],
    );
    drop(sim);
    let report = json(&output);
    assert!(report["collect"]["transitions"].as_u64().unwrap() >= 380);
    let eval = &report["eval"][0];
    assert_table(&eval["id"]);
    assert!(
        eval["ood"].is_null(),
        "a real vehicle has no built-in test flight unless --ood is given"
    );
}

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
    // The rate loop tracks its setpoint (an integrator: the gain is taken as 1), lagging
    // by the motors' 20 ms and its own dynamics: the identified response to a step rises
    // as the loop was designed to, within half a grid period.
    let gains = falcon_companion::sim::control::RateGains::default();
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
    let trained = json(&falcon(
        dir,
        &[
            "train",
            "--model",
            "physics",
            "--updates",
            "10",
            "--ensemble",
            "2",
            "--from",
            log,
            "--json",
        ],
    ));
    let meta: serde_json::Value = serde_json::from_slice(
        &std::fs::read(Path::new(trained["checkpoint"].as_str().unwrap()).join("checkpoint.json"))
            .unwrap(),
    )
    .unwrap();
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
