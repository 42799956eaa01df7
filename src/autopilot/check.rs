//! `falcon-companion check`: is this vehicle set up for falcon-companion, and if not, what
//! to change.

use std::collections::BTreeMap;

use serde::Serialize;

use super::session::{Session, SessionError, TELEMETRY_HZ};
use super::{Flavour, VehicleStatus};
use crate::telemetry::Source;

/// How long telemetry rates are measured for [s of vehicle time].
const MEASURE_S: f64 = 3.0;

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum Severity {
    /// falcon-companion will refuse to fly until this is fixed.
    Error,
    /// It will fly, but not as well or as safely as it could.
    Warning,
}

#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Finding {
    pub severity: Severity,
    pub text: String,
}

/// Everything `check` reports.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct CheckReport {
    pub autopilot: Flavour,
    pub system_id: u8,
    pub component_id: u8,
    pub mode: &'static str,
    pub armed: bool,
    /// Measured rates of the streams the model grid needs [Hz].
    pub message_rates_hz: BTreeMap<&'static str, f64>,
    pub params: BTreeMap<&'static str, f64>,
    pub findings: Vec<Finding>,
    pub ready: bool,
}

/// The parameters `check` reads, per flavour.
fn params_to_read(flavour: Flavour) -> &'static [&'static str] {
    match flavour {
        Flavour::Px4 => &["COM_OF_LOSS_T", "COM_OBL_RC_ACT"],
        Flavour::Ardupilot => &["GUID_OPTIONS", "GUID_TIMEOUT"],
    }
}

/// PX4 int32 parameters travel byte-wise in the float field.
fn decode(flavour: Flavour, name: &str, wire: f32) -> f64 {
    match (flavour, name) {
        (Flavour::Px4, "COM_OBL_RC_ACT") => f64::from(wire.to_bits() as i32),
        _ => f64::from(wire),
    }
}

/// What is wrong with these settings and rates, and what to do about it.
pub fn findings(
    flavour: Flavour,
    params: &BTreeMap<&'static str, f64>,
    rates_hz: &BTreeMap<&'static str, f64>,
    grid_hz: f64,
) -> Vec<Finding> {
    let mut out = Vec::new();
    let mut note = |severity, text: String| out.push(Finding { severity, text });
    match flavour {
        Flavour::Px4 => {
            if let Some(&action) = params.get("COM_OBL_RC_ACT")
                && action as i32 >= 6
            {
                note(
                    Severity::Error,
                    format!(
                        "COM_OBL_RC_ACT = {action}: losing the offboard stream would terminate or disarm in the air; set it to 5 (Hold) or 0 (Position)"
                    ),
                );
            }
            if let Some(&loss) = params.get("COM_OF_LOSS_T")
                && loss > 2.0
            {
                note(
                    Severity::Warning,
                    format!(
                        "COM_OF_LOSS_T = {loss} s: the autopilot waits that long before taking over when the stream stops; 0.5 to 1 s is safer"
                    ),
                );
            }
        }
        Flavour::Ardupilot => {
            if let Some(&options) = params.get("GUID_OPTIONS")
                && options as u32 & 8 == 0
            {
                note(
                    Severity::Error,
                    format!(
                        "GUID_OPTIONS = {options}: bit 3 (8) is clear, so SET_ATTITUDE_TARGET thrust would be read as a climb rate; set GUID_OPTIONS to {}",
                        options as u32 | 8
                    ),
                );
            }
            if let Some(&timeout) = params.get("GUID_TIMEOUT")
                && timeout > 3.0
            {
                note(
                    Severity::Warning,
                    format!(
                        "GUID_TIMEOUT = {timeout} s: the vehicle keeps the last rate command that long if the stream stops; 1 to 3 s is safer"
                    ),
                );
            }
        }
    }
    for (name, rate) in rates_hz {
        if *rate < grid_hz {
            note(
                Severity::Error,
                format!(
                    "{name} arrives at {rate:.1} Hz, below the {grid_hz:.0} Hz model grid; the autopilot refused or ignored SET_MESSAGE_INTERVAL (on ArduPilot raise SRn_ rates, on PX4 check the MAVLink mode of this port)"
                ),
            );
        }
    }
    out
}
/// Identifies the vehicle, asks for the streams, measures them, and reads the parameters.
///
/// # Errors
/// [`SessionError`] if no autopilot answers or the link fails.
pub async fn check(
    session: &mut Session,
    grid_hz: f64,
    identify_timeout: std::time::Duration,
) -> Result<CheckReport, SessionError> {
    let status: VehicleStatus = session.identify(identify_timeout).await?;
    let mut findings_before = Vec::new();
    if let Err(error) = session.configure_streams().await {
        findings_before.push(Finding {
            severity: Severity::Error,
            text: format!("could not set the message intervals at {TELEMETRY_HZ} Hz: {error}"),
        });
    }
    session.run_for(MEASURE_S).await?;
    let mut params = BTreeMap::new();
    for &name in params_to_read(status.flavour) {
        match session.read_param(name).await {
            Ok(wire) => {
                params.insert(name, decode(status.flavour, name, wire));
            }
            Err(error) => findings_before.push(Finding {
                severity: Severity::Warning,
                text: error.to_string(),
            }),
        }
    }
    let rates = [
        ("attitude", Source::Attitude),
        ("local_position", Source::Position),
        ("attitude_target", Source::Action),
    ]
    .into_iter()
    .map(|(name, source)| (name, session.resampler().stats(source).rate_hz))
    .collect();
    let mut all = findings_before;
    all.extend(findings(status.flavour, &params, &rates, grid_hz));
    let status = *session.status().unwrap_or(&status);
    Ok(CheckReport {
        autopilot: status.flavour,
        system_id: status.system_id,
        component_id: status.component_id,
        mode: status.mode_name,
        armed: status.armed,
        message_rates_hz: rates,
        params,
        ready: all.iter().all(|f| f.severity != Severity::Error),
        findings: all,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ardupilot_without_guid_options_bit_3_is_not_ready_and_says_what_to_set() {
        let params = BTreeMap::from([("GUID_OPTIONS", 0.0), ("GUID_TIMEOUT", 3.0)]);
        let rates = BTreeMap::from([("attitude", 50.0)]);
        let found = findings(Flavour::Ardupilot, &params, &rates, 20.0);
        assert_eq!(found.len(), 1);
        assert!(found[0].text.contains("set GUID_OPTIONS to 8"), "{found:?}");
    }

    #[test]
    fn slow_streams_and_dangerous_failsafes_are_errors() {
        let params = BTreeMap::from([("COM_OBL_RC_ACT", 7.0), ("COM_OF_LOSS_T", 1.0)]);
        let rates = BTreeMap::from([("attitude", 50.0), ("local_position", 4.0)]);
        let found = findings(Flavour::Px4, &params, &rates, 20.0);
        assert_eq!(
            found
                .iter()
                .filter(|f| f.severity == Severity::Error)
                .count(),
            2,
            "{found:?}"
        );
    }
}
