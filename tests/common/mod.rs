//! Helpers shared by the integration tests.

use falcon_companion::link::transport::Transport;
use falcon_companion::link::{Link, LinkConfig};
use falcon_companion::sim::endpoint::server::{
    Pacing, ServeOptions, ServeSummary, in_process, serve,
};
use falcon_companion::sim::endpoint::{Sitl, SitlConfig};

#[allow(dead_code)] // each test crate uses the helpers it needs
#[path = "../../src/scratch.rs"]
mod scratch;
#[allow(unused_imports)]
pub use scratch::Scratch;

/// A fresh, empty directory for one test, `falcon-{suite}-{name}-*` in the temp dir,
/// removed when the test passes ([`Scratch`]).
#[allow(dead_code)]
pub fn fresh_dir(suite: &str, name: &str) -> Scratch {
    Scratch::new(&format!("falcon-{suite}-{name}-"))
}

/// The one JSON object a command that succeeded printed on stdout.
#[allow(dead_code)]
pub fn json_of(output: &std::process::Output) -> serde_json::Value {
    assert!(
        output.status.success(),
        "{}",
        String::from_utf8_lossy(&output.stderr)
    );
    serde_json::from_str(String::from_utf8_lossy(&output.stdout).trim())
        .expect("one JSON object on stdout")
}

/// The daemon's link to `sitl` started in this process, in lockstep (as `--connect sim`).
#[allow(dead_code)]
pub fn in_process_link(config: LinkConfig, sitl: SitlConfig) -> Link {
    let seed = sitl.sim.seed;
    let (link, _task) = in_process(Sitl::new(sitl).unwrap(), None, seed)
        .link(config)
        .unwrap();
    link
}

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
        signing_key: None,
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

/// `falcon-companion sim` in a process of its own, killed when dropped (so a failed test
/// leaves no SITL behind holding the test's output open).
#[allow(dead_code)]
pub struct SimProcess {
    pub child: std::process::Child,
    pub port: String,
    /// The rest of its stdout (the closing summary), kept open so it can print it.
    pub stdout: std::io::BufReader<std::process::ChildStdout>,
}

impl Drop for SimProcess {
    fn drop(&mut self) {
        // Already ended, in a test that stopped it itself: nothing to do.
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

/// `falcon-companion sim` on a free UDP port at `speed` x real time with `extra` flags;
/// returns once it listens (its first line names the port).
#[allow(dead_code)]
pub fn spawn_sim_process(speed: &str, extra: &[&str]) -> SimProcess {
    use std::io::BufRead;
    let mut child = std::process::Command::new(env!("CARGO_BIN_EXE_falcon-companion"))
        .args(["sim", "--listen", "udpin:127.0.0.1:0", "--speed", speed])
        .args(extra)
        .env("FALCON_LOG", "warn")
        .stdout(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    let mut stdout = std::io::BufReader::new(child.stdout.take().unwrap());
    let mut line = String::new();
    stdout.read_line(&mut line).unwrap();
    let port = line
        .split("listening on ")
        .nth(1)
        .and_then(|rest| rest.split_whitespace().next())
        .and_then(|shown| shown.rsplit(':').next())
        .unwrap_or_else(|| panic!("no port in {line:?}"))
        .to_owned();
    SimProcess {
        child,
        port,
        stdout,
    }
}

/// Flies `options` against `sitl` started in this process, recording into `dir` (its
/// replay and `link.tlog`); with `guid_options`, ArduCopter's GUID_OPTIONS is set to 8
/// first, as the firmware parameter file sets it.
#[allow(dead_code)]
pub async fn fly_in_process(
    dir: &std::path::Path,
    sitl: SitlConfig,
    options: &falcon_companion::flight::FlightOptions,
    guid_options: bool,
) -> falcon_companion::flight::FlightSummary {
    use falcon_companion::autopilot::session::Session;
    use falcon_companion::replay::recorder::Recorder;
    use falcon_companion::replay::store::ReplayWriter;
    let mut config = LinkConfig::new(falcon_companion::link::Address::Sim);
    config.tlog = Some(dir.join("link.tlog"));
    let mut session = Session::new(in_process_link(config, sitl));
    if guid_options {
        session
            .identify(std::time::Duration::from_secs(10))
            .await
            .unwrap();
        session
            .set_param(
                "GUID_OPTIONS",
                8.0,
                falcon_companion::protocol::dialect::MavParamType::MAV_PARAM_TYPE_INT32,
            )
            .await
            .unwrap();
    }
    let (writer, _) = ReplayWriter::open(&dir.join("replay.bin")).unwrap();
    let mut recorder = Recorder::new(writer, 0);
    let stop = tokio_util::sync::CancellationToken::new();
    falcon_companion::flight::fly(&mut session, &mut recorder, options, &[], &stop)
        .await
        .unwrap()
}
