//! MAVLink framing: messages to bytes, and bytes (from any transport, in any chunking) back
//! to messages, counting everything that did not decode instead of swallowing it.

use crate::protocol::dialect::MavMessage;
use mavlink::{MAVLinkV1MessageRaw, MAVLinkV2MessageRaw, MavHeader, MavlinkVersion, Message};

const STX_V1: u8 = 0xFE;
const STX_V2: u8 = 0xFD;
const V1_HEADER: usize = 6;
const V2_HEADER: usize = 10;
const CHECKSUM: usize = 2;
const SIGNATURE: usize = 13;
const IFLAG_SIGNED: u8 = 0x01;

/// A decoded frame.
#[derive(Debug, Clone, PartialEq)]
pub struct Frame {
    pub version: MavlinkVersion,
    pub header: MavHeader,
    pub message: MavMessage,
    /// The frame's bytes as they arrived (for the tlog and signature checks); empty when
    /// the decoder was told not to keep them.
    pub raw: Vec<u8>,
}

/// Counts of what did not decode.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Serialize, serde::Deserialize)]
#[serde(default)]
pub struct DecodeStats {
    pub frames: u64,
    /// Bytes skipped while looking for a start-of-frame marker.
    pub garbage_bytes: u64,
    pub bad_crc: u64,
    /// Frames whose message id is not in the dialect.
    pub unknown_message: u64,
    /// Frames that passed the CRC but whose payload did not parse.
    pub malformed: u64,
}

impl DecodeStats {
    /// Adds `other`'s counts.
    pub fn add(&mut self, other: &Self) {
        self.frames += other.frames;
        self.garbage_bytes += other.garbage_bytes;
        self.bad_crc += other.bad_crc;
        self.unknown_message += other.unknown_message;
        self.malformed += other.malformed;
    }
}

/// Incremental decoder: push bytes as they come, pull frames.
#[derive(Debug)]
pub struct Decoder {
    buffer: Vec<u8>,
    /// Where the unread bytes of `buffer` begin.
    start: usize,
    /// Keep each frame's bytes in [`Frame::raw`] (for a tlog or a signature check).
    keep_raw: bool,
    stats: DecodeStats,
}

/// Outcome of looking at the head of the buffer. Short-lived and moved once, so the frame
/// travels unboxed: boxing it cost a third of the decoder's throughput.
#[allow(clippy::large_enum_variant)]
enum Head {
    NeedMore,
    Skip(usize),
    Frame(Frame, usize),
}

impl Decoder {
    /// A decoder that keeps each frame's bytes only when `keep_raw`.
    pub fn new(keep_raw: bool) -> Self {
        Self {
            buffer: Vec::new(),
            start: 0,
            keep_raw,
            stats: DecodeStats::default(),
        }
    }

    pub fn push(&mut self, bytes: &[u8]) {
        // Consumed bytes are dropped here, in one move, rather than frame by frame.
        if self.start > 0 {
            self.buffer.drain(..self.start);
            self.start = 0;
        }
        self.buffer.extend_from_slice(bytes);
    }

    pub fn stats(&self) -> DecodeStats {
        self.stats
    }

    /// The next whole frame in the buffer, if any.
    pub fn next_frame(&mut self) -> Option<Frame> {
        loop {
            match self.head() {
                Head::NeedMore => return None,
                Head::Skip(n) => self.start += n,
                Head::Frame(frame, n) => {
                    self.start += n;
                    self.stats.frames += 1;
                    return Some(frame);
                }
            }
        }
    }

    /// Drops the buffered partial frame (a datagram boundary ends any frame).
    pub fn clear_partial(&mut self) {
        self.stats.garbage_bytes += (self.buffer.len() - self.start) as u64;
        self.buffer.clear();
        self.start = 0;
    }

