//! systemd's notify protocol (`Type=notify`): READY once the link is up, STATUS lines for
//! `systemctl status`, and WATCHDOG pings while the flight loop turns, so a loop that
//! stalls gets the service restarted. A no-op outside systemd (no `$NOTIFY_SOCKET`).

use std::os::unix::net::{SocketAddr, UnixDatagram};
use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::Duration;

/// A handle on the notify socket; cheap to clone.
#[derive(Debug, Clone)]
pub struct Notifier {
    socket: Option<Arc<(UnixDatagram, SocketAddr)>>,
}

impl Notifier {
    /// From `$NOTIFY_SOCKET` (a path, or `@name` in the abstract namespace).
    pub fn from_env() -> Self {
        let socket = std::env::var("NOTIFY_SOCKET").ok().and_then(|path| {
            let address = match path.strip_prefix('@') {
                #[cfg(target_os = "linux")]
                Some(name) => {
                    use std::os::linux::net::SocketAddrExt;
                    SocketAddr::from_abstract_name(name.as_bytes()).ok()?
                }
                #[cfg(not(target_os = "linux"))]
                Some(_) => return None,
                None => SocketAddr::from_pathname(&path).ok()?,
            };
            let socket = UnixDatagram::unbound().ok()?;
            Some(Arc::new((socket, address)))
        });
        Self { socket }
    }

    fn send(&self, message: &str) {
        if let Some(socket) = &self.socket
            && let Err(error) = socket.0.send_to_addr(message.as_bytes(), &socket.1)
        {
            tracing::warn!(%error, "cannot tell systemd: {message}");
        }
    }

    pub fn ready(&self, status: &str) {
        self.send(&format!("READY=1\nSTATUS={status}"));
    }

    pub fn status(&self, status: &str) {
        self.send(&format!("STATUS={status}"));
    }

    pub fn stopping(&self) {
        self.send("STOPPING=1");
    }

    /// Pings the watchdog at half its interval (`$WATCHDOG_USEC`) for as long as `turns`
    /// keeps going up between pings; a loop that stops turning stops the pings. The task
    /// is `shutdown`'s and ends with it.
    pub(super) fn watch(&self, turns: Arc<AtomicU64>, shutdown: &super::Shutdown) {
        let Some(interval) = std::env::var("WATCHDOG_USEC")
            .ok()
            .and_then(|v| v.parse::<u64>().ok())
            .map(|us| Duration::from_micros(us / 2))
        else {
            return;
        };
        let notifier = self.clone();
        let token = shutdown.token.clone();
        shutdown.tasks.spawn(async move {
            let mut last = turns.load(Ordering::Relaxed);
            loop {
                tokio::select! {
                    () = tokio::time::sleep(interval) => {}
                    () = token.cancelled() => return,
                }
                let now = turns.load(Ordering::Relaxed);
                if now != last {
                    notifier.send("WATCHDOG=1");
                } else {
                    tracing::error!(
                        "the flight loop has not turned for {interval:?}; not pinging the watchdog"
                    );
                }
                last = now;
            }
        });
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn messages_reach_the_socket_systemd_would_listen_on() {
        let dir = std::env::temp_dir().join(format!("falcon-notify-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("notify.sock");
        let listener = UnixDatagram::bind(&path).unwrap();
        let notifier = Notifier {
            socket: Some(Arc::new((
                UnixDatagram::unbound().unwrap(),
                SocketAddr::from_pathname(&path).unwrap(),
            ))),
        };
        notifier.ready("connected");
        let mut buffer = [0u8; 256];
        let n = listener.recv(&mut buffer).unwrap();
        assert_eq!(&buffer[..n], b"READY=1\nSTATUS=connected");
        notifier.status("training");
        let n = listener.recv(&mut buffer).unwrap();
        assert_eq!(&buffer[..n], b"STATUS=training");
        std::fs::remove_dir_all(&dir).unwrap();
        // Outside systemd it does nothing, and says nothing.
        Notifier { socket: None }.ready("ignored");
    }
}
