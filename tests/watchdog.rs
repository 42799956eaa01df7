//! systemd's view of `run`: READY once the link is up, watchdog pings while flying and on
//! after the hand-back, STATUS lines for each phase, STOPPING at the end. (That a stalled
//! loop stops the pings, and names itself, is app::notify's unit test: a stall cannot be
//! provoked from outside without a hook in the daemon.)

use std::os::unix::net::UnixDatagram;
use std::process::Command;
use std::time::Duration;

#[test]
fn systemd_hears_ready_then_pings_before_and_after_the_hand_back_then_stopping() {
    let dir = std::env::temp_dir().join(format!("falcon-watchdog-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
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
    std::fs::remove_dir_all(&dir).unwrap();
}
