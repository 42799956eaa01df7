//! The must-show: five sorties over UDP, across a kill -9, with a poisoned recording, a promoted policy flying the fifth, and every sortie predicted live.

use super::*;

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
