//! Restarts of `run`, as systemd's `Restart=on-failure` or a reboot would make them: a
//! daemon killed mid-run resumes its ground-side work from the data directory, never takes
//! the vehicle again by itself, and a finished run is not redone.

mod common;

use std::path::{Path, PathBuf};
use std::process::{Command, Output, Stdio};
use std::time::{Duration, Instant};

use falcon_companion::link::Decoder;
use falcon_companion::protocol::dialect::{MavCmd, MavMessage};

const OUR_COMPONENT: u8 = falcon_companion::protocol::COMPANION_COMPONENT_ID;

fn temp_dir(name: &str) -> common::Scratch {
    common::fresh_dir("restart", name)
}

/// The daemon on `address`, told to take the vehicle itself (`engage = "auto"`), so that
/// only the restart rule can keep it from doing so again.
fn daemon(dir: &Path, address: &str, json: bool) -> Command {
    let mut command = Command::new(env!("CARGO_BIN_EXE_falcon-companion"));
    command
        .args(["--data-dir", dir.to_str().unwrap(), "--connect", address])
        .args(["run", "--fill", "10", "--updates", "40"])
        .args(["--checkpoint-every", "10", "--models", "physics"])
        .env("FALCON_LOG", "warn")
        // The policy has its own test; here only the world models train.
        .env("FALCON_POLICY_UPDATES", "0")
        // The scripted changes of the vehicle have their own test (eval --adapt).
        .env("FALCON_RUN_ADAPT_SEEDS", "0")
        .env("FALCON_FLIGHT_ENGAGE", "auto");
    if json {
        command.arg("--json");
    }
    command
}

fn tlogs(dir: &Path) -> Vec<PathBuf> {
    let mut found: Vec<PathBuf> = std::fs::read_dir(dir)
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| p.extension().is_some_and(|e| e == "tlog"))
        .collect();
    found.sort();
    found
}

/// What this daemon sent as itself that takes a vehicle: arming, a takeoff, a mode change
/// (it sends modes only as MAV_CMD_DO_SET_MODE).
fn takings(tlog: &Path) -> Vec<String> {
    let mut decoder = Decoder::default();
    decoder.push(&std::fs::read(tlog).unwrap());
    std::iter::from_fn(|| decoder.next_frame())
        .filter(|f| f.header.component_id == OUR_COMPONENT)
        .filter_map(|f| match f.message {
            MavMessage::COMMAND_LONG(c)
                if matches!(
                    c.command,
                    MavCmd::MAV_CMD_COMPONENT_ARM_DISARM
                        | MavCmd::MAV_CMD_NAV_TAKEOFF
                        | MavCmd::MAV_CMD_DO_SET_MODE
                ) =>
            {
                Some(format!("{:?}", c.command))
            }
            _ => None,
        })
        .collect()
}

fn phase(dir: &Path) -> String {
    let state: serde_json::Value =
        serde_json::from_slice(&std::fs::read(dir.join("run.json")).unwrap()).unwrap();
    state["phase"].as_str().unwrap().to_owned()
}

fn json(output: &Output) -> serde_json::Value {
    assert!(
        output.status.success(),
        "{}",
        String::from_utf8_lossy(&output.stderr)
    );
    serde_json::from_slice(&output.stdout).unwrap()
}

#[test]
fn a_run_killed_mid_training_resumes_from_its_checkpoint_without_taking_the_vehicle_and_is_not_redone()
 {
    let dir = temp_dir("resume");
    let sim = common::spawn_sim_process("4", &[]);
    let address = format!("udpout:127.0.0.1:{}", sim.port);

    // The first start flies, fills, trains, and is killed once it has a checkpoint.
    let mut first = daemon(&dir, &address, true)
        .stdout(Stdio::null())
        .spawn()
        .unwrap();
    let models = dir.join("models");
    let deadline = Instant::now() + Duration::from_secs(300);
    let checkpointed = || {
        std::fs::read_dir(&models).is_ok_and(|entries| {
            entries
                .filter_map(Result::ok)
                .any(|e| e.file_name().to_string_lossy().starts_with("physics-u"))
        })
    };
    while !checkpointed() {
        assert!(Instant::now() < deadline, "no checkpoint within 300 s");
        assert!(first.try_wait().unwrap().is_none(), "the first start ended");
        std::thread::sleep(Duration::from_millis(20));
    }
    first.kill().unwrap();
    first.wait().unwrap();
    assert_eq!(phase(&dir), "flying");
    let first_tlog = tlogs(&dir).pop().unwrap();
    assert!(
        takings(&first_tlog)
            .iter()
            .any(|t| t == "MAV_CMD_COMPONENT_ARM_DISARM"),
        "the first start took the vehicle itself (engage = auto)"
    );

    // The restart trains on from the checkpoint, on what the first start recorded, and
    // never takes the vehicle: arming, takeoff and mode changes are the pilot's now.
    let output = daemon(&dir, &address, true).output().unwrap();
    let report = json(&output);
    assert_eq!(report["resumed"], "flying");
    let training = &report["training"][0];
    assert!(
        training["from_update"].as_u64().unwrap() >= 10,
        "carried on from the checkpoint: {training}"
    );
    assert_eq!(training["updates"], 40);
    assert!(
        training["transitions"].as_u64().unwrap() >= 190,
        "trained on the first start's recording: {training}"
    );
    assert!(report["eval"][0]["id"].is_object(), "{report}");
    let second_tlog = tlogs(&dir).pop().unwrap();
    assert_ne!(second_tlog, first_tlog, "each start keeps its own tlog");
    assert_eq!(takings(&second_tlog), Vec::<String>::new());
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert!(stderr.contains("resumed after a restart"), "{stderr}");
    assert_eq!(phase(&dir), "done");

    // A third start does not fly or train again: it shows the finished run's report.
    let output = daemon(&dir, &address, true).output().unwrap();
    assert_eq!(json(&output), report);
    // Under systemd it says READY before it stops: a Type=notify service that exits
    // before READY has failed, and Restart=on-failure would start it again and again.
    let socket_path = dir.join("notify.sock");
    let socket = std::os::unix::net::UnixDatagram::bind(&socket_path).unwrap();
    socket.set_nonblocking(true).unwrap();
    let output = daemon(&dir, &address, false)
        .env("NOTIFY_SOCKET", &socket_path)
        .output()
        .unwrap();
    let said = String::from_utf8_lossy(&output.stdout);
    assert!(output.status.success(), "{said}");
    assert!(
        said.contains("finished") && said.contains("run --new"),
        "{said}"
    );
    let mut buffer = [0u8; 512];
    let heard: Vec<String> = std::iter::from_fn(|| {
        let n = socket.recv(&mut buffer).ok()?;
        Some(String::from_utf8_lossy(&buffer[..n]).into_owned())
    })
    .collect();
    assert!(heard[0].starts_with("READY=1"), "{heard:?}");
    assert_eq!(heard.last().unwrap(), "STOPPING=1");
    assert_eq!(
        tlogs(&dir).len(),
        2,
        "the finished run did not connect again"
    );

    drop(sim);
}
