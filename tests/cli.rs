//! The command line as users and scripts see it: the README's main job, JSON output,
//! exit codes.

mod common;

use std::process::{Command, Output};

fn falcon(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_falcon-companion"))
        .args(args)
        .env("FALCON_LOG", "warn")
        // The policy has its own test; here only the world models train.
        .env("FALCON_POLICY_UPDATES", "0")
        .output()
        .expect("the binary runs")
}

fn stdout(output: &Output) -> String {
    String::from_utf8(output.stdout.clone()).expect("stdout is UTF-8")
}

#[test]
fn the_demo_flight_flies_the_built_in_sitl_and_reports_every_phase() {
    let output = falcon(&["sim", "--demo"]);
    assert!(
        output.status.success(),
        "{}",
        String::from_utf8_lossy(&output.stderr)
    );
    let text = stdout(&output);
    let first = text.lines().next().unwrap();
    assert!(first.contains("built-in SITL"), "first line: {first}");
    for phase in ["takeoff", "hover", "forward", "land"] {
        assert!(
            text.lines().any(|l| l.starts_with(phase)),
            "no {phase} row in:\n{text}"
        );
    }
    assert!(text.contains("landed: yes"), "{text}");
}

#[test]
fn demo_json_prints_one_object_with_the_tracking_errors() {
    let output = falcon(&["sim", "--demo", "--json", "--seed", "3"]);
    assert!(output.status.success());
    let json: serde_json::Value =
        serde_json::from_str(stdout(&output).trim()).expect("one JSON object on stdout");
    let phases = json["flight"]["phases"].as_array().unwrap();
    assert_eq!(phases.len(), 5);
    assert!(
        phases
            .iter()
            .all(|p| p["position_rms_m"].as_f64().unwrap() < 0.5)
    );
    assert_eq!(json["flight"]["landed"], true);
}

#[test]
fn same_seed_gives_the_same_flight_and_another_seed_does_not() {
    let flight = |seed: &str| {
        let json: serde_json::Value = serde_json::from_str(
            stdout(&falcon(&["sim", "--demo", "--json", "--seed", seed])).trim(),
        )
        .unwrap();
        json["flight"]["phases"].clone()
    };
    assert_eq!(flight("11"), flight("11"));
    assert_ne!(flight("11"), flight("12"));
}

#[test]
fn bad_run_settings_are_bad_usage_that_names_the_flag() {
    for (args, flag) in [
        (&["run", "--fill", "0"][..], "--fill"),
        // Shorter than one 128-step rollout of the report: refused before it flies.
        (&["run", "--fill", "5"][..], "fill for 8 s or more"),
        (&["run", "--updates", "0"][..], "--updates"),
        (
            &["--connect", "udp:127.0.0.1:14540", "run", "--speed", "2"][..],
            "--speed",
        ),
    ] {
        let output = falcon(args);
        assert_eq!(output.status.code(), Some(2), "{args:?}");
        let stderr = String::from_utf8_lossy(&output.stderr);
        assert!(stderr.contains(flag), "{args:?}: {stderr}");
    }
}

#[test]
fn a_malformed_address_is_bad_usage_that_names_the_fix() {
    let output = falcon(&["--connect", "udp:localhost", "check"]);
    assert_eq!(output.status.code(), Some(2));
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert!(
        stderr.contains("HOST:PORT") && stderr.contains("udp:0.0.0.0:14540"),
        "{stderr}"
    );
}

#[test]
fn check_on_the_built_in_sitl_reports_a_ready_px4_in_json() {
    let output = falcon(&["check", "--json"]);
    assert!(
        output.status.success(),
        "{}",
        String::from_utf8_lossy(&output.stderr)
    );
    let json: serde_json::Value = serde_json::from_str(stdout(&output).trim()).unwrap();
    assert_eq!(json["autopilot"], "px4");
    assert_eq!(json["system_id"], 1);
    assert_eq!(json["ready"], true);
    assert!(
        json["message_rates_hz"]["attitude"].as_f64().unwrap() > 40.0,
        "{json}"
    );
    assert_eq!(json["params"]["COM_OBL_RC_ACT"], 5.0);
}

