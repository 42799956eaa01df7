//! Byte transports: UDP (in/out), TCP (in/out), serial, and an in-process channel pair.
//! Each one is a pair of bounded channels served by tasks that own the socket, so the
//! owner of a `Transport` never blocks on I/O.

use std::net::SocketAddr;
use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::Duration;

use tokio::net::{TcpListener, TcpStream, UdpSocket};
use tokio::sync::mpsc;

use super::Address;

mod serve;

use serve::{serve_tcp_clients, serve_tcp_stream, spawn_serial, spawn_udp};

/// Chunks buffered each way before the sender has to wait (or drop, for `try_send`).
pub const CHANNEL_CAPACITY: usize = 1024;

/// Bytes that arrived, or are to be sent.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Chunk {
    pub bytes: Vec<u8>,
    /// A datagram holds whole frames: a partial frame left at its end is garbage.
    pub datagram: bool,
    /// Incoming UDP: who sent it.
    pub peer: Option<SocketAddr>,
    /// Outgoing UDP: which peers get it.
    pub route: Route,
}

impl Chunk {
    /// Bytes read from a byte stream (TCP, serial): no frame boundaries, one peer.
    fn streamed(bytes: &[u8]) -> Self {
        Self {
            bytes: bytes.to_vec(),
            datagram: false,
            peer: None,
            route: Route::default(),
        }
    }
}

/// Which UDP peers an outgoing chunk goes to. TCP and serial links have one peer, who gets
/// everything.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Route {
    /// Every peer but these (a forwarded frame never goes back to its sender; a frame in
    /// MAVLink 2 skips the peers that speak MAVLink 1).
    AllBut(Vec<SocketAddr>),
    /// Only these peers.
    Only(Vec<SocketAddr>),
}

impl Default for Route {
    fn default() -> Self {
        Self::AllBut(Vec::new())
    }
}

impl Route {
    pub fn includes(&self, peer: &SocketAddr) -> bool {
        match self {
            Self::AllBut(skipped) => !skipped.contains(peer),
            Self::Only(chosen) => chosen.contains(peer),
        }
    }
}

/// Why a transport could not be opened or stopped working.
#[derive(Debug, thiserror::Error)]
pub enum TransportError {
    #[error("cannot bind {address}: {source} (is another program using the port?)")]
    Bind {
        address: SocketAddr,
        source: std::io::Error,
    },
    #[error("cannot connect to {address}: {source} (is the autopilot or SITL running there?)")]
    Connect {
        address: SocketAddr,
        source: std::io::Error,
    },
    #[error(
        "cannot open serial port {path} at {baud} baud: {source} (is it plugged in, and is this user in group dialout?)"
    )]
    Serial {
        path: String,
        baud: u32,
        source: serialport::Error,
    },
    #[error("the address `sim` is the in-process SITL, not a transport")]
    InProcessOnly,
}

/// One end of a byte link.
#[derive(Debug)]
pub struct Transport {
    incoming: mpsc::Receiver<Chunk>,
    outgoing: mpsc::Sender<Chunk>,
    local: Option<SocketAddr>,
    /// The turns of the task or thread that reads the socket (none in process).
    reader_turns: Option<Arc<AtomicU64>>,
}

/// A reader's end of the incoming queue: hands chunks over and counts its turns, so a
/// reader stuck handing over (nobody drains the queue) or in a read that never returns is
/// seen to stall.
#[derive(Debug, Clone)]
struct Inbound {
    tx: mpsc::Sender<Chunk>,
    turns: Arc<AtomicU64>,
}

impl Inbound {
    /// Hands `chunk` over, waiting for room; false once the transport is gone.
    async fn deliver(&self, chunk: Chunk) -> bool {
        let delivered = self.tx.send(chunk).await.is_ok();
        self.turn();
        delivered
    }

    fn deliver_blocking(&self, chunk: Chunk) -> bool {
        let delivered = self.tx.blocking_send(chunk).is_ok();
        self.turn();
        delivered
    }

    fn turn(&self) {
        self.turns.fetch_add(1, Ordering::Relaxed);
    }

    async fn closed(&self) {
        self.tx.closed().await;
    }

    fn is_closed(&self) -> bool {
        self.tx.is_closed()
    }
}

impl Transport {
    /// Opens `address`. Listening transports (`udpin`, `tcpin`) are bound when this returns;
    /// [`Transport::local_addr`] says which port a `:0` address got.
    ///
    /// # Errors
    /// [`TransportError`] saying what could not be bound, connected or opened.
    pub async fn open(address: &Address) -> Result<Self, TransportError> {
        Self::open_counted(address, Arc::default()).await
    }

