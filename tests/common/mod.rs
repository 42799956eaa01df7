//! Helpers shared by the integration tests.

use falcon_companion::link::transport::Transport;
use falcon_companion::sim::endpoint::server::{Pacing, ServeOptions, ServeSummary, serve};
use falcon_companion::sim::endpoint::{Sitl, SitlConfig};

/// A running SITL on a socket.
pub struct Served {
    pub port: u16,
    /// Send to stop it.
    pub stop: tokio::sync::oneshot::Sender<()>,
    pub task: tokio::task::JoinHandle<ServeSummary>,
}

/// Serves a default PX4 SITL on `listen` (port 0 picks one) at `speed` x real time.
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
