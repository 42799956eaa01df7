//! systemd's view of `run`: READY once the link is up, watchdog pings while flying and on
//! after the hand-back, STATUS lines for each phase, STOPPING at the end; and a trainer
//! that stalls (a debug build's fault injection) stops the pings and is named.

mod common;

use std::io::BufRead;
use std::os::unix::net::UnixDatagram;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

#[test]
fn systemd_hears_ready_then_pings_before_and_after_the_hand_back_then_stopping() {
    let dir = common::fresh_dir("watchdog", "pings");
    let socket_path = dir.join("notify.sock");
    let socket = UnixDatagram::bind(&socket_path).unwrap();
    socket
        .set_read_timeout(Some(Duration::from_millis(200)))
        .unwrap();
    let mut daemon = Command::new(env!("CARGO_BIN_EXE_falcon-companion"))
        .args(["--data-dir", dir.join("data").to_str().unwrap()])
        .args([
            "run",
            "--fill",
            "10",
            "--updates",
            "20",
            "--models",
            "physics",
            "--json",
        ])
        .env("FALCON_LOG", "warn")
        // The policy has its own test; here only the world models train.
        .env("FALCON_POLICY_UPDATES", "0")
        // The scripted changes of the vehicle have their own test (eval --adapt).
        .env("FALCON_RUN_ADAPT_SEEDS", "0")
        .env("NOTIFY_SOCKET", &socket_path)
        // A ping every 50 ms.
        .env("WATCHDOG_USEC", "100000")
        .stdout(std::process::Stdio::null())
        .spawn()
        .unwrap();
    let mut messages = Vec::new();
    let mut buffer = [0u8; 512];
    loop {
        match socket.recv(&mut buffer) {
            Ok(n) => messages.push(String::from_utf8_lossy(&buffer[..n]).into_owned()),
            Err(_) if daemon.try_wait().unwrap().is_some() => break,
            Err(_) => {}
        }
    }
    assert!(daemon.wait().unwrap().success());
    assert!(messages[0].starts_with("READY=1"), "{messages:?}");
    let at = |text: &str| {
        messages
            .iter()
            .position(|m| m.contains(text))
            .unwrap_or_else(|| panic!("no {text:?} in {messages:?}"))
    };
    let handed_back = at("vehicle handed back");
    let evaluated = at("evaluated");
    let pings = |range: std::ops::Range<usize>| {
        messages[range]
            .iter()
            .filter(|m| *m == "WATCHDOG=1")
            .count()
    };
    assert!(
        pings(1..handed_back) > 0,
        "pinged while flying: {messages:?}"
    );
    assert!(
        pings(handed_back..messages.len()) > 0,
        "pinged after the hand-back: {messages:?}"
    );
    assert!(evaluated > handed_back, "{messages:?}");
    assert_eq!(messages.last().unwrap(), "STOPPING=1");
}

/// A trainer stuck after the fill (`FALCON_DEBUG_STALL_TRAINER`, compiled into debug
/// builds only): the pings that came while everything turned stop, and the log says
/// which loop stalled at every look until the daemon is stopped.
#[test]
fn a_stalled_trainer_stops_the_pings_and_is_named_at_every_look() {
    let dir = common::fresh_dir("watchdog", "stall");
    let socket_path = dir.join("notify.sock");
    let socket = UnixDatagram::bind(&socket_path).unwrap();
    let mut daemon = Command::new(env!("CARGO_BIN_EXE_falcon-companion"))
        .args(["--data-dir", dir.join("data").to_str().unwrap()])
        .args(["run", "--fill", "10", "--speed", "2", "--models", "physics"])
        .env("FALCON_LOG", "warn")
        // The policy has its own test; here only the world models train.
        .env("FALCON_POLICY_UPDATES", "0")
        // The scripted changes of the vehicle have their own test (eval --adapt).
        .env("FALCON_RUN_ADAPT_SEEDS", "0")
        .env("FALCON_DEBUG_STALL_TRAINER", "physics")
        .env("NOTIFY_SOCKET", &socket_path)
        // A look every 0.5 s.
        .env("WATCHDOG_USEC", "1000000")
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    // What systemd would hear and what the log says, as they come.
    let (events, heard) = std::sync::mpsc::channel();
    let stderr = std::io::BufReader::new(daemon.stderr.take().unwrap());
    let log = events.clone();
    std::thread::spawn(move || {
        for line in stderr.lines().map_while(Result::ok) {
            if log.send(Some(line)).is_err() {
                break;
            }
        }
    });
    std::thread::spawn(move || {
        let mut buffer = [0u8; 512];
        while let Ok(n) = socket.recv(&mut buffer) {
            if &buffer[..n] == b"WATCHDOG=1" && events.send(None).is_err() {
                break;
            }
        }
    });
    let deadline = Instant::now() + Duration::from_secs(120);
    let mut stalls = 0;
    let mut pinged_before = 0;
    let mut pinged_after = 0;
    // Pings counted between the second and the fourth look that found the stall: two
    // looks, half a second apart, well clear of any ping still on its way from before.
    while stalls < 4 {
        let left = deadline.saturating_duration_since(Instant::now());
        match heard
            .recv_timeout(left)
            .expect("the stalled trainer was never named")
        {
            None if stalls < 2 => pinged_before += 1,
            None => pinged_after += 1,
            Some(line) if line.contains("not pinging the watchdog") => {
                assert!(line.contains("stalled=train-physics"), "{line}");
                stalls += 1;
            }
            Some(_) => {}
        }
    }
    Command::new("kill")
        .args(["-TERM", &daemon.id().to_string()])
        .status()
        .unwrap();
    daemon.wait().unwrap();
    assert!(pinged_before > 0, "pinged while every loop turned");
    assert_eq!(pinged_after, 0, "no ping while the trainer is stalled");
}
