//! The policy end to end: `run` trains it in the world model's imagination once the physics
//! model has warmed up, flies it on the built-in SITL while everything trains on, and at
//! the end flies it and the autopilot's velocity controller on the same schedule;
//! `eval --policy` does that again from its checkpoint.

mod common;

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

fn falcon(dir: &Path, args: &[&str]) -> Output {
    falcon_with(dir, args, &[])
}

/// [`falcon`] with more of the environment set.
fn falcon_with(dir: &Path, args: &[&str], env: &[(&str, &str)]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_falcon-companion"))
        .arg("--data-dir")
        .arg(dir)
        .args(args)
        .env("FALCON_LOG", "warn")
        // A short policy: what is checked is the loop, not how well it flies.
        .env("FALCON_POLICY_UPDATES", "60")
        .env("FALCON_POLICY_WARMUP_UPDATES", "100")
        .env("FALCON_POLICY_BATCH", "64")
        // The scripted changes of the vehicle have their own test (eval --adapt).
        .env("FALCON_RUN_ADAPT_SEEDS", "0")
        .envs(env.iter().copied())
        .output()
        .expect("the binary runs")
}

fn temp_dir(name: &str) -> common::Scratch {
    common::fresh_dir("policy", name)
}

fn json(output: &Output) -> serde_json::Value {
    common::json_of(output)
}

/// A pilot's report has every figure, overall and for each part of the schedule it flew
/// (`all_parts`: it flew them all; a policy handed back early has flown fewer).
fn assert_tracking(report: &serde_json::Value, all_parts: bool) {
    let parts = report["parts"].as_object().expect("parts");
    assert!(parts.contains_key("hover"), "{report}");
    if all_parts {
        assert_eq!(parts.len(), 3, "{report}");
    }
    for part in std::iter::once(report).chain(parts.values()) {
        for key in [
            "velocity_rmse_m_s",
            "control_effort",
            "seconds",
            "interrupts_per_minute",
        ] {
            assert!(
                part[key]
                    .as_f64()
                    .is_some_and(|v| v.is_finite() && v >= 0.0),
                "{key} in {part}"
            );
        }
        assert!(part["interrupts"]["total"].as_u64().is_some(), "{part}");
        assert!(part["interrupts"]["by_cause"].is_object(), "{part}");
    }
}

#[test]
fn run_trains_and_flies_the_policy_and_reports_it_beside_the_autopilot() {
    let dir = temp_dir("run");
    let report = json(&falcon(
        &dir,
        &[
            "run",
            "--fill",
            "30",
            "--updates",
            "300",
            "--models",
            "physics",
            "--json",
        ],
    ));
    let training = &report["policy_training"];
    assert_eq!(training["updates"], 60, "{training}");
    assert!(
        training["final_reward"]
            .as_f64()
            .is_some_and(f64::is_finite)
    );
    assert_tracking(&report["autopilot"], true);
    assert_tracking(&report["policy"], false);
    // Each pilot takes its pass settled at the origin (the excitation's return: within
    // 1 m and 0.5 m/s), not wherever the flight before it left the vehicle.
    for pilot in ["autopilot", "policy"] {
        let start = &report[pilot]["start"];
        let offset = start["offset_m"].as_f64().expect("offset_m");
        let speed = start["speed_m_s"].as_f64().expect("speed_m_s");
        assert!(
            offset <= 1.5 && speed <= 0.8,
            "{pilot} took the schedule {offset} m from the origin at {speed} m/s"
        );
    }
    // The autopilot's velocity controller follows its commands: a velocity setpoint sent
    // as anything else (or not at all) leaves a hover's error of metres per second on the
    // 5 m/s transition.
    let autopilot = &report["autopilot"];
    assert_eq!(autopilot["interrupts"]["total"], 0, "{autopilot}");
    let transition = autopilot["parts"]["transition"]["velocity_rmse_m_s"]
        .as_f64()
        .unwrap();
    assert!(transition < 2.0, "autopilot transition RMSE {transition}");
    let schedule = 10.0 + 4.0 + 6.0 * 4.0;
    let flown = autopilot["seconds"].as_f64().unwrap();
    assert!((flown - schedule).abs() < 1.5, "{flown} s of {schedule}");
    assert!(dir.join("plots/policy-vs-autopilot.png").exists());
    let worst = report["worst_step_ms"].as_f64().unwrap();
    assert!(worst > 0.0 && worst.is_finite(), "{worst}");
    let checkpoint = PathBuf::from(training["checkpoint"].as_str().unwrap());
    assert!(checkpoint.join("policy.json").exists());

    // The checkpoint flies again from `eval --policy`.
    let again = json(&falcon(&dir, &["eval", "--policy", "--json"]));
    assert_eq!(again["updates"], 60);
    assert_eq!(
        PathBuf::from(again["checkpoint"].as_str().unwrap()),
        checkpoint
    );
    assert_tracking(&again["autopilot"], true);
    assert_tracking(&again["policy"], false);

    // `train --policy --resume` carries it on offline, in the run's world model, from the
    // run's replay: the update count goes on from the checkpoint's.
    let offline = json(&falcon(
        &dir,
        &["train", "--policy", "--resume", "--updates", "70", "--json"],
    ));
    assert_eq!(offline["from_update"], 60, "{offline}");
    assert_eq!(offline["updates"], 70, "{offline}");
    assert!(
        offline["world_model"]
            .as_str()
            .is_some_and(|p| p.contains("physics-u")),
        "{offline}"
    );
    let resumed = PathBuf::from(offline["checkpoint"].as_str().unwrap());
    assert!(
        resumed.ends_with("policy-u0000070"),
        "{}",
        resumed.display()
    );
}

