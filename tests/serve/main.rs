//! `serve`, the service, as systemd runs it: it flies the built-in SITL, keeps learning in
//! generations that fly only when they earned it, keeps its books across a `kill -9` and
//! a restart, and ends only when told to (SIGTERM), with exit code 0.

#[path = "../common/mod.rs"]
mod common;
mod sorties;

use std::path::Path;
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use falcon_companion::link::Decoder;
use falcon_companion::protocol::dialect::MavMessage;
use falcon_companion::service::Ledger;

/// A service process that is killed when dropped: a test that fails leaves none behind
/// (one left running grows without end, and takes a core).
struct Service(Child);

impl Drop for Service {
    fn drop(&mut self) {
        if self.0.try_wait().ok().flatten().is_none() {
            let _ = self.0.kill();
            let _ = self.0.wait();
        }
    }
}

impl std::ops::Deref for Service {
    type Target = Child;
    fn deref(&self) -> &Child {
        &self.0
    }
}

impl std::ops::DerefMut for Service {
    fn deref_mut(&mut self) -> &mut Child {
        &mut self.0
    }
}

/// The service on the built-in SITL at 20 times real time, a generation every 20 s of
/// sorties, each of 20 updates of a one-member physics model; its log in `serve.log`.
fn serve(dir: &Path) -> Service {
    Command::new(env!("CARGO_BIN_EXE_falcon-companion"))
        .args([
            "--data-dir",
            dir.to_str().unwrap(),
            "serve",
            "--speed",
            "20",
        ])
        .env("FALCON_LOG", "info")
        .env("FALCON_SERVE_GENERATION_EVERY_S", "20")
        .env("FALCON_SERVE_UPDATES", "20")
        .env("FALCON_RUN_ENSEMBLE", "1")
        .stdout(Stdio::null())
        .stderr(log_file(dir))
        .spawn()
        .map(Service)
        .unwrap()
}

/// `serve.log` in `dir`, appended to by each start of the service.
fn log_file(dir: &Path) -> std::fs::File {
    std::fs::OpenOptions::new()
        .create(true)
        .append(true)
        .open(dir.join("serve.log"))
        .unwrap()
}

fn ledger(dir: &Path) -> Ledger {
    std::fs::read(dir.join("service.json"))
        .ok()
        .and_then(|bytes| serde_json::from_slice(&bytes).ok())
        .unwrap_or_default()
}

/// The ledger once `done` holds of it; the service must not exit meanwhile.
fn wait_for(dir: &Path, service: &mut Child, what: &str, done: impl Fn(&Ledger) -> bool) -> Ledger {
    let deadline = Instant::now() + Duration::from_secs(900);
    loop {
        if let Some(status) = service.try_wait().unwrap() {
            let log = std::fs::read_to_string(dir.join("serve.log")).unwrap_or_default();
            panic!("serve exited on its own ({status}) waiting for {what}:\n{log}");
        }
        let books = ledger(dir);
        if done(&books) {
            return books;
        }
        assert!(Instant::now() < deadline, "no {what}: {books:?}");
        std::thread::sleep(Duration::from_millis(200));
    }
}

