//! A transition record's payload, in every format version that wrote one.

use crate::replay::{Source, Transition};
use crate::telemetry::Measured;

pub(super) fn encode_transition(t: &Transition) -> Vec<u8> {
    let mut out = Vec::with_capacity(160);
    for v in [t.time_s]
        .iter()
        .chain(&t.state)
        .chain(&t.action)
        .chain([t.dt_s].iter())
    {
        out.extend_from_slice(&v.to_le_bytes());
    }
    out.push(t.source.code());
    out.extend_from_slice(&t.segment.to_le_bytes());
    out.extend_from_slice(&t.measured.missing_bits().to_le_bytes());
    out.push(u8::from(t.saturated));
    out
}

/// A transition's payload: 18 f64, the source, the segment, then (from version 3) the
/// components not measured (a u16, bit `i` for state component `i`) and saturation (a u8).
pub(super) const TRANSITION_V2_BYTES: usize = 18 * 8 + 1 + 4;

pub(super) fn decode_transition(payload: &[u8]) -> Option<Transition> {
    let (missing, saturated) = match payload.len() {
        TRANSITION_V2_BYTES => (0, false),
        n if n == TRANSITION_V2_BYTES + 3 => {
            let marks = &payload[TRANSITION_V2_BYTES..];
            (u16::from_le_bytes([marks[0], marks[1]]), marks[2] != 0)
        }
        _ => return None,
    };
    let f = |i: usize| f64::from_le_bytes(payload[i * 8..i * 8 + 8].try_into().expect("8 bytes"));
    let mut state = [0.0; 12];
    let mut action = [0.0; 4];
    for (i, s) in state.iter_mut().enumerate() {
        *s = f(1 + i);
    }
    for (i, a) in action.iter_mut().enumerate() {
        *a = f(13 + i);
    }
    let source = Source::from_code(payload[144])?;
    let segment = u32::from_le_bytes(payload[145..149].try_into().expect("4 bytes"));
    Some(Transition {
        time_s: f(0),
        state,
        action,
        dt_s: f(17),
        source,
        segment,
        measured: Measured::from_missing_bits(missing),
        saturated,
    })
}
