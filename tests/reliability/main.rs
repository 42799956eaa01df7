//! What survives careless use: a closed stdout, a damaged replay, a second start against
//! the same data directory, a data directory that cannot be written.

#[path = "../common/mod.rs"]
mod common;
mod storage;

use std::path::{Path, PathBuf};
use std::process::{Command, Output, Stdio};

use falcon_companion::link::Decoder;
use falcon_companion::protocol::dialect::MavMessage;
use falcon_companion::replay::store::ReplayWriter;
use falcon_companion::replay::{Source, Transition};

fn bin() -> Command {
    let mut command = Command::new(env!("CARGO_BIN_EXE_falcon-companion"));
    command.env("FALCON_LOG", "warn");
    command
}

fn falcon(args: &[&str]) -> Output {
    bin().args(args).output().expect("the binary runs")
}

fn temp_dir(name: &str) -> common::Scratch {
    common::fresh_dir("reliability", name)
}

fn transition(i: u32) -> Transition {
    Transition {
        time_s: f64::from(i) * 0.05,
        state: [f64::from(i); 12],
        action: [0.0, 0.0, 0.0, 0.5],
        dt_s: 0.05,
        source: Source::Chirp,
        segment: 0,
        measured: falcon_companion::telemetry::Measured::ALL,
        saturated: false,
    }
}

/// A replay of `n` transitions in `dir`; returns the length of one record.
fn replay_of(dir: &Path, n: u32) -> usize {
    let path = dir.join("replay.bin");
    let (mut writer, _) = ReplayWriter::open(&path).unwrap();
    for i in 0..n {
        writer.append(&transition(i)).unwrap();
    }
    drop(writer);
    (std::fs::metadata(&path).unwrap().len() as usize - 12) / n as usize
}

#[test]
fn every_command_writing_to_a_closed_pipe_exits_1_with_one_line_and_no_panic() {
    let dir = temp_dir("pipe");
    replay_of(&dir, 10);
    let data_dir = dir.to_str().unwrap();
    let commands: [&[&str]; 5] = [
        &["config", "--print"],
        &["--data-dir", data_dir, "replay", "info"],
        &["--data-dir", data_dir, "replay", "export"],
        &["sim", "--demo"],
        &["sim", "--listen", "udpin:127.0.0.1:0"],
    ];
    for args in commands {
        // The reader is gone before the command starts: its first write meets a closed pipe,
        // as `| head -1` leaves it after the first line.
        let (reader, writer) = std::io::pipe().unwrap();
        drop(reader);
        let output = bin()
            .args(args)
            .stdout(writer)
            .stderr(Stdio::piped())
            .output()
            .unwrap();
        let stderr = String::from_utf8_lossy(&output.stderr);
        assert_eq!(output.status.code(), Some(1), "{args:?}: {stderr}");
        assert!(!stderr.contains("panicked"), "{args:?}: {stderr}");
        let errors: Vec<&str> = stderr.lines().filter(|l| l.starts_with("error:")).collect();
        assert_eq!(errors.len(), 1, "{args:?}: {stderr}");
        assert!(
            errors[0].contains("cannot write") && errors[0].contains("Broken pipe"),
            "{args:?}: {stderr}"
        );
    }
}

#[test]
fn a_byte_flipped_in_the_replay_costs_one_record_and_info_and_export_report_it() {
    for (name, record) in [("flip-middle", 20usize), ("flip-first", 0)] {
        let dir = temp_dir(name);
        let record_len = replay_of(&dir, 40);
        let path = dir.join("replay.bin");
        let mut bytes = std::fs::read(&path).unwrap();
        bytes[12 + record * record_len + 40] ^= 0x01;
        std::fs::write(&path, &bytes).unwrap();
        let data_dir = dir.to_str().unwrap();

        let info = falcon(&["--data-dir", data_dir, "replay", "info", "--json"]);
        assert!(
            info.status.success(),
            "{}",
            String::from_utf8_lossy(&info.stderr)
        );
        let info: serde_json::Value = serde_json::from_slice(&info.stdout).unwrap();
        assert_eq!(info["transitions"], 39, "{name}: {info}");
        assert_eq!(info["damaged"][0]["records"], 1, "{name}: {info}");
        assert_eq!(info["corrupt_tail_bytes"], 0, "{name}");

        let csv = dir.join("out.csv");
        let export = falcon(&[
            "--data-dir",
            data_dir,
            "replay",
            "export",
            "--csv",
            csv.to_str().unwrap(),
        ]);
        assert!(export.status.success());
        assert!(
            String::from_utf8_lossy(&export.stderr).contains("damaged"),
            "{name}: export says what it skipped"
        );
        let rows = std::fs::read_to_string(&csv).unwrap().lines().count();
        assert_eq!(rows, 1 + 39, "{name}");
    }
}

/// Frames of the autopilot (component 1) in a tlog.
fn autopilot_heartbeats(path: &Path) -> usize {
    let mut decoder = Decoder::default();
    decoder.push(&std::fs::read(path).unwrap());
    std::iter::from_fn(|| decoder.next_frame())
        .filter(|f| f.header.component_id == 1 && matches!(f.message, MavMessage::HEARTBEAT(_)))
        .count()
}

#[test]
fn two_starts_against_one_data_directory_leave_both_flights_tlogs_complete() {
    let dir = temp_dir("two-starts");
    let data_dir = dir.to_str().unwrap();
    for _ in 0..2 {
        let output = falcon(&[
            "--data-dir",
            data_dir,
            "collect",
            "--duration",
            "5",
            "--json",
        ]);
        assert!(
            output.status.success(),
            "{}",
            String::from_utf8_lossy(&output.stderr)
        );
    }
    let mut tlogs: Vec<PathBuf> = std::fs::read_dir(&dir)
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| p.extension().is_some_and(|x| x == "tlog"))
        .collect();
    tlogs.sort();
    assert_eq!(tlogs.len(), 2, "{tlogs:?}");
    for tlog in &tlogs {
        let name = tlog.file_name().unwrap().to_string_lossy().into_owned();
        assert!(name.starts_with("link-20"), "{name}");
        // Takeoff and 5 s of collection: well over ten seconds of 1 Hz heartbeats each.
        assert!(
            autopilot_heartbeats(tlog) >= 10,
            "{name} is not a whole flight"
        );
    }
    let info = falcon(&["--data-dir", data_dir, "replay", "info", "--json"]);
    let info: serde_json::Value = serde_json::from_slice(&info.stdout).unwrap();
    assert_eq!(info["tlogs"].as_array().unwrap().len(), 2, "{info}");
}

#[test]
fn a_data_directory_that_cannot_be_written_is_refused_before_any_work() {
    let dir = temp_dir("unwritable");
    // A directory cannot be made under a file (this holds for root too, unlike permissions).
    let file = dir.join("a-file");
    std::fs::write(&file, b"not a directory").unwrap();
    let data_dir = file.join("data");
    let data_dir = data_dir.to_str().unwrap();
    for args in [
        &["--data-dir", data_dir, "train", "--from", "nowhere.bin"][..],
        &["--data-dir", data_dir, "collect", "--duration", "1"],
        &["--data-dir", data_dir, "--connect", "sim", "check"],
    ] {
        let output = falcon(args);
        let stderr = String::from_utf8_lossy(&output.stderr);
        assert_eq!(output.status.code(), Some(2), "{args:?}: {stderr}");
        assert!(stderr.contains("cannot be written"), "{args:?}: {stderr}");
    }
}