#[test]
fn the_service_learns_across_a_kill_and_a_restart_and_stops_only_when_told() {
    let scratch = common::fresh_dir("serve", "restart");
    let dir = scratch.path();
    let mut first = serve(dir);
    let before = wait_for(dir, &mut first, "a promoted second generation", |l| {
        l.generations.len() >= 2 && !l.promoted.is_empty()
    });
    first.kill().unwrap();
    first.wait().unwrap();

    let mut second = serve(dir);
    let after = wait_for(dir, &mut second, "a second sortie's generations", |l| {
        l.sorties.len() >= 2 && l.generations.len() >= before.generations.len() + 2
    });
    // The books kept what came before the kill, and go on numbering from it.
    assert_eq!(
        after.generations[..before.generations.len()],
        before.generations[..]
    );
    // World models and policies share one count, with nothing skipped.
    let mut numbers: Vec<u32> = after.generations.iter().map(|g| g.number).collect();
    numbers.extend(after.policies.iter().map(|p| p.number));
    numbers.sort_unstable();
    assert!(numbers.windows(2).all(|w| w[1] == w[0] + 1), "{numbers:?}");
    // The first generation had nothing to beat; every later one carried on from the one
    // flying, after the restart too, and was judged against it on the same windows.
    assert_eq!(after.generations[0].from_update, 0);
    for g in &after.generations[1..] {
        assert!(g.from_update > 0 && g.incumbent.is_some(), "{g:?}");
    }
    // The flying model's checkpoint and the newest are kept (older ones are pruned).
    let flying = after
        .flying(falcon_companion::model::ModelKind::Physics)
        .unwrap();
    assert!(flying.checkpoint.exists(), "{flying:?}");
    assert!(after.generations.last().unwrap().checkpoint.exists());
    // Both sorties' flight is in the replay, and trained on; the model flying predicted
    // the newest one, 15 steps ahead, to within what a trained model does here.
    assert!(after.sorties.iter().all(|s| s.transitions > 0), "{after:?}");
    let predicted = after.sorties.last().unwrap().prediction.unwrap();
    assert!(
        predicted.position_m < 0.1 && predicted.generation >= 1,
        "{predicted:?}"
    );
    let last = after.generations.last().unwrap();
    assert!(last.trained_on > before.generations.last().unwrap().trained_on);

    // SIGTERM: the vehicle handed back, the books written, exit code 0.
    let terminated = Command::new("kill")
        .args(["-TERM", &second.id().to_string()])
        .status()
        .unwrap();
    assert!(terminated.success());
    let deadline = Instant::now() + Duration::from_secs(120);
    let status = loop {
        if let Some(status) = second.try_wait().unwrap() {
            break status;
        }
        assert!(Instant::now() < deadline, "serve did not stop on SIGTERM");
        std::thread::sleep(Duration::from_millis(100));
    };
    assert!(status.success(), "{status}");

    // The ground station heard the verdicts and the figures (the tlogs keep what was said).
    let (mut verdicts, mut err15) = (0, 0);
    for entry in std::fs::read_dir(dir).unwrap() {
        let path = entry.unwrap().path();
        if path.extension().is_none_or(|e| e != "tlog") {
            continue;
        }
        let mut decoder = Decoder::default();
        decoder.push(&std::fs::read(&path).unwrap());
        while let Some(frame) = decoder.next_frame() {
            match frame.message {
                MavMessage::STATUSTEXT(t)
                    if t.text.to_str().unwrap().starts_with("falcon: gen ") =>
                {
                    verdicts += 1
                }
                MavMessage::NAMED_VALUE_FLOAT(v) if v.name.to_str().unwrap() == "err15" => {
                    err15 += 1
                }
                _ => {}
            }
        }
    }
    assert!(
        verdicts >= 2 && err15 >= 2,
        "{verdicts} verdicts, {err15} err15"
    );

    let output = Command::new(env!("CARGO_BIN_EXE_falcon-companion"))
        .args(["--data-dir", dir.to_str().unwrap(), "status", "--json"])
        .env("FALCON_LOG", "warn")
        .output()
        .unwrap();
    let status = common::json_of(&output);
    assert!(status["sorties"].as_array().unwrap().len() >= 2, "{status}");
    assert!(status["generations"].as_array().unwrap().len() >= 4);
    assert!(status["promoted"]["physics"].as_u64().is_some(), "{status}");
    assert!(status["storage"]["replay_bytes"].as_u64().unwrap() > 0);
    assert!(status["storage"]["replay_budget_bytes"].as_u64().unwrap() > 0);
    // What the link heard and refused, summed over the connections that ended cleanly.
    assert!(
        status["counts"]["connections"].as_u64().unwrap() >= 1,
        "{status}"
    );
    assert!(status["counts"]["link"]["frames_in"].as_u64().unwrap() > 0);
    assert_eq!(
        status["counts"]["link"]["unsigned_dropped"].as_u64(),
        Some(0)
    );
}

#[test]
fn status_where_the_service_never_ran_says_how_to_start_it() {
    let scratch = common::fresh_dir("serve", "no-service");
    let output = Command::new(env!("CARGO_BIN_EXE_falcon-companion"))
        .args(["--data-dir", scratch.path().to_str().unwrap(), "status"])
        .output()
        .unwrap();
    assert_eq!(output.status.code(), Some(2));
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert!(stderr.contains("falcon-companion serve"), "{stderr}");
}