/// `args` in an empty data directory exit 2 saying `says`.
fn assert_bad_usage_when_empty(name: &str, args: &[&str], says: &str) {
    let dir = temp_dir(name);
    let output = falcon(&dir, args);
    assert_eq!(output.status.code(), Some(2));
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert!(stderr.contains(says), "{stderr}");
}

#[test]
fn train_policy_without_a_physics_model_is_bad_usage() {
    assert_bad_usage_when_empty("no-world", &["train", "--policy"], "train --model physics");
}

#[test]
fn eval_policy_without_a_policy_checkpoint_is_bad_usage() {
    assert_bad_usage_when_empty("none", &["eval", "--policy"], "no policy checkpoint");
}

/// `report` without what the wall clock and the data directory decide: timings and paths.
fn without_timings(report: &serde_json::Value, dir: &Path) -> serde_json::Value {
    fn strip(value: &mut serde_json::Value) {
        match value {
            serde_json::Value::Object(fields) => {
                fields.retain(|key, _| {
                    !(key.ends_with("wall_s")
                        || key.starts_with("ms_per")
                        || key.starts_with("worst_step"))
                });
                fields.values_mut().for_each(strip);
            }
            serde_json::Value::Array(items) => items.iter_mut().for_each(strip),
            _ => {}
        }
    }
    let text = report
        .to_string()
        .replace(&dir.display().to_string(), "DIR");
    let mut value = serde_json::from_str(&text).expect("still JSON");
    strip(&mut value);
    value
}

/// With the built-in SITL in lockstep the vehicle waits for training (`replay::pace`): which
/// transitions each update trains on, which world model the policy imagines in and from
/// when each actor flies are counts of recorded transitions, not thread timing, so one
/// seed gives one run, figure for figure.
#[test]
fn run_on_the_built_in_sitl_is_the_same_run_twice_with_one_seed() {
    let run = |name: &str| {
        let dir = temp_dir(name);
        let args = [
            "run",
            "--fill",
            "20",
            "--updates",
            "300",
            "--models",
            "physics",
            "--json",
        ];
        // A slow pace (a second of flight per 14 physics updates), so that a run this
        // short flies long enough after the warm-up for its actors to take the vehicle.
        let pace = [
            ("FALCON_RUN_PHYSICS_UPDATES_PER_S", "14"),
            ("FALCON_RUN_POLICY_UPDATES_PER_S", "11.5"),
        ];
        without_timings(&json(&falcon_with(&dir, &args, &pace)), &dir)
    };
    let first = run("same-1");
    // The policy flew during the run, so its actors' hand-over is part of what must agree.
    let flown = first["collect"]["tracking"]["seconds"]
        .as_f64()
        .unwrap_or(0.0);
    assert!(flown > 1.0, "the policy flew {flown} s in the run");
    let second = run("same-2");
    assert_eq!(first, second, "two runs of one seed differ");
}
