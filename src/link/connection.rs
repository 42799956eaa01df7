//! The daemon's side of the link: one connection to the autopilot with our heartbeat,
//! signing, tlog recording and reconnection.

use std::path::PathBuf;
use std::time::Duration;

use crate::protocol::dialect::{
    HEARTBEAT_DATA, MavAutopilot, MavMessage, MavModeFlag, MavState, MavType,
};
use mavlink::{MavHeader, MavlinkVersion};
use tokio::sync::mpsc;
use tokio::time::Instant;

use super::tlog::TlogWriter;
use super::transport::{Transport, TransportError};
use super::{Address, Decoder, Frame, LinkStats, Rejection, Signer, encode};
use crate::protocol::{COMPANION_COMPONENT_ID, ComponentId, SystemId};
use crate::safety::Approved;

const HEARTBEAT_PERIOD: Duration = Duration::from_secs(1);
const BACKOFF_START: Duration = Duration::from_millis(250);
const BACKOFF_MAX: Duration = Duration::from_secs(4);

/// How to reach the autopilot.
#[derive(Debug, Clone)]
pub struct LinkConfig {
    pub address: Address,
    /// Our system id: a companion computer shares its autopilot's. Default 1.
    pub system_id: SystemId,
    /// Default 191 (MAV_COMP_ID_ONBOARD_COMPUTER).
    pub component_id: ComponentId,
    /// Record every frame in and out here (rotated by size).
    pub tlog: Option<PathBuf>,
    /// Rotate the tlog past this size \[bytes]. Default 64 MiB.
    pub tlog_max_bytes: u64,
    /// The daemon's tlogs in the tlog's directory together \[bytes]: past it the oldest go.
    pub tlogs_max_bytes: Option<u64>,
    /// MAVLink 2 signing key; with it, unsigned frames from the vehicle are dropped.
    pub signing_key: Option<[u8; 32]>,
}

impl LinkConfig {
    pub fn new(address: Address) -> Self {
        Self {
            address,
            system_id: SystemId(1),
            component_id: ComponentId(COMPANION_COMPONENT_ID),
            tlog: None,
            tlog_max_bytes: 64 << 20,
            tlogs_max_bytes: None,
            signing_key: None,
        }
    }
}