#[test]
fn check_with_nobody_there_fails_with_a_hint() {
    let output = falcon(&["--connect", "udpin:127.0.0.1:0", "check", "--timeout", "1"]);
    assert_eq!(output.status.code(), Some(1));
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert!(stderr.contains("no heartbeat"), "{stderr}");
}

#[test]
fn bench_sim_json_reports_the_figure_beside_its_baseline() {
    let output = falcon(&["bench", "sim", "--json", "--seconds", "2", "--runs", "1"]);
    assert!(
        output.status.success(),
        "{}",
        String::from_utf8_lossy(&output.stderr)
    );
    let json: serde_json::Value = serde_json::from_str(stdout(&output).trim()).unwrap();
    assert!(json["realtime_factor"].as_f64().unwrap() > 0.0);
    assert!(json["steps_per_s"].as_f64().unwrap() > 0.0);
    assert!(json["baseline"]["realtime_factor"].as_f64().unwrap() > 0.0);
    assert_eq!(json["target_realtime_factor"], 2000.0);
}

#[test]
fn bench_adapt_json_reports_the_online_step_beside_a_refit_and_agrees_with_it() {
    let output = falcon(&["bench", "adapt", "--json", "--seconds", "30", "--runs", "1"]);
    assert!(
        output.status.success(),
        "{}",
        String::from_utf8_lossy(&output.stderr)
    );
    let json: serde_json::Value = serde_json::from_str(stdout(&output).trim()).unwrap();
    assert!(json["online_us_per_step"].as_f64().unwrap() > 0.0);
    assert!(json["refit_us_per_step"].as_f64().unwrap() > 0.0);
    // Online, refitted and the SITL's thrust per command within 5 % of each other.
    let thrust: Vec<f64> = json["thrust_n"]
        .as_array()
        .unwrap()
        .iter()
        .map(|v| v.as_f64().unwrap())
        .collect();
    assert!(
        thrust.iter().all(|t| (t / thrust[2] - 1.0).abs() < 0.05),
        "{thrust:?}"
    );
    let short = falcon(&["bench", "adapt", "--seconds", "5"]);
    assert!(!short.status.success());
    let said = String::from_utf8_lossy(&short.stderr);
    assert!(said.contains("shorter than the refit's window"), "{said}");
}

#[test]
fn eval_adapt_json_reports_each_scripted_change_and_the_payload_is_caught() {
    let dir = temp_dir("adapt");
    let data_dir = dir.to_str().unwrap();
    let output = falcon(&[
        "--data-dir",
        data_dir,
        "eval",
        "--adapt",
        "--seeds",
        "1",
        "--json",
    ]);
    assert!(
        output.status.success(),
        "{}",
        String::from_utf8_lossy(&output.stderr)
    );
    let json: serde_json::Value = serde_json::from_str(stdout(&output).trim()).unwrap();
    let report = &json["adaptation"];
    let changes = report["changes"].as_array().unwrap();
    assert_eq!(changes.len(), 4, "{report}");
    let payload = &changes[0];
    assert_eq!(payload["name"], "payload +30 %");
    assert!(
        payload["detected_s"]["median"].as_f64().unwrap() <= 1.0,
        "{payload}"
    );
    // The model of before is worse after the payload; the online estimate is not.
    let number = |key: &str| payload[key].as_f64().unwrap();
    assert!(
        number("error_after_fixed_m") > 2.0 * number("error_after_online_m"),
        "{payload}"
    );
    assert_eq!(
        report["false_alarms"].as_array().unwrap().len(),
        0,
        "{report}"
    );
    // The first seed's flight of each change, plotted.
    for change in changes {
        let plot = change["plot"].as_str().unwrap();
        let bytes = std::fs::read(plot).unwrap();
        assert!(bytes.starts_with(b"\x89PNG"), "{plot}");
    }
    let none = falcon(&["eval", "--adapt", "--seeds", "0"]);
    assert_eq!(none.status.code(), Some(2));
}

#[test]
fn bench_refuses_a_nonsense_duration() {
    let output = falcon(&["bench", "sim", "--seconds=0"]);
    assert_eq!(output.status.code(), Some(2));
}

fn temp_dir(name: &str) -> common::Scratch {
    common::fresh_dir("cli", name)
}