    /// As [`Transport::open`], its reader counting its turns on `reader_turns` (a link
    /// that reopens its transport keeps one counter across them).
    ///
    /// # Errors
    /// As [`Transport::open`].
    pub async fn open_counted(
        address: &Address,
        reader_turns: Arc<AtomicU64>,
    ) -> Result<Self, TransportError> {
        let (tx, incoming) = mpsc::channel(CHANNEL_CAPACITY);
        let in_tx = Inbound {
            tx,
            turns: reader_turns.clone(),
        };
        let (outgoing, out_rx) = mpsc::channel(CHANNEL_CAPACITY);
        let local = match address {
            Address::UdpIn(bind) => {
                let socket =
                    UdpSocket::bind(bind)
                        .await
                        .map_err(|source| TransportError::Bind {
                            address: *bind,
                            source,
                        })?;
                let local = socket.local_addr().ok();
                spawn_udp(socket, None, in_tx, out_rx);
                local
            }
            Address::UdpOut(remote) => {
                let any: SocketAddr = if remote.is_ipv4() {
                    ([0, 0, 0, 0], 0).into()
                } else {
                    (std::net::Ipv6Addr::UNSPECIFIED, 0).into()
                };
                let socket = UdpSocket::bind(any)
                    .await
                    .map_err(|source| TransportError::Bind {
                        address: any,
                        source,
                    })?;
                let local = socket.local_addr().ok();
                spawn_udp(socket, Some(*remote), in_tx, out_rx);
                local
            }
            Address::TcpIn(bind) => {
                let listener =
                    TcpListener::bind(bind)
                        .await
                        .map_err(|source| TransportError::Bind {
                            address: *bind,
                            source,
                        })?;
                let local = listener.local_addr().ok();
                tokio::spawn(serve_tcp_clients(listener, in_tx, out_rx));
                local
            }
            Address::TcpOut(remote) => {
                let stream =
                    TcpStream::connect(remote)
                        .await
                        .map_err(|source| TransportError::Connect {
                            address: *remote,
                            source,
                        })?;
                let local = stream.local_addr().ok();
                tokio::spawn(serve_tcp_stream(stream, in_tx, out_rx));
                local
            }
            Address::Serial { path, baud } => {
                let port = serialport::new(path, *baud)
                    .timeout(Duration::from_millis(100))
                    .open()
                    .map_err(|source| TransportError::Serial {
                        path: path.clone(),
                        baud: *baud,
                        source,
                    })?;
                spawn_serial(port, in_tx, out_rx);
                None
            }
            Address::Sim => return Err(TransportError::InProcessOnly),
        };
        Ok(Self {
            incoming,
            outgoing,
            local,
            reader_turns: Some(reader_turns),
        })
    }

    /// Two ends joined back to back, for the in-process SITL. What one end sends is in the
    /// other's queue when `try_send` returns, so a peer that sends and then signals is
    /// always heard first.
    pub fn in_process_pair() -> (Self, Self) {
        let (a_tx, a_rx) = mpsc::channel(CHANNEL_CAPACITY);
        let (b_tx, b_rx) = mpsc::channel(CHANNEL_CAPACITY);
        (
            Self {
                incoming: a_rx,
                outgoing: b_tx,
                local: None,
                reader_turns: None,
            },
            Self {
                incoming: b_rx,
                outgoing: a_tx,
                local: None,
                reader_turns: None,
            },
        )
    }

    /// What the socket's reader counts its turns on (none for an in-process pair).
    pub fn reader_turns(&self) -> Option<Arc<AtomicU64>> {
        self.reader_turns.clone()
    }

    /// The bound local address of a socket transport.
    pub fn local_addr(&self) -> Option<SocketAddr> {
        self.local
    }

    /// The next chunk of bytes; `None` once the transport has closed.
    pub async fn recv(&mut self) -> Option<Chunk> {
        self.incoming.recv().await
    }

    /// A chunk that has already arrived, without waiting.
    pub fn try_recv(&mut self) -> Option<Chunk> {
        self.incoming.try_recv().ok()
    }

    /// Queues bytes for sending without waiting; returns false if they were dropped (the
    /// transport is closed or its queue is full).
    pub fn try_send(&self, bytes: Vec<u8>) -> bool {
        self.try_send_to(bytes, Route::default())
    }

    /// As [`Transport::try_send`], to the UDP peers `route` names.
    pub fn try_send_to(&self, bytes: Vec<u8>, route: Route) -> bool {
        self.outgoing
            .try_send(Chunk {
                bytes,
                datagram: true,
                peer: None,
                route,
            })
            .is_ok()
    }
}