#[derive(Debug, thiserror::Error)]
pub enum LinkError {
    #[error(transparent)]
    Transport(#[from] TransportError),
    /// The in-process peer a lockstep link waits on has gone (its owner knows why).
    #[error("the in-process vehicle stopped")]
    PeerStopped,
    #[error("cannot write the tlog {path}: {source}")]
    Tlog {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("the link to {0} closed")]
    Closed(Address),
    /// A setpoint offered as a plain message: setpoints go out only as
    /// [`Approved`] values, through [`Link::send_setpoint`].
    #[error("{0} is a setpoint; only the safety supervisor's approved setpoints are sent")]
    Unapproved(&'static str),
}

/// An open link.
#[derive(Debug)]
pub struct Link {
    config: LinkConfig,
    transport: Transport,
    decoder: Decoder,
    sequence: u8,
    peer_version: MavlinkVersion,
    tlog: Option<TlogWriter>,
    signer: Option<Signer>,
    /// Present for an in-process peer in lockstep: say when a batch has been handled.
    lockstep: Option<mpsc::Sender<()>>,
    last_heartbeat: Option<Instant>,
    /// Set while a dropped TCP or serial link waits to be reopened.
    down: Option<Reconnect>,
    /// Lockstep: a batch has arrived that has not been declared handled yet.
    unacknowledged: bool,
    /// Lockstep: frames to deliver when the batch is declared handled, so the vehicle sees
    /// them at the same point of its clock in every run.
    held: Vec<Vec<u8>>,
    stats: LinkStats,
}

impl Link {
    /// Opens the link by binding, connecting or opening `config.address` (`sim` is
    /// not a transport: whoever starts the built-in SITL hands its end to [`Link::over`]).
    ///
    /// # Errors
    /// [`LinkError`] naming what could not be opened.
    pub async fn open(config: LinkConfig) -> Result<Self, LinkError> {
        let transport = Transport::open(&config.address).await?;
        Self::over(config, transport, None)
    }

    /// A link over a `transport` already open. With `lockstep`, the peer (an in-process
    /// SITL) waits after every batch it sends until told, on that channel, that the batch
    /// has been handled ([`Link::handled`]); what the link sends meanwhile is held until
    /// then, so the run is the same every time.
    ///
    /// # Errors
    /// [`LinkError::Tlog`] if the tlog cannot be created.
    pub fn over(
        config: LinkConfig,
        transport: Transport,
        lockstep: Option<mpsc::Sender<()>>,
    ) -> Result<Self, LinkError> {
        let tlog = match &config.tlog {
            Some(path) => {
                let tlog =
                    TlogWriter::create_rotating(path, config.tlog_max_bytes).map_err(|source| {
                        LinkError::Tlog {
                            path: path.clone(),
                            source,
                        }
                    })?;
                Some(match config.tlogs_max_bytes {
                    Some(total) => tlog.within_total(total),
                    None => tlog,
                })
            }
            None => None,
        };
        let signer = config.signing_key.map(|key| Signer::new(key, 0, false));
        let keep_raw = tlog.is_some() || signer.is_some();

        tracing::info!(address = %config.address, "link open");
        Ok(Self {
            config,
            transport,
            decoder: Decoder::new(keep_raw),

            sequence: 0,
            peer_version: MavlinkVersion::V2,
            tlog,
            signer,
            lockstep,
            last_heartbeat: None,
            unacknowledged: false,
            down: None,

            held: Vec::new(),
            stats: LinkStats::default(),
        })
    }

    pub fn address(&self) -> &Address {
        &self.config.address
    }

    pub fn stats(&self) -> LinkStats {
        LinkStats {
            decode: self.decoder.stats(),
            ..self.stats
        }
    }

    /// True for an in-process peer in lockstep, which waits for [`Link::handled`] after
    /// every batch.
    pub fn lockstep(&self) -> bool {
        self.lockstep.is_some()
    }

    /// The bound local address of a socket link.
    pub fn local_addr(&self) -> Option<std::net::SocketAddr> {
        self.transport.local_addr()
    }

    /// The (system, component) ids we send as.
    pub fn own_ids(&self) -> (SystemId, ComponentId) {
        (self.config.system_id, self.config.component_id)
    }

    /// Sets the system id we send as (once the autopilot's is known).
    pub fn set_system_id(&mut self, system_id: SystemId) {
        self.config.system_id = system_id;
    }

    /// Waits up to `wait` for frames and returns what arrived (possibly nothing). Sends our
    /// heartbeat when one is due by `now` (the caller's clock: the vehicle's in lockstep,
    /// so the run stays deterministic). A TCP or serial link that drops is reopened with
    /// backoff.
    ///
    /// # Errors
    /// [`LinkError`] if the link closed for good or the tlog cannot be written.
    pub async fn recv(&mut self, wait: Duration, now: Instant) -> Result<Vec<Frame>, LinkError> {
        if self.down.is_some() {
            self.try_reconnect(wait).await;
            return Ok(Vec::new());
        }
        self.heartbeat_if_due(now);
        let chunk = match tokio::time::timeout(wait, self.transport.recv()).await {
            Err(_elapsed) => {
                return Ok(Vec::new());
            }
            Ok(Some(chunk)) => {
                self.unacknowledged = self.lockstep.is_some();
                chunk
            }
            Ok(None) => {
                self.lost()?;
                return Ok(Vec::new());
            }
        };
        let mut frames = Vec::new();
        self.decoder.push(&chunk.bytes);
        while let Some(frame) = self.decoder.next_frame() {
            if let Some(Err(why)) = self.signer.as_ref().map(|signer| signer.check(&frame)) {
                match why {
                    Rejection::Unsigned => self.stats.unsigned_dropped += 1,
                    Rejection::Signature => self.stats.bad_signature_dropped += 1,
                }
                let from = (frame.header.system_id, u32::from(frame.header.component_id));
                self.stats.dropped_from = Some(from);
                continue;
            }
            self.stats.frames_in += 1;
            self.peer_version = frame.version;
            self.record(&frame.raw);
            frames.push(frame);
        }
        if chunk.datagram {
            self.decoder.clear_partial();
        }
        Ok(frames)
    }

    /// Lockstep: everything received so far has been handled; let the peer go on.
    /// A no-op on real links.
    ///
    /// # Errors
    /// [`LinkError::PeerStopped`] if the in-process peer has ended.
    pub async fn handled(&mut self) -> Result<(), LinkError> {
        let Some(handled) = &self.lockstep else {
            return Ok(());
        };
        if !std::mem::take(&mut self.unacknowledged) {
            return Ok(());
        }
        for bytes in self.held.drain(..) {
            if !self.transport.try_send(bytes) {
                self.stats.send_dropped += 1;
            }
        }
        handled.send(()).await.map_err(|_| LinkError::PeerStopped)
    }

    /// Sends `message` from our system and component. Setpoints are refused: they go out
    /// through [`Link::send_setpoint`].
    ///
    /// # Errors
    /// [`LinkError::Unapproved`] for a setpoint (nothing is sent).
    pub fn send(&mut self, message: &MavMessage) -> Result<(), LinkError> {
        if matches!(
            message,
            MavMessage::SET_ATTITUDE_TARGET(_)
                | MavMessage::SET_POSITION_TARGET_LOCAL_NED(_)
                | MavMessage::SET_POSITION_TARGET_GLOBAL_INT(_)
                | MavMessage::SET_ACTUATOR_CONTROL_TARGET(_)
        ) {
            return Err(LinkError::Unapproved(mavlink::Message::message_name(
                message,
            )));
        }
        self.send_frame(message);
        Ok(())
    }

    /// Sends a setpoint the safety supervisor approved, to the autopilot's
    /// (`target_system`, `target_component`), stamped `time_boot_ms`.
    pub fn send_setpoint(
        &mut self,
        setpoint: &Approved,
        (system, component): (SystemId, ComponentId),
        time_boot_ms: u32,
    ) {
        self.send_frame(&setpoint.to_message(system.0, component.0, time_boot_ms));
    }

    fn send_frame(&mut self, message: &MavMessage) {
        let header = MavHeader {
            system_id: u32::from(self.config.system_id.0),
            component_id: self.config.component_id.0,
            sequence: self.sequence,
        };
        self.sequence = self.sequence.wrapping_add(1);
        let bytes = match &self.signer {
            Some(signer) => signer.encode(header, message),
            None if self.peer_version == MavlinkVersion::V1
                && mavlink::Message::message_id(message) <= 255 =>
            {
                encode(MavlinkVersion::V1, header, message)
            }
            None => encode(MavlinkVersion::V2, header, message),
        };
        self.stats.frames_out += 1;
        self.record(&bytes);
        if self.lockstep.is_some() {
            self.held.push(bytes);
        } else if !self.transport.try_send(bytes) {
            self.stats.send_dropped += 1;
        }
    }

    fn heartbeat_if_due(&mut self, now: Instant) {
        if self
            .last_heartbeat
            .is_some_and(|last| now.duration_since(last) < HEARTBEAT_PERIOD)
        {
            return;
        }
        self.last_heartbeat = Some(now);
        self.send_frame(&MavMessage::HEARTBEAT(HEARTBEAT_DATA {
            custom_mode: 0,
            mavtype: MavType::MAV_TYPE_ONBOARD_CONTROLLER,
            autopilot: MavAutopilot::MAV_AUTOPILOT_INVALID,
            base_mode: MavModeFlag::empty(),
            system_status: MavState::MAV_STATE_ACTIVE,
            mavlink_version: 3,
        }));
    }

    /// Records `bytes` in the tlog. A tlog that cannot be written (a full disk) stops for
    /// the rest of this connection, said once: the link and the flight never wait on it.
    fn record(&mut self, bytes: &[u8]) {
        if let (Some(tlog), Some(path)) = (&mut self.tlog, &self.config.tlog)
            && let Err(error) = tlog.record(bytes)
        {
            tracing::error!(
                path = %path.display(),
                %error,
                "cannot write the tlog: it stops until the next connection while the link \
                 and the flight go on; free space in the data directory"
            );
            self.tlog = None;
        }
    }

    /// The transport closed: a TCP client or serial link is reopened later, with backoff;
    /// any other link is gone for good.
    fn lost(&mut self) -> Result<(), LinkError> {
        if !matches!(
            self.config.address,
            Address::TcpOut(_) | Address::Serial { .. }
        ) {
            return Err(LinkError::Closed(self.config.address.clone()));
        }
        tracing::warn!(address = %self.config.address, "link lost; will reconnect");
        self.down = Some(Reconnect {
            next_try: Instant::now() + BACKOFF_START,
            backoff: BACKOFF_START,
        });
        Ok(())
    }

    /// One reconnection attempt if it is due; otherwise waits out `wait` so the caller's
    /// loop (and its safety checks) keeps turning while the link is down.
    async fn try_reconnect(&mut self, wait: Duration) {
        let Some(state) = self.down else { return };
        let turns = self.transport.reader_turns();
        // Waiting to reconnect is the reader's turn: the link is being looked after.
        if let Some(turns) = &turns {
            turns.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
        }
        let now = Instant::now();
        if now < state.next_try {
            tokio::time::sleep(wait.min(state.next_try - now)).await;
            return;
        }
        match Transport::open_counted(&self.config.address, turns.unwrap_or_default()).await {
            Ok(transport) => {
                self.transport = transport;
                self.decoder = Decoder::new(self.tlog.is_some() || self.signer.is_some());
                self.down = None;
                self.stats.reconnects += 1;
                tracing::info!(address = %self.config.address, "link back");
            }
            Err(error) => {
                let backoff = (state.backoff * 2).min(BACKOFF_MAX);
                tracing::warn!(%error, retry_in_ms = backoff.as_millis() as u64, "reconnect failed");
                self.down = Some(Reconnect {
                    next_try: Instant::now() + backoff,
                    backoff,
                });
            }
        }
    }

    /// What the link's reader counts its turns on, for a watchdog: one counter for the
    /// link's life, across reconnections (none for an in-process peer, which has no reader).
    pub fn reader_turns(&self) -> Option<std::sync::Arc<std::sync::atomic::AtomicU64>> {
        self.transport.reader_turns()
    }

    /// True while a dropped link waits to be reopened.
    pub fn down(&self) -> bool {
        self.down.is_some()
    }
}

/// Backoff state of a dropped link.
#[derive(Debug, Clone, Copy)]
struct Reconnect {
    next_try: Instant,
    backoff: Duration,
}