    fn head(&mut self) -> Head {
        let pending = &self.buffer[self.start..];
        if pending.is_empty() {
            return Head::NeedMore;
        }
        let Some(start) = pending.iter().position(|&b| b == STX_V1 || b == STX_V2) else {
            self.stats.garbage_bytes += pending.len() as u64;
            return Head::Skip(pending.len());
        };

        if start > 0 {
            self.stats.garbage_bytes += start as u64;
            return Head::Skip(start);
        }
        let b = &self.buffer[self.start..];
        let (version, header_len) = if b[0] == STX_V2 {
            (MavlinkVersion::V2, V2_HEADER)
        } else {
            (MavlinkVersion::V1, V1_HEADER)
        };
        if b.len() < header_len {
            return Head::NeedMore;
        }
        let payload_len = usize::from(b[1]);
        let signed = version == MavlinkVersion::V2 && b[2] & IFLAG_SIGNED != 0;
        let total = header_len + payload_len + CHECKSUM + if signed { SIGNATURE } else { 0 };
        if b.len() < total {
            return Head::NeedMore;
        }
        let (header, id) = match version {
            MavlinkVersion::V2 => (
                MavHeader {
                    sequence: b[4],
                    system_id: u32::from(b[5]),
                    component_id: b[6],
                },
                u32::from_le_bytes([b[7], b[8], b[9], 0]),
            ),
            MavlinkVersion::V1 => (
                MavHeader {
                    sequence: b[2],
                    system_id: u32::from(b[3]),
                    component_id: b[4],
                },
                u32::from(b[5]),
            ),
        };
        let crc_end = header_len + payload_len;
        let expected = mavlink::calculate_crc(&b[1..crc_end], MavMessage::extra_crc(id));
        let received = u16::from_le_bytes([b[crc_end], b[crc_end + 1]]);
        if expected != received {
            // An id the dialect does not know has no CRC_EXTRA to check against: it may be
            // a real message we do not know, or noise that looked like a header. Either way
            // skip only the marker, so a real frame hiding inside is still found.
            let unknown = matches!(
                MavMessage::parse(version, id, &[]),
                Err(mavlink::error::ParserError::UnknownMessage { .. })
            );
            if unknown {
                self.stats.unknown_message += 1;
            } else {
                self.stats.bad_crc += 1;
            }
            return Head::Skip(1);
        }
        match MavMessage::parse(version, id, &b[header_len..crc_end]) {
            Ok(message) => Head::Frame(
                Frame {
                    version,
                    header,
                    message,
                    raw: if self.keep_raw {
                        b[..total].to_vec()
                    } else {
                        Vec::new()
                    },
                },
                total,
            ),

            Err(_) => {
                self.stats.malformed += 1;
                Head::Skip(total)
            }
        }
    }
}

/// Serialises `message` from `header` as a MAVLink 1 or 2 frame.
pub fn encode(version: MavlinkVersion, header: MavHeader, message: &MavMessage) -> Vec<u8> {
    match version {
        MavlinkVersion::V2 => {
            let mut raw = MAVLinkV2MessageRaw::new();
            raw.serialize_message(header, message);
            raw.raw_bytes().to_vec()
        }
        MavlinkVersion::V1 => {
            let mut raw = MAVLinkV1MessageRaw::new();
            raw.serialize_message(header, message);
            raw.raw_bytes().to_vec()
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::protocol::dialect::{HEARTBEAT_DATA, PARAM_REQUEST_LIST_DATA};

    fn header(sequence: u8) -> MavHeader {
        MavHeader {
            system_id: 1,
            component_id: 1,
            sequence,
        }
    }

    fn heartbeat() -> MavMessage {
        MavMessage::HEARTBEAT(HEARTBEAT_DATA {
            custom_mode: 0x0304_0000,
            ..Default::default()
        })
    }

    #[test]
    fn frames_survive_any_chunking_in_both_versions() {
        let mut bytes = encode(MavlinkVersion::V2, header(1), &heartbeat());
        bytes.extend(encode(MavlinkVersion::V1, header(2), &heartbeat()));
        bytes.extend(encode(
            MavlinkVersion::V2,
            header(3),
            &MavMessage::PARAM_REQUEST_LIST(PARAM_REQUEST_LIST_DATA {
                target_system: 1,
                target_component: 1,
            }),
        ));
        let mut decoder = Decoder::default();
        let mut frames = Vec::new();
        for chunk in bytes.chunks(5) {
            decoder.push(chunk);
            while let Some(frame) = decoder.next_frame() {
                frames.push(frame);
            }
        }
        assert_eq!(frames.len(), 3);
        assert_eq!(frames[0].message, heartbeat());
        assert_eq!(frames[1].version, MavlinkVersion::V1);
        assert_eq!(frames[2].header.sequence, 3);
        assert_eq!(decoder.stats().frames, 3);
    }

    #[test]
    fn garbage_and_corrupt_frames_are_counted_and_skipped() {
        let good = encode(MavlinkVersion::V2, header(7), &heartbeat());
        let mut corrupt = good.clone();
        corrupt[12] ^= 0xFF;
        let mut bytes = vec![0x00, 0x42, 0x13];
        bytes.extend(&corrupt);
        bytes.extend(&good);
        let mut decoder = Decoder::default();
        decoder.push(&bytes);
        let frame = decoder
            .next_frame()
            .expect("the good frame after the corrupt one");
        assert_eq!(frame.header.sequence, 7);
        assert!(decoder.next_frame().is_none());
        let stats = decoder.stats();
        assert_eq!(stats.bad_crc, 1);
        assert!(stats.garbage_bytes >= 3);
    }

    #[test]
    fn unknown_message_ids_are_counted() {
        let mut bytes = encode(MavlinkVersion::V2, header(1), &heartbeat());
        bytes[7] = 0xAA; // message id 0x??_??AA: not in the common dialect
        bytes[8] = 0xBB;
        let mut decoder = Decoder::default();
        decoder.push(&bytes);
        assert!(decoder.next_frame().is_none());
        assert_eq!(decoder.stats().unknown_message, 1);
    }
}

/// Why a received frame was refused.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Rejection {
    /// It carries no signature.
    Unsigned,
    /// Its signature is not ours: another key, or a timestamp older than one already seen
    /// from its sender (a replay).
    Signature,
}

/// MAVLink 2 message signing with a shared 32-byte key.
pub struct Signer {
    data: mavlink::SigningData,
    allow_unsigned: bool,
}

impl std::fmt::Debug for Signer {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("Signer { key: <secret> }")
    }
}