fn tlogs(dir: &Path) -> Vec<std::path::PathBuf> {
    let mut tlogs: Vec<_> = std::fs::read_dir(dir)
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| p.extension().is_some_and(|e| e == "tlog"))
        .collect();
    tlogs.sort();
    tlogs
}

/// The newest tlog in `dir` but those in `before`: when this daemon said it stands by for
/// a hand-over and the vehicle's newest clock (ms), and what it sent that takes a vehicle.
fn standing_by(dir: &Path, before: &[std::path::PathBuf]) -> (Option<u32>, u32, Vec<String>) {
    use falcon_companion::protocol::dialect::MavCmd;
    let newest = tlogs(dir).into_iter().rev().find(|t| !before.contains(t));
    let Some(newest) = newest else {
        return (None, 0, Vec::new());
    };
    let mut decoder = Decoder::default();
    decoder.push(&std::fs::read(newest).unwrap());
    let (mut ready_ms, mut clock_ms, mut takings) = (None, 0, Vec::new());
    let ours = falcon_companion::protocol::COMPANION_COMPONENT_ID;
    while let Some(frame) = decoder.next_frame() {
        match frame.message {
            MavMessage::ATTITUDE_QUATERNION(a) => clock_ms = clock_ms.max(a.time_boot_ms),
            MavMessage::STATUSTEXT(t)
                if frame.header.component_id == ours
                    && t.text.to_str().unwrap().starts_with("falcon: ready") =>
            {
                ready_ms.get_or_insert(clock_ms);
            }
            MavMessage::COMMAND_LONG(c)
                if frame.header.component_id == ours
                    && matches!(
                        c.command,
                        MavCmd::MAV_CMD_COMPONENT_ARM_DISARM
                            | MavCmd::MAV_CMD_NAV_TAKEOFF
                            | MavCmd::MAV_CMD_DO_SET_MODE
                    ) =>
            {
                takings.push(format!("{:?}", c.command));
            }
            _ => {}
        }
    }
    (ready_ms, clock_ms, takings)
}

#[test]
fn restarted_where_it_flew_the_service_takes_a_real_vehicle_only_when_handed_it() {
    let scratch = common::fresh_dir("serve", "real-link");
    let dir = scratch.path();
    let sim = common::spawn_sim_process("4", &[]);
    let address = format!("udpout:127.0.0.1:{}", sim.port);
    let start = || {
        Command::new(env!("CARGO_BIN_EXE_falcon-companion"))
            .args(["--data-dir", dir.to_str().unwrap(), "--connect", &address])
            .arg("serve")
            .env("FALCON_LOG", "warn")
            // Told to take the vehicle itself: only the restart rule can keep it from it.
            .env("FALCON_FLIGHT_ENGAGE", "auto")
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .spawn()
            .map(Service)
            .unwrap()
    };
    let mut first = start();
    wait_for(dir, &mut first, "a first sortie", |l| {
        l.sorties.first().is_some_and(|s| s.transitions > 40)
    });
    first.kill().unwrap();
    first.wait().unwrap();
    let (_, _, took) = standing_by(dir, &[]);
    assert!(
        took.iter().any(|t| t == "MAV_CMD_COMPONENT_ARM_DISARM"),
        "the first start took the vehicle itself: {took:?}"
    );

    // Restarted: it stands by, and ten vehicle seconds later has still taken nothing.
    let first_tlogs = tlogs(dir);
    let mut second = start();
    let deadline = Instant::now() + Duration::from_secs(300);
    loop {
        assert!(second.try_wait().unwrap().is_none(), "serve exited");
        let (ready_ms, clock_ms, took) = standing_by(dir, &first_tlogs);
        assert_eq!(took, Vec::<String>::new(), "the restart took the vehicle");
        if ready_ms.is_some_and(|ready| clock_ms >= ready + 10_000) {
            break;
        }
        assert!(Instant::now() < deadline, "no ten seconds of standing by");
        std::thread::sleep(Duration::from_millis(200));
    }
    second.kill().unwrap();
    second.wait().unwrap();
}