#[test]
fn an_airframe_file_that_is_wrong_or_cannot_hover_is_bad_usage_that_says_why() {
    let dir = temp_dir("airframe");
    let typo = dir.join("typo.toml");
    std::fs::write(&typo, "mass_kgs = 0.5\n").unwrap();
    let heavy = dir.join("heavy.toml");
    std::fs::write(&heavy, "mass_kg = 20.0\n").unwrap();
    for (file, says) in [(&typo, "mass_kgs"), (&heavy, "cannot hover")] {
        let output = falcon(&[
            "sim",
            "--airframe",
            file.to_str().unwrap(),
            "--duration",
            "1",
        ]);
        assert_eq!(output.status.code(), Some(2));
        let stderr = String::from_utf8_lossy(&output.stderr);
        assert!(stderr.contains(says), "{stderr}");
    }
}

#[test]
fn replay_info_and_export_read_what_was_recorded() {
    use falcon_companion::replay::store::ReplayWriter;
    use falcon_companion::replay::{Source, Transition};
    use falcon_companion::safety::supervisor::{Cause, Interrupt};
    let dir = temp_dir("replay");
    {
        let (mut writer, _) = ReplayWriter::open(&dir.join("replay.bin")).unwrap();
        for i in 0..40u32 {
            let mut state = [0.0; 12];
            state[9] = if i % 2 == 0 { 0.4 } else { -0.3 };
            state[3] = f64::from(i) * 0.05;
            let source = if i < 30 {
                Source::Chirp
            } else {
                Source::Autopilot
            };
            writer
                .append(&Transition {
                    time_s: f64::from(i) * 0.05,
                    state,
                    action: [0.0, 0.0, 0.0, 0.5],
                    dt_s: 0.05,
                    source,
                    segment: u32::from(i >= 30),
                    measured: falcon_companion::telemetry::Measured::ALL,
                    saturated: false,
                })
                .unwrap();
        }
        writer
            .append_interrupt(&Interrupt {
                time_s: 1.5,
                cause: Cause::Tilt { degrees: 40.0 },
            })
            .unwrap();
    }
    let data_dir = dir.to_str().unwrap();
    let output = falcon(&["--data-dir", data_dir, "replay", "info", "--json"]);
    assert!(
        output.status.success(),
        "{}",
        String::from_utf8_lossy(&output.stderr)
    );
    let info: serde_json::Value = serde_json::from_str(stdout(&output).trim()).unwrap();
    assert_eq!(info["transitions"], 40);
    assert_eq!(info["segments"], 2);
    assert_eq!(info["interrupts"], 1);
    assert_eq!(info["sources"]["chirp"], 30);
    assert_eq!(
        info["coverage"]["rates_rad_s"][0],
        serde_json::json!([-0.3, 0.4])
    );
    let seconds: f64 = info["coverage"]["speed_tilt_s"]
        .as_array()
        .unwrap()
        .iter()
        .flat_map(|row| row.as_array().unwrap().iter().map(|s| s.as_f64().unwrap()))
        .sum();
    let recorded: f64 = info["duration_s"].as_f64().unwrap();
    assert!(
        (seconds - recorded).abs() < 1e-9,
        "every second is in a bin"
    );
    let plot = info["coverage_plot"].as_str().unwrap();
    assert!(std::path::Path::new(plot).is_file(), "{plot}");
    let csv = dir.join("out.csv");
    let output = falcon(&[
        "--data-dir",
        data_dir,
        "replay",
        "export",
        "--csv",
        csv.to_str().unwrap(),
    ]);
    assert!(output.status.success());
    let text = std::fs::read_to_string(&csv).unwrap();
    assert_eq!(text.lines().count(), 41);
    assert!(text.starts_with("time_s,n,e,d,"));
    // The source as Parquet (and replay info) name it.
    assert_eq!(text.matches(",chirp,").count(), 30, "{text}");
    assert!(!text.contains("Chirp"));
    let parquet = dir.join("out.parquet");
    let output = falcon(&[
        "--data-dir",
        data_dir,
        "replay",
        "export",
        "--parquet",
        parquet.to_str().unwrap(),
    ]);
    assert!(
        output.status.success(),
        "{}",
        String::from_utf8_lossy(&output.stderr)
    );
    assert_eq!(&std::fs::read(&parquet).unwrap()[..4], b"PAR1");
}

