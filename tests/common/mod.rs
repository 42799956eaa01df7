//! Helpers shared by the integration tests.

use falcon_companion::link::transport::Transport;
use falcon_companion::sim::endpoint::server::{Pacing, ServeOptions, ServeSummary, serve};
use falcon_companion::sim::endpoint::{Sitl, SitlConfig};

/// A running SITL on a socket.
#[allow(dead_code)] // each test crate uses the helpers it needs
pub struct Served {
    pub port: u16,
    /// Send to stop it.
    pub stop: tokio::sync::oneshot::Sender<()>,
    pub task: tokio::task::JoinHandle<ServeSummary>,
}

/// Serves a default PX4 SITL on `listen` (port 0 picks one) at `speed` x real time.
#[allow(dead_code)]
pub async fn serve_sitl(listen: &str, speed: f64) -> Served {
    let transport = Transport::open(&listen.parse().unwrap()).await.unwrap();
    let port = transport.local_addr().unwrap().port();
    let (stop, stopped) = tokio::sync::oneshot::channel::<()>();
    let options = ServeOptions {
        pacing: Pacing::RealTime { speed },
        record: None,
        duration_s: None,
        seed: 0,
        truth: None,
    };
    let sitl = Sitl::new(SitlConfig::default()).unwrap();
    let task = tokio::spawn(async move {
        serve(sitl, transport, options, async {
            // Dropping the sender stops it too.
            let _stopped_or_dropped = stopped.await;
        })
        .await
        .unwrap()
    });
    Served { port, stop, task }
}

/// `falcon-companion sim` in a process of its own on a free UDP port at `speed` x real
/// time; returns it and the port (read from its first line, so it is listening).
#[allow(dead_code)]
pub fn spawn_sim_process(speed: &str) -> (std::process::Child, String) {
    use std::io::BufRead;
    let mut sim = std::process::Command::new(env!("CARGO_BIN_EXE_falcon-companion"))
        .args(["sim", "--listen", "udpin:127.0.0.1:0", "--speed", speed])
        .env("FALCON_LOG", "warn")
        .stdout(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    let mut line = String::new();
    std::io::BufReader::new(sim.stdout.take().unwrap())
        .read_line(&mut line)
        .unwrap();
    let port = line
        .split("listening on ")
        .nth(1)
        .and_then(|rest| rest.split_whitespace().next())
        .and_then(|shown| shown.rsplit(':').next())
        .unwrap_or_else(|| panic!("no port in {line:?}"))
        .to_owned();
    (sim, port)
}
