//! `serve`, the service, as systemd runs it: it flies the built-in SITL, keeps learning in
//! generations that fly only when they earned it, keeps its books across a `kill -9` and
//! a restart, and ends only when told to (SIGTERM), with exit code 0.

mod common;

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

/// What the service says in `status --json`.
fn status_of(dir: &Path) -> (serde_json::Value, String) {
    let run = |json: bool| {
        let mut command = Command::new(env!("CARGO_BIN_EXE_falcon-companion"));
        command.args(["--data-dir", dir.to_str().unwrap(), "status"]);
        if json {
            command.arg("--json");
        }
        command.env("FALCON_LOG", "warn").output().unwrap()
    };
    let text = String::from_utf8_lossy(&run(false).stdout).into_owned();
    (common::json_of(&run(true)), text)
}

/// A recording gone wrong while the service was down, as a mixed-up axis convention
/// would make it: two copies of the first sortie appended to the replay as the pilot's
/// flight, the rate setpoints' signs flipped where the trainer sees them and true in the
/// held-out share (what a generation is judged on). Returns the newest generation before
/// it: every later one trains on it.
fn poison(dir: &Path, books: &Ledger) -> u32 {
    use falcon_companion::replay::compaction::held_out;
    use falcon_companion::replay::{Source, store};
    let (mut writer, loaded) = store::ReplayWriter::open(&dir.join(store::REPLAY_FILE)).unwrap();
    let first = &books.sorties[0];
    let flown: Vec<_> = loaded
        .transitions
        .iter()
        .filter(|t| t.source != Source::Pilot && t.time_s >= first.started_s)
        .take(first.transitions)
        .collect();
    for copy in 0..2 {
        for t in &flown {
            let mut wrong = **t;
            wrong.segment = loaded.next_segment() + copy;
            wrong.source = Source::Pilot;
            if !held_out(&wrong) {
                for rate in &mut wrong.action[..3] {
                    *rate = -*rate;
                }
            }
            writer.append(&wrong).unwrap();
        }
    }
    writer.flush().unwrap();
    books
        .generations
        .iter()
        .map(|g| g.number)
        .max()
        .unwrap_or(0)
}

/// The service as the README installs it, against PX4's SITL over UDP: a pilot lends it
/// the vehicle for 40 s of every minute (Offboard on the transmitter, then Position, and
/// a climb back where it was handed back low), and it is killed (-9) in its second
/// sortie and started again, with a poisoned recording ([`poison`]) in its replay. The
/// first sortie holds a held-out block (80-100 s), so a first generation can be judged,
/// and can predict it, before the second. Each sortie flies what
/// `serve.task = "auto"` chooses: chirps until a policy is promoted, then the policy, with
/// every fourth sortie chirping.
#[test]
fn five_sorties_over_udp_across_a_kill_fly_the_promoted_policy_and_are_predicted_live() {
    let scratch = common::fresh_dir("serve", "sorties");
    let dir = scratch.path();
    let pilot = dir.join("pilot.toml");
    std::fs::write(
        &pilot,
        "[pilot]\ntakeoff_at_s = 2.0\ntakeoff_m = 15.0\noffboard_at_s = 70.0\n\
         release_at_s = 110.0\nhandover_every_s = 60.0\n",
    )
    .unwrap();
    let sim = common::spawn_sim_process("5", &["--faults", pilot.to_str().unwrap()]);
    let address = format!("udpout:127.0.0.1:{}", sim.port);
    let start = || {
        Command::new(env!("CARGO_BIN_EXE_falcon-companion"))
            .args(["--data-dir", dir.to_str().unwrap(), "--connect", &address])
            .arg("serve")
            .env("FALCON_LOG", "info")
            .env("FALCON_SERVE_GENERATION_EVERY_S", "10")
            .env("FALCON_SERVE_UPDATES", "100")
            .env("FALCON_SERVE_POLICY_UPDATES", "150")
            // A first policy flies from 300 updates.
            .env("FALCON_POLICY_UPDATES", "600")
            .env("FALCON_RUN_ENSEMBLE", "1")
            .env("FALCON_POLICY_BATCH", "32")
            .stdout(Stdio::null())
            .stderr(log_file(dir))
            .spawn()
            .map(Service)
            .unwrap()
    };
    let mut first = start();
    // Killed a second into its second sortie (the books are a poll behind the flight, so
    // the kill may come later, never sooner).
    let before = wait_for(dir, &mut first, "two sorties and a promoted policy", |l| {
        l.sorties.len() >= 2 && l.sorties[1].transitions > 20 && l.policy.is_some()
    });
    first.kill().unwrap();
    first.wait().unwrap();
    let poisoned = poison(dir, &before);

    let mut second = start();
    let after = wait_for(
        dir,
        &mut second,
        "a fifth sortie flown and predicted",
        |l| l.sorties.len() >= 6 && l.sorties[4].prediction.is_some(),
    );
    second.kill().unwrap();
    second.wait().unwrap();
    let log = std::fs::read_to_string(dir.join("serve.log")).unwrap();

    // What trained on the poisoned flight first predicted the held-out flight worse, and
    // the one flying before it flew on.
    let trained_on_poison = after
        .generations
        .iter()
        .find(|g| g.number > poisoned && g.model == falcon_companion::model::ModelKind::Physics)
        .expect("a generation trained on the poisoned flight");
    assert!(
        !trained_on_poison.verdict.promoted(),
        "{trained_on_poison:?}"
    );

    // Every sortie's flight is in the replay, numbered in order across the kill (which
    // cut one short).
    let sorties = &after.sorties[..5];
    for (n, sortie) in sorties.iter().enumerate() {
        assert_eq!(sortie.number, n as u32 + 1);
        assert!(sortie.transitions > 20, "{sortie:?}");
    }
    // The generations rose across the kill, the world models' and the policy's alike.
    let numbers: Vec<u32> = after.generations.iter().map(|g| g.number).collect();
    assert!(numbers.windows(2).all(|w| w[1] > w[0]), "{numbers:?}");
    assert!(after.generations.len() > before.generations.len());
    assert!(after.policies.len() > before.policies.len());
    // The first sortie chirped (no policy yet); the fifth flew a promoted policy, and the
    // flight said so at its hand-over.
    assert_eq!(sorties[0].policy, None, "{:?}", sorties[0]);
    let flown = sorties[4].policy.expect("the fifth sortie flew the policy");
    assert!(sorties[4].policy_s > 5.0, "{:?}", sorties[4]);
    let promoted = after.policies.iter().find(|p| p.number == flown).unwrap();
    assert!(promoted.verdict.promoted(), "{promoted:?}");
    assert!(log.contains("sortie 5: policy gen"), "{log}");
    assert!(log.contains("sortie 1: excitation"), "{log}");

    // `status` prints the live 15-step error of each sortie, the first's (predicted by the
    // first generation) and the fifth's (the policy's flight) alike: the flying model's on
    // flight it never trained on, within what a trained model reaches here (the SITL's
    // position noise is 0.01 m; an untrained one is off by metres).
    let (status, text) = status_of(dir);
    for n in [0, 4] {
        let error = status["sorties"][n]["prediction"]["position_m"].as_f64();
        assert!(
            error.is_some_and(|e| e < 0.05),
            "sortie {}: {error:?}",
            n + 1
        );
        assert!(text.contains(&format!("sortie {:>3}:", n + 1)), "{text}");
    }
    assert!(text.contains("15-step error"), "{text}");
    assert_eq!(status["policy"].as_u64(), after.policy.map(u64::from));
    assert!(text.contains("flying: the policy of generation"), "{text}");
}
