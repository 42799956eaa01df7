//! Puts a [`Sitl`] on a transport: decodes what arrives, paces the vehicle against the wall
//! clock (or runs in lockstep with an in-process peer), injects link faults, and records a
//! tlog.

use std::collections::{HashMap, VecDeque};
use std::future::Future;
use std::net::SocketAddr;
use std::path::PathBuf;
use std::time::Duration;

use mavlink::MavlinkVersion;
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use tokio::sync::mpsc;
use tokio::time::Instant;

use super::{Sitl, header};
use crate::link::tlog::TlogWriter;
use crate::link::transport::{Route, Transport};
use crate::link::{DecodeStats, Decoder, Frame, Link, LinkConfig, LinkError, encode};
use crate::sim::SimError;

/// Vehicle time advanced between looks at the link \[s].
const SLICE_S: f64 = 0.004;

/// How the vehicle's clock relates to the wall clock.
#[derive(Debug)]
pub enum Pacing {
    /// `speed` vehicle seconds per wall second (1 = real time).
    RealTime { speed: f64 },
    /// In-process lockstep, as PX4 SITL runs with its simulator: after every slice that
    /// produced messages the vehicle waits until the peer says it has handled them.
    Lockstep { handled: mpsc::Receiver<()> },
}

/// Options of [`serve`].
#[derive(Debug)]
pub struct ServeOptions {
    pub pacing: Pacing,
    /// Record every frame in and out here.
    pub record: Option<PathBuf>,
    /// Stop after this much vehicle time \[s].
    pub duration_s: Option<f64>,
    /// Seeds the packet-loss draws.
    pub seed: u64,
    /// Publishes the true state after every slice (for tests that check what a client
    /// believes against what is).
    pub truth: Option<tokio::sync::watch::Sender<Truth>>,
    /// MAVLink 2 signing key: sign what the vehicle sends, and reject (and count) every
    /// frame that is unsigned or signed with another key, as a signed autopilot does.
    pub signing_key: Option<[u8; 32]>,
}

/// The simulator's true state at a vehicle time.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Truth {
    pub time_s: f64,
    pub state: crate::dynamics::RigidBodyState,
}

/// What a serving session did.
#[derive(Debug, Clone, Default, PartialEq, serde::Serialize)]
pub struct ServeSummary {
    pub vehicle_time_s: f64,
    pub frames_in: u64,
    pub frames_out: u64,
    pub dropped_by_fault: u64,
    /// Frames passed on between peers (a companion's STATUSTEXT to a ground station).
    pub frames_forwarded: u64,
    /// Frames rejected for a missing or wrong signature (with a signing key).
    pub rejected_unsigned: u64,
    pub decode: DecodeStats,
}