#[test]
fn replay_info_without_a_replay_says_where_it_looked() {
    let dir = temp_dir("empty");
    let output = falcon(&["--data-dir", dir.to_str().unwrap(), "replay", "info"]);
    assert_eq!(output.status.code(), Some(2));
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert!(
        stderr.contains("replay.bin") && stderr.contains("collect"),
        "{stderr}"
    );
}

#[test]
fn config_print_shows_the_effective_config_with_overrides() {
    let output = Command::new(env!("CARGO_BIN_EXE_falcon-companion"))
        .args(["--connect", "udp:0.0.0.0:14540", "config", "--json"])
        .env("FALCON_ENVELOPE_MAX_TILT_DEG", "30")
        .env("FALCON_LOG", "warn")
        // The policy has its own test; here only the world models train.
        .env("FALCON_POLICY_UPDATES", "0")
        .output()
        .unwrap();
    assert!(
        output.status.success(),
        "{}",
        String::from_utf8_lossy(&output.stderr)
    );
    let json: serde_json::Value = serde_json::from_str(stdout(&output).trim()).unwrap();
    assert_eq!(json["envelope"]["max_tilt_deg"], 30.0);
    assert_eq!(
        json["connect"], "udp:0.0.0.0:14540",
        "a flag beats the default"
    );
    assert_eq!(json["run"]["updates"], 5000);
    let text = stdout(&falcon(&[
        "--config",
        "deploy/config.toml",
        "config",
        "--print",
    ]));
    assert!(
        text.contains("connect = \"serial:/dev/ttyAMA0:921600\""),
        "{text}"
    );
}

#[test]
fn a_bad_config_stops_start_up_naming_the_key() {
    let dir = temp_dir("config");
    let file = dir.join("config.toml");
    for (text, named) in [
        ("[envelope]\nmax_tilt = 30\n", "max_tilt"),
        (
            "[envelope]\nmax_tilt_deg = 95\n",
            "envelope.max_tilt_deg = 95",
        ),
        (
            "[link]\nsigning_key_file = \"/nonexistent/key\"\n",
            "signing_key_file",
        ),
    ] {
        std::fs::write(&file, text).unwrap();
        let output = falcon(&["--config", file.to_str().unwrap(), "run"]);
        assert_eq!(output.status.code(), Some(2), "{text}");
        let stderr = String::from_utf8_lossy(&output.stderr);
        assert!(stderr.contains(named), "{text}: {stderr}");
    }
    let output = Command::new(env!("CARGO_BIN_EXE_falcon-companion"))
        .arg("run")
        .env("FALCON_RUN_UPDATES", "0")
        .env("FALCON_LOG", "warn")
        // The policy has its own test; here only the world models train.
        .env("FALCON_POLICY_UPDATES", "0")
        .output()
        .unwrap();
    assert_eq!(output.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&output.stderr).contains("run.updates"));
}

#[test]
fn check_params_names_what_differs_from_the_firmware_file() {
    let output = falcon(&[
        "check",
        "--params",
        "firmware-params/px4-companion.params",
        "--json",
    ]);
    let json: serde_json::Value = serde_json::from_str(stdout(&output).trim())
        .unwrap_or_else(|e| panic!("{e}: {}", String::from_utf8_lossy(&output.stderr)));
    let differing: Vec<&str> = json["param_differences"]
        .as_array()
        .unwrap()
        .iter()
        .map(|d| d["name"].as_str().unwrap())
        .collect();
    // The SITL's TELEM2 is as a vehicle leaves the factory; its failsafes are already right.
    assert_eq!(
        differing,
        [
            "MAV_1_CONFIG",
            "MAV_1_MODE",
            "MAV_1_FORWARD",
            "SER_TEL2_BAUD"
        ]
    );
    let baud = &json["param_differences"][3];
    assert_eq!(baud["vehicle"], 57600.0);
    assert_eq!(baud["file"], 921600.0);
    assert!(baud["why"].as_str().unwrap().contains("921600"));
    let output = falcon(&["check", "--params", "Cargo.toml"]);
    assert_eq!(output.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&output.stderr).contains("not a parameter file"));
}
