//! The link's counters: what it heard, sent, refused and could not decode.

use super::DecodeStats;

/// Counters of the link.
#[derive(Debug, Clone, Copy, Default, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(default)]
pub struct LinkStats {
    pub frames_in: u64,
    pub frames_out: u64,
    /// Frames refused by signing (`link.signing_key_file`): without a signature, and with
    /// one that is not ours (another key, a stale timestamp).
    pub unsigned_dropped: u64,
    pub bad_signature_dropped: u64,
    /// The system and component the newest refused frame came from.
    pub dropped_from: Option<(u32, u32)>,
    pub send_dropped: u64,
    pub reconnects: u64,
    pub decode: DecodeStats,
}

impl LinkStats {
    /// Adds `other`'s counts (another connection's); the newest refused sender wins.
    pub fn add(&mut self, other: &Self) {
        self.frames_in += other.frames_in;
        self.frames_out += other.frames_out;
        self.unsigned_dropped += other.unsigned_dropped;
        self.bad_signature_dropped += other.bad_signature_dropped;
        self.dropped_from = other.dropped_from.or(self.dropped_from);
        self.send_dropped += other.send_dropped;
        self.reconnects += other.reconnects;
        self.decode.add(&other.decode);
    }
}
