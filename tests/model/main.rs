//! The world models from the command line: `run` (the paper's pipeline) in-process and
//! over UDP, `train` with checkpoints and resume, `eval` with the paper's tables.

#[path = "../common/mod.rs"]
mod common;
mod logs;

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
        // The scripted changes of the vehicle have their own test (eval --adapt).
        .env("FALCON_RUN_ADAPT_SEEDS", "0")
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
    let output = falcon_with(
        &dir,
        &[("FALCON_RUN_ADAPT_SEEDS", "1")],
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
        "adaptation: the SITL holding a square",
        "payload +30 %",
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
