//! After the flight: results and errors for the ground station, best effort (the link may
//! be what failed, and nothing here may turn a finished run into a failed one).

use crate::protocol::dialect::MavSeverity;

use super::ground::named_value;
use crate::autopilot::session::{Report, Session};

/// One result to show: NAMED_VALUE_FLOAT figures (names at most 10 characters) for the
/// ground station's graphs, and a STATUSTEXT line.
#[derive(Debug, Clone, PartialEq)]
pub struct Summary {
    pub figures: Vec<(String, f64)>,
    pub line: String,
}

/// Sends every result, then keeps the session going for a second of vehicle time so
/// they go out.
pub async fn results(session: &mut Session, results: &[Summary]) {
    let time_boot_ms = (session.vehicle_time_s() * 1e3) as u32;
    for result in results {
        let mut sent = Ok(());
        for (name, value) in &result.figures {
            sent = sent.and(session.report(Report::NamedValue(named_value(
                time_boot_ms,
                name,
                *value,
            ))));
        }
        let sent = sent.and(session.announce(MavSeverity::MAV_SEVERITY_INFO, &result.line));
        if let Err(error) = sent {
            tracing::warn!(%error, "could not tell the ground station: {}", result.line);
        }
    }
    if let Err(error) = session.run_for(1.0).await {
        tracing::debug!(%error, "the link ended before the results went out");
    }
}

/// An error for the ground station.
pub fn error(session: &mut Session, text: &str) {
    if let Err(error) = session.announce(MavSeverity::MAV_SEVERITY_ERROR, text) {
        tracing::debug!(%error, "could not tell the ground station: {text}");
    }
}