#[derive(Debug, thiserror::Error)]
pub enum ServeError {
    #[error(transparent)]
    Sim(#[from] SimError),
    #[error("cannot write the tlog {path}: {source}")]
    Tlog {
        path: PathBuf,
        source: std::io::Error,
    },
}

/// Frames held back by the latency fault until their release time, on the vehicle clock
/// (so a lockstep run with latency stays deterministic).
struct Delayed {
    due_s: f64,
    bytes: Vec<u8>,
    datagram: bool,
    /// Inbound: the UDP peer it came from.
    peer: Option<SocketAddr>,
    /// Outbound: the UDP peers it goes to.
    route: Route,
}

/// Serves `sitl` over `transport` until `shutdown` resolves, the peer hangs up (lockstep),
/// or `duration_s` of vehicle time has passed.
///
/// # Errors
/// [`ServeError`] if the simulation diverges or the tlog cannot be written; what was
/// recorded so far is flushed first.
pub async fn serve(
    mut sitl: Sitl,
    mut transport: Transport,
    options: ServeOptions,
    shutdown: impl Future<Output = ()>,
) -> Result<ServeSummary, ServeError> {
    let faults = sitl.config().faults;
    let latency_s = faults.latency_ms / 1000.0;
    let mut tlog = match &options.record {
        Some(path) => Some(TlogWriter::create(path).map_err(|source| ServeError::Tlog {
            path: path.clone(),
            source,
        })?),
        None => None,
    };
    let tlog_error = |path: &std::path::Path, source| ServeError::Tlog {
        path: path.to_owned(),
        source,
    };
    let mut loss_rng = ChaCha8Rng::seed_from_u64(options.seed);
    // Forwarding needs each frame's bytes as they came.
    let forwarding = matches!(options.pacing, Pacing::RealTime { .. });
    let signer = options
        .signing_key
        .map(|key| crate::link::Signer::new(key, 0, false));
    let mut decoder = Decoder::new(options.record.is_some() || forwarding || signer.is_some());

    let mut reported_errors = 0;
    let mut inbound: VecDeque<Delayed> = VecDeque::new();
    let mut outbound: VecDeque<Delayed> = VecDeque::new();
    let mut summary = ServeSummary::default();
    let mut sequence: u8 = 0;
    // Each peer is answered in the MAVLink version of its last frame; one never heard from
    // gets MAVLink 2. The key is the UDP peer (`None` for TCP, serial and in process).
    let mut peer_versions: HashMap<Option<SocketAddr>, MavlinkVersion> = HashMap::new();
    // Where vehicle time 0 sits on the wall clock; it moves on when the machine stalls.
    let mut origin = Instant::now();
    let (speed, mut handled) = match options.pacing {
        Pacing::RealTime { speed } => (Some(speed), None),
        Pacing::Lockstep { handled } => (None, Some(handled)),
    };
    tokio::pin!(shutdown);

    loop {
        if options.duration_s.is_some_and(|d| sitl.time_s() >= d) {
            break;
        }
        // What has arrived: drop (loss fault), delay (latency fault), or hand over.
        while let Some(chunk) = transport.try_recv() {
            if faults.packet_loss > 0.0 && loss_rng.random::<f64>() < faults.packet_loss {
                summary.dropped_by_fault += 1;
                continue;
            }
            inbound.push_back(Delayed {
                due_s: sitl.time_s() + latency_s,
                bytes: chunk.bytes,
                datagram: chunk.datagram,
                peer: chunk.peer,
                route: Route::default(),
            });
        }
        let now = sitl.time_s();
        while inbound.front().is_some_and(|d| d.due_s <= now) {
            let delayed = inbound.pop_front().expect("checked non-empty");
            decoder.push(&delayed.bytes);
            while let Some(frame) = decoder.next_frame() {
                if signer.as_ref().is_some_and(|signer| !signer.verify(&frame)) {
                    summary.rejected_unsigned += 1;
                    tracing::warn!(
                        target: "sitl",
                        sysid = frame.header.system_id,
                        message = mavlink::Message::message_name(&frame.message),
                        total = summary.rejected_unsigned,
                        "rejected a frame without a valid signature"
                    );
                    continue;
                }
                summary.frames_in += 1;
                peer_versions.insert(delayed.peer, frame.version);
                if let (Some(tlog), Some(path)) = (tlog.as_mut(), options.record.as_deref()) {
                    tlog.record(&frame.raw).map_err(|e| tlog_error(path, e))?;
                }
                handle_frame(&mut sitl, &frame);
                if forwarding && forwarded(&frame, sitl.config().system_id) {
                    summary.frames_forwarded += 1;
                    outbound.push_back(Delayed {
                        due_s: sitl.time_s() + latency_s,
                        bytes: frame.raw.clone(),
                        datagram: true,
                        peer: None,
                        route: Route::AllBut(delayed.peer.into_iter().collect()),
                    });
                }
            }
            if delayed.datagram {
                decoder.clear_partial();
            }
        }
        let errors = decode_errors(&decoder.stats());
        if errors > reported_errors {
            tracing::warn!(target: "sitl", new = errors - reported_errors, total = errors, "undecodable frames received (bad CRC, unknown id or malformed); counted in SYS_STATUS.errors_comm");
            sitl.count_decode_errors(errors - reported_errors);
            reported_errors = errors;
        }

        sitl.advance(SLICE_S)?;
        if let Some(truth) = &options.truth {
            truth.send_replace(Truth {
                time_s: sitl.time_s(),
                state: *sitl.sim().truth(),
            });
        }

        let messages = sitl.take_outbox();
        let v1_peers: Vec<SocketAddr> = peer_versions
            .iter()
            .filter(|(_, v)| **v == MavlinkVersion::V1)
            .filter_map(|(peer, _)| *peer)
            .collect();
        let sole_peer_v1 = peer_versions.get(&None) == Some(&MavlinkVersion::V1);
        for message in messages {
            let frame_header = header(sitl.config().system_id, sequence);
            sequence = sequence.wrapping_add(1);
            // MAVLink 1 cannot carry message ids above 255, nor a signature.
            let v1_fits = signer.is_none() && mavlink::Message::message_id(&message) <= 255;
            let sends = match &signer {
                Some(signer) => vec![(signer.encode(frame_header, &message), Route::default())],
                None if v1_fits && sole_peer_v1 => vec![(
                    encode(MavlinkVersion::V1, frame_header, &message),
                    Route::default(),
                )],
                None if v1_fits && !v1_peers.is_empty() => vec![
                    (
                        encode(MavlinkVersion::V2, frame_header, &message),
                        Route::AllBut(v1_peers.clone()),
                    ),
                    (
                        encode(MavlinkVersion::V1, frame_header, &message),
                        Route::Only(v1_peers.clone()),
                    ),
                ],
                None => vec![(
                    encode(MavlinkVersion::V2, frame_header, &message),
                    Route::default(),
                )],
            };
            summary.frames_out += 1;
            for (bytes, route) in sends {
                if let (Some(tlog), Some(path)) = (tlog.as_mut(), options.record.as_deref()) {
                    tlog.record(&bytes).map_err(|e| tlog_error(path, e))?;
                }
                if faults.packet_loss > 0.0 && loss_rng.random::<f64>() < faults.packet_loss {
                    summary.dropped_by_fault += 1;
                    continue;
                }
                outbound.push_back(Delayed {
                    due_s: sitl.time_s() + latency_s,
                    bytes,
                    datagram: true,
                    peer: None,
                    route,
                });
            }
        }
        let now = sitl.time_s();
        let mut batch = Vec::new();
        while outbound.front().is_some_and(|d| d.due_s <= now) {
            let delayed = outbound.pop_front().expect("checked non-empty");
            if handled.is_some() {
                batch.extend(delayed.bytes);
            } else if !transport.try_send_to(delayed.bytes, delayed.route) {
                tracing::debug!("outgoing queue full; frame dropped");
            }
        }

        match (speed, handled.as_mut()) {
            (_, Some(handled)) => {
                if !batch.is_empty() {
                    // One chunk per slice, so the peer knows when it has seen everything.
                    transport.try_send(batch);
                    tokio::select! {
                        ack = handled.recv() => if ack.is_none() { break },
                        () = &mut shutdown => break,
                    }
                }
            }
            (Some(speed), None) => {
                let due;
                (origin, due) = pace(origin, sitl.time_s(), speed, Instant::now());
                tokio::select! {
                    () = tokio::time::sleep_until(due) => {}
                    () = &mut shutdown => break,
                }
            }
            (None, None) => unreachable!("pacing is either real time or lockstep"),
        }
    }
    if let (Some(tlog), Some(path)) = (tlog.as_mut(), options.record.as_deref()) {
        tlog.flush().map_err(|e| tlog_error(path, e))?;
    }
    summary.vehicle_time_s = sitl.time_s();
    summary.decode = decoder.stats();
    Ok(summary)
}

/// How far behind its schedule the paced vehicle may fall before it gives up catching up
/// [wall time].
const MAX_LAG: Duration = Duration::from_millis(20);

/// When the slice that ends at vehicle time `vehicle_s` is due, with vehicle time 0 at
/// `origin` on the wall clock; returns the origin to use from now on and the due time.
///
/// A machine that stalls (a loaded CI runner, a paused process) must not make the vehicle
/// rush through the time it missed in a burst its peers cannot keep up with: PX4's
/// COM_OF_LOSS_T of 1 s is 200 ms of wall time at speed 5. So when the vehicle is more than
/// [`MAX_LAG`] behind, the origin moves on: the vehicle's clock falls behind the wall clock
/// (as a simulator below real-time factor 1 does) and every peer judges time by it.
fn pace(origin: Instant, vehicle_s: f64, speed: f64, now: Instant) -> (Instant, Instant) {
    let schedule = Duration::from_secs_f64(vehicle_s / speed);
    let due = origin + schedule;
    match now.checked_duration_since(due) {
        Some(late) if late > MAX_LAG => {
            let origin = origin + (late - MAX_LAG);
            (origin, origin + schedule)
        }
        _ => (origin, due),
    }
}

fn decode_errors(stats: &DecodeStats) -> u64 {
    stats.bad_crc + stats.unknown_message + stats.malformed
}

/// Whether a frame from one peer goes on to the others, as PX4 forwards between its
/// MAVLink links (MAV_x_FORWARD) and ArduPilot between its serial ports: everything except
/// what is addressed to the autopilot alone, to every peer but the one it came from.
fn forwarded(frame: &Frame, own_system: u8) -> bool {
    use mavlink::Message;
    let to_us = frame.message.target_system_id() == Some(own_system)
        && frame.message.target_component_id() == Some(super::AUTOPILOT_COMPONENT_ID);
    !to_us
}

fn handle_frame(sitl: &mut Sitl, frame: &Frame) {
    tracing::trace!(target: "sitl", message = mavlink::Message::message_name(&frame.message), sysid = frame.header.system_id, "received");
    sitl.handle(frame);
}

/// The SITL's task: what it did, or why it stopped.
pub type SitlTask = tokio::task::JoinHandle<Result<ServeSummary, ServeError>>;

/// The client's end of an in-process SITL.
#[derive(Debug)]
pub struct InProcess {
    /// Bytes to and from the vehicle; each chunk from it is one slice's messages.
    pub transport: Transport,
    /// In lockstep: send `()` once everything received so far has been handled (and
    /// answered): the vehicle does not advance until then. Dropping it ends the session.
    /// `None` when paced against the wall clock.
    pub handled: Option<mpsc::Sender<()>>,
    pub task: SitlTask,
}

impl InProcess {
    /// The daemon's link over this SITL (in lockstep when it is), and the SITL's task.
    ///
    /// # Errors
    /// [`LinkError`] if the link's tlog cannot be created.
    pub fn link(self, config: LinkConfig) -> Result<(Link, SitlTask), LinkError> {
        Ok((Link::over(config, self.transport, self.handled)?, self.task))
    }
}

/// Starts `sitl` paced at `speed` vehicle seconds per wall second, on the current tokio
/// runtime; it runs until `shutdown` resolves or the runtime ends.
pub fn in_process_paced(
    sitl: Sitl,
    speed: f64,
    seed: u64,
    shutdown: impl Future<Output = ()> + Send + 'static,
) -> InProcess {
    let (vehicle_end, client_end) = Transport::in_process_pair();
    let options = ServeOptions {
        signing_key: None,
        pacing: Pacing::RealTime { speed },
        record: None,
        duration_s: None,
        seed,
        truth: None,
    };
    InProcess {
        transport: client_end,
        handled: None,
        task: tokio::spawn(serve(sitl, vehicle_end, options, shutdown)),
    }
}

/// Starts `sitl` in lockstep with the caller, on the current tokio runtime.
pub fn in_process(sitl: Sitl, record: Option<PathBuf>, seed: u64) -> InProcess {
    let (vehicle_end, client_end) = Transport::in_process_pair();
    let (handled, acks) = mpsc::channel(1);
    let options = ServeOptions {
        signing_key: None,
        pacing: Pacing::Lockstep { handled: acks },
        record,
        duration_s: None,
        seed,
        truth: None,
    };
    let task = tokio::spawn(serve(sitl, vehicle_end, options, std::future::pending()));
    InProcess {
        transport: client_end,
        handled: Some(handled),
        task,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_stalled_machine_makes_the_vehicle_fall_behind_not_rush_to_catch_up() {
        let origin = Instant::now();
        // On schedule: 1 s of vehicle time at speed 5 is due 200 ms after the origin.
        let (same, due) = pace(origin, 1.0, 5.0, origin);
        assert_eq!((same, due), (origin, origin + Duration::from_millis(200)));
        // A little late: catch up.
        let late = origin + Duration::from_millis(210);
        assert_eq!(pace(origin, 1.0, 5.0, late).0, origin);
        // Stalled for half a second: the next slice is due just MAX_LAG ago, so the vehicle
        // goes on at its pace from here instead of running 2.5 s in one burst.
        let stalled = origin + Duration::from_millis(700);
        let (moved, due) = pace(origin, 1.0, 5.0, stalled);
        assert_eq!(due, stalled - MAX_LAG);
        assert_eq!(moved, origin + Duration::from_millis(480));
        let (_, next) = pace(moved, 1.004, 5.0, stalled);
        assert!(
            next > stalled - MAX_LAG,
            "the following slice waits its turn"
        );
    }
}
