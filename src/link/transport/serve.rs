//! The tasks that own each transport's socket or port, one per direction, between it and
//! the `Transport`'s channels.

use std::net::SocketAddr;
use std::sync::{Arc, Mutex};
use std::time::Duration;

use tokio::io::{AsyncReadExt, AsyncWriteExt};
use tokio::net::{TcpListener, TcpStream, UdpSocket};
use tokio::sync::mpsc;

use super::{CHANNEL_CAPACITY, Chunk, Inbound, Route};

const READ_BUFFER: usize = 4096;
/// How often a reader with nothing to read still counts a turn. A watchdog reading the
/// turns must look less often (systemd's looks every WatchdogSec/2, seconds).
const READER_TICK: Duration = Duration::from_millis(100);

/// UDP: with a fixed `remote`, talk to it; without, answer everyone who has sent to us.
pub(super) fn spawn_udp(
    socket: UdpSocket,
    remote: Option<SocketAddr>,
    in_tx: Inbound,
    mut out_rx: mpsc::Receiver<Chunk>,
) {
    let socket = Arc::new(socket);
    let peers = Arc::new(Mutex::new(remote.into_iter().collect::<Vec<SocketAddr>>()));
    let (reader, reader_peers) = (socket.clone(), peers.clone());
    tokio::spawn(async move {
        let mut buffer = vec![0u8; 65_536];
        loop {
            // The reader ends with its Transport, not at the first datagram after it.
            let received = tokio::select! {
                received = reader.recv_from(&mut buffer) => received,
                () = in_tx.closed() => break,
                () = tokio::time::sleep(READER_TICK) => {
                    in_tx.turn();
                    continue;
                }
            };
            match received {
                Ok((n, from)) => {
                    if remote.is_none() {
                        let mut known = reader_peers.lock().expect("peer list lock");
                        if !known.contains(&from) {
                            tracing::info!(peer = %from, "udp peer joined");
                            known.push(from);
                        }
                    }
                    let chunk = Chunk {
                        bytes: buffer[..n].to_vec(),
                        datagram: true,
                        peer: Some(from),
                        route: Route::default(),
                    };
                    if !in_tx.deliver(chunk).await {
                        break;
                    }
                }
                // An ICMP "port unreachable" from a peer that went away: keep serving.
                Err(error) if error.kind() == std::io::ErrorKind::ConnectionRefused => continue,
                Err(error) => {
                    tracing::error!(%error, "udp receive failed");
                    break;
                }
            }
        }
    });
    tokio::spawn(async move {
        while let Some(Chunk { bytes, route, .. }) = out_rx.recv().await {
            let targets = peers.lock().expect("peer list lock").clone();
            for peer in targets.into_iter().filter(|p| route.includes(p)) {
                if let Err(error) = socket.send_to(&bytes, peer).await {
                    tracing::debug!(%peer, %error, "udp send failed");
                }
            }
        }
    });
}

/// TCP server: one client at a time; a new client replaces the old one. Bytes sent while
/// no client is connected, or faster than the client reads, are dropped.
pub(super) async fn serve_tcp_clients(
    listener: TcpListener,
    in_tx: Inbound,
    mut out_rx: mpsc::Receiver<Chunk>,
) {
    let mut client: Option<(mpsc::Sender<Chunk>, tokio::task::JoinHandle<()>)> = None;
    loop {
        tokio::select! {
            accepted = listener.accept() => match accepted {
                Ok((stream, peer)) => {
                    tracing::info!(%peer, "tcp client connected");
                    if let Some((_, previous)) = client.take() {
                        previous.abort();
                    }
                    let (tx, rx) = mpsc::channel(CHANNEL_CAPACITY);
                    client = Some((tx, tokio::spawn(serve_tcp_stream(stream, in_tx.clone(), rx))));
                }
                Err(error) => {
                    tracing::error!(%error, "tcp accept failed");
                    return;
                }
            },
            bytes = out_rx.recv() => match (bytes, &client) {
                (Some(bytes), Some((tx, _))) => {
                    if tx.try_send(bytes).is_err() {
                        tracing::debug!("tcp client is not keeping up; bytes dropped");
                    }
                }
                (Some(_), None) => {}
                (None, _) => return,
            },
            // Waiting for a client is a turn; a client's reader counts its own.
            () = tokio::time::sleep(READER_TICK),
                if client.as_ref().is_none_or(|(_, task)| task.is_finished()) => in_tx.turn(),
        }
    }
}

pub(super) async fn serve_tcp_stream(
    stream: TcpStream,
    in_tx: Inbound,
    mut out_rx: mpsc::Receiver<Chunk>,
) {
    let (mut read, mut write) = stream.into_split();
    let reader = async {
        let mut buffer = vec![0u8; READ_BUFFER];
        loop {
            let read = tokio::select! {
                read = read.read(&mut buffer) => read,
                () = tokio::time::sleep(READER_TICK) => {
                    in_tx.turn();
                    continue;
                }
            };
            match read {
                Ok(0) => break,
                Ok(n) => {
                    let chunk = Chunk::streamed(&buffer[..n]);
                    if !in_tx.deliver(chunk).await {
                        break;
                    }
                }
                Err(error) => {
                    tracing::warn!(%error, "tcp read failed");
                    break;
                }
            }
        }
    };
    let writer = async {
        while let Some(Chunk { bytes, .. }) = out_rx.recv().await {
            if let Err(error) = write.write_all(&bytes).await {
                tracing::warn!(%error, "tcp write failed");
                break;
            }
        }
    };
    tokio::select! { () = reader => {}, () = writer => {} }
    tracing::info!("tcp connection closed");
}

/// Serial ports are blocking: one thread reads, one writes.
pub(super) fn spawn_serial(
    port: Box<dyn serialport::SerialPort>,
    in_tx: Inbound,
    mut out_rx: mpsc::Receiver<Chunk>,
) {
    let mut writer = match port.try_clone() {
        Ok(writer) => writer,
        Err(error) => {
            tracing::error!(%error, "cannot clone the serial port handle for writing");
            return;
        }
    };
    let mut reader = port;
    std::thread::spawn(move || {
        let mut buffer = vec![0u8; READ_BUFFER];
        loop {
            match reader.read(&mut buffer) {
                Ok(0) => in_tx.turn(),
                Ok(n) => {
                    let chunk = Chunk::streamed(&buffer[..n]);
                    if !in_tx.deliver_blocking(chunk) {
                        break;
                    }
                }
                // The timeout is when the reader notices that its Transport is gone, so the
                // port is not held open after it.
                Err(error) if error.kind() == std::io::ErrorKind::TimedOut => {
                    in_tx.turn();
                    if in_tx.is_closed() {
                        break;
                    }
                }
                Err(error) => {
                    tracing::error!(%error, "serial read failed; the device may have been unplugged");
                    break;
                }
            }
        }
    });
    std::thread::spawn(move || {
        while let Some(Chunk { bytes, .. }) = out_rx.blocking_recv() {
            if let Err(error) = std::io::Write::write_all(&mut writer, &bytes) {
                tracing::error!(%error, "serial write failed");
                break;
            }
        }
    });
}
