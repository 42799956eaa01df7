//! systemd's notify protocol (`Type=notify`): READY once the link is up, STATUS lines for
//! `systemctl status`, and WATCHDOG pings while every watched loop turns (the flight loop,
//! each trainer, the evaluation, the link's reader), so a loop that stalls gets the service
//! restarted. A no-op outside systemd (no `$NOTIFY_SOCKET`).

use std::collections::HashMap;
use std::os::unix::net::{SocketAddr, UnixDatagram};
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Mutex, Weak};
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
            // Sent from async tasks: a listener that does not read drops a message (with a
            // warning) instead of blocking a runtime thread.
            socket.set_nonblocking(true).ok()?;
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

    /// Pings the watchdog at half its interval (`$WATCHDOG_USEC`) for as long as every loop
    /// `liveness` watches keeps turning: in every phase (waiting, flying, handed back,
    /// training, evaluating), since a phase without a watched loop stalls nothing. A loop
    /// that stops turning stops the pings, and is named in the log. The task runs on
    /// `tasks` and ends when `token` is cancelled.
    pub fn watch(
        &self,
        liveness: Liveness,
        token: &tokio_util::sync::CancellationToken,
        tasks: &tokio_util::task::TaskTracker,
    ) {
        let Some(interval) = std::env::var("WATCHDOG_USEC")
            .ok()
            .and_then(|v| v.parse::<u64>().ok())
            .map(|us| Duration::from_micros(us / 2))
        else {
            return;
        };
        let notifier = self.clone();
        let token = token.clone();
        tasks.spawn(async move {
            let mut last = HashMap::new();
            liveness.stalled(&mut last);
            loop {
                tokio::select! {
                    () = tokio::time::sleep(interval) => {}
                    () = token.cancelled() => return,
                }
                let stalled = liveness.stalled(&mut last);
                if stalled.is_empty() {
                    notifier.send("WATCHDOG=1");
                } else {
                    tracing::error!(
                        stalled = %stalled.join(", "),
                        "a loop has not turned for {interval:?}; not pinging the watchdog"
                    );
                }
            }
        });
    }
}

/// The loops the watchdog watches: each counts its turns on a shared counter. A loop that
/// has ended drops its counter and so leaves the watch by itself (the registry holds only
/// a weak reference); one that lives on past its work is [`Liveness::forget`]ten.
#[derive(Debug, Clone, Default)]
pub struct Liveness {
    loops: Arc<Mutex<Vec<Watched>>>,
}

/// A watched loop: its name and its turn counter (weakly held).
type Watched = (String, Weak<AtomicU64>);

impl Liveness {
    /// Watches the loop `name` by `turns`.
    pub fn watch(&self, name: impl Into<String>, turns: &Arc<AtomicU64>) {
        let mut loops = self.loops.lock().expect("liveness lock");
        loops.push((name.into(), Arc::downgrade(turns)));
    }

    /// Stops watching `name` (its work is done, though its counter lives on).
    pub fn forget(&self, name: &str) {
        self.loops
            .lock()
            .expect("liveness lock")
            .retain(|(n, _)| n != name);
    }

    /// The loops that have not turned since `last` (which is brought up to date); ended
    /// loops drop out.
    fn stalled(&self, last: &mut HashMap<String, u64>) -> Vec<String> {
        let mut loops = self.loops.lock().expect("liveness lock");
        loops.retain(|(_, turns)| turns.strong_count() > 0);
        let mut stalled = Vec::new();
        for (name, turns) in loops.iter() {
            let Some(turns) = turns.upgrade() else {
                continue;
            };
            let now = turns.load(Ordering::Relaxed);
            if last.insert(name.clone(), now) == Some(now) {
                stalled.push(name.clone());
            }
        }
        stalled
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn messages_reach_the_socket_systemd_would_listen_on() {
        let scratch = crate::scratch::Scratch::new("falcon-notify-");
        let dir = scratch.path();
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
        // Outside systemd it does nothing, and says nothing.
        Notifier { socket: None }.ready("ignored");
    }

    #[test]
    fn a_stalled_loop_is_named_and_an_ended_or_forgotten_one_is_not_watched() {
        let liveness = Liveness::default();
        let flight = Arc::new(AtomicU64::new(0));
        let trainer = Arc::new(AtomicU64::new(0));
        liveness.watch("flight", &flight);
        liveness.watch("train-physics", &trainer);
        let mut last = HashMap::new();
        liveness.stalled(&mut last);
        flight.fetch_add(1, Ordering::Relaxed);
        trainer.fetch_add(1, Ordering::Relaxed);
        assert!(liveness.stalled(&mut last).is_empty(), "both turned");
        flight.fetch_add(1, Ordering::Relaxed);
        assert_eq!(
            liveness.stalled(&mut last),
            vec!["train-physics"],
            "a stalled trainer"
        );
        drop(trainer);
        flight.fetch_add(1, Ordering::Relaxed);
        assert!(
            liveness.stalled(&mut last).is_empty(),
            "an ended trainer is not watched"
        );
        liveness.forget("flight");
        assert!(
            liveness.stalled(&mut last).is_empty(),
            "nor is a forgotten loop"
        );
    }
}