impl Signer {
    /// Signs what we send; accepts unsigned frames only when `allow_unsigned` (an autopilot
    /// that has not been given the key yet).
    pub fn new(key: [u8; 32], link_id: u8, allow_unsigned: bool) -> Self {
        Self {
            data: mavlink::SigningData::from_config(mavlink::SigningConfig::new(
                key,
                link_id,
                true,
                allow_unsigned,
            )),
            allow_unsigned,
        }
    }

    /// Serialises and signs `message` (always MAVLink 2).
    pub fn encode(&self, header: MavHeader, message: &MavMessage) -> Vec<u8> {
        let mut raw = MAVLinkV2MessageRaw::new();
        raw.serialize_message_for_signing(header, message);
        self.data.sign_message(&mut raw);
        raw.raw_bytes().to_vec()
    }

    /// Whether a received frame passes the signature check.
    pub fn verify(&self, frame: &Frame) -> bool {
        self.check(frame).is_ok()
    }

    /// A received frame's signature check, and why it failed.
    ///
    /// # Errors
    /// [`Rejection::Unsigned`] for a frame without a signature (MAVLink 1 cannot carry
    /// one) where unsigned frames are refused, [`Rejection::Signature`] for one whose
    /// signature is not ours.
    pub fn check(&self, frame: &Frame) -> Result<(), Rejection> {
        // MAVLink 2's incompat_flags bit 0: the frame carries a signature.
        let signed =
            frame.version == MavlinkVersion::V2 && frame.raw.get(2).is_some_and(|f| f & 1 == 1);
        if !signed {
            return if self.allow_unsigned {
                Ok(())
            } else {
                Err(Rejection::Unsigned)
            };
        }
        let mut raw = MAVLinkV2MessageRaw::new();
        let len = frame.raw.len().min(raw.as_mut_slice().len());
        raw.as_mut_slice()[..len].copy_from_slice(&frame.raw[..len]);
        if self.data.verify_signature(&raw) {
            Ok(())
        } else {
            Err(Rejection::Signature)
        }
    }
}

#[cfg(test)]
mod signing_tests {
    use super::*;

    fn decode_one(bytes: &[u8]) -> Frame {
        let mut decoder = Decoder::default();
        decoder.push(bytes);
        decoder.next_frame().expect("a frame")
    }

    #[test]
    fn signed_frames_verify_with_the_key_and_fail_without_it() {
        let ours = Signer::new([7; 32], 1, false);
        let theirs = Signer::new([9; 32], 1, false);
        let message = MavMessage::HEARTBEAT(Default::default());
        let frame = decode_one(&ours.encode(
            MavHeader {
                system_id: 1,
                component_id: 191,
                sequence: 0,
            },
            &message,
        ));
        assert_eq!(frame.message, message);
        assert!(ours.verify(&frame));
        assert!(!theirs.verify(&frame));
        let unsigned = decode_one(&encode(MavlinkVersion::V2, MavHeader::default(), &message));
        assert!(!ours.verify(&unsigned));
        assert!(Signer::new([7; 32], 1, true).verify(&unsigned));
    }
}

impl Default for Decoder {
    /// Keeps the raw bytes.
    fn default() -> Self {
        Self::new(true)
    }
}
