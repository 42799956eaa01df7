//! `falcon-companion check`: is this vehicle set up for falcon-companion, and if not, what
//! to change.

use crate::telemetry::GRID_HZ;
use std::collections::BTreeMap;

use serde::Serialize;

use super::param_file::ParamFile;
use super::session::{Session, SessionError, TELEMETRY_HZ};
use super::{Flavour, VehicleStatus};
use crate::protocol::{ComponentId, SystemId};
use crate::telemetry::{Sample, Stream};
use nalgebra::Vector3;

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
    pub system_id: SystemId,
    pub component_id: ComponentId,
    pub mode: &'static str,
    pub armed: bool,
    /// Measured rates of the streams the model grid needs \[Hz].
    pub message_rates_hz: BTreeMap<&'static str, f64>,
    pub params: BTreeMap<&'static str, f64>,
    pub findings: Vec<Finding>,
    /// Where the vehicle differs from the parameter file given (`check --params`).
    pub param_differences: Vec<ParamDifference>,
    pub ready: bool,
}

/// One parameter that is not what the file says.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ParamDifference {
    pub name: String,
    /// None when the vehicle does not have it.
    pub vehicle: Option<f64>,
    pub file: f64,
    /// The file's comment: why the value matters.
    pub why: String,
}

/// Reads every parameter `file` names and lists those that differ from it.
async fn compare(
    session: &mut Session,
    flavour: Flavour,
    file: &ParamFile,
) -> Result<Vec<ParamDifference>, SessionError> {
    let mut out = Vec::new();
    for p in &file.params {
        let vehicle = match session.read_param(&p.name).await {
            Ok(wire) if p.integer && flavour == Flavour::Px4 => {
                Some(f64::from(wire.to_bits() as i32))
            }
            Ok(wire) => Some(f64::from(wire)),
            Err(SessionError::ParamUnavailable(_)) => None,
            Err(error) => return Err(error),
        };
        let same = vehicle.is_some_and(|v| (v - p.value).abs() <= 1e-4 * p.value.abs().max(1.0));
        if !same {
            out.push(ParamDifference {
                name: p.name.clone(),
                vehicle,
                file: p.value,
                why: p.why.clone(),
            });
        }
    }
    Ok(out)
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
) -> Vec<Finding> {
    let grid_hz = GRID_HZ;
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
/// Telemetry no vehicle has: a value that is not finite, or a position, speed, attitude or
/// rate beyond what a multirotor reaches. Each finding names the field and the message it
/// came in; `None` (no grid sample formed) is left to the rate findings.
pub fn telemetry_findings(sample: Option<&Sample>) -> Vec<Finding> {
    let Some(sample) = sample else {
        return Vec::new();
    };
    let state = &sample.state;
    let fields: [(&str, &str, &Vector3<f64>, f64); 5] = [
        ("position", "LOCAL_POSITION_NED", &state.position_ned_m, 1e6),
        (
            "velocity",
            "LOCAL_POSITION_NED",
            &state.velocity_body_m_s,
            150.0,
        ),
        ("attitude", "ATTITUDE", &state.euler_rad, 1e4),
        ("body rates", "ATTITUDE", &state.rates_body_rad_s, 100.0),
        (
            "applied rates",
            "ATTITUDE_TARGET",
            &sample.action.rates_rad_s,
            100.0,
        ),
    ];
    let mut out = Vec::new();
    for (what, message, value, limit) in fields {
        let text = if !value.iter().all(|v| v.is_finite()) {
            format!("{message} {what} is not finite ({value:?})")
        } else if value.amax() > limit {
            format!("{message} {what} {value:?} is beyond any multirotor (over {limit})")
        } else {
            continue;
        };
        out.push(Finding {
            severity: Severity::Error,
            text: format!("{text}: the autopilot's estimator or its MAVLink output is broken; do not fly until it reports sane values"),
        });
    }
    if !sample.action.thrust.is_finite() {
        out.push(Finding {
            severity: Severity::Error,
            text: format!(
                "ATTITUDE_TARGET thrust is not finite ({}): the autopilot's MAVLink output is broken",
                sample.action.thrust
            ),
        });
    }
    out
}

/// Identifies the vehicle, asks for the streams, measures them, and reads the parameters.
///
/// # Errors
/// [`SessionError`] if no autopilot answers or the link fails.
pub async fn check(
    session: &mut Session,
    identify_timeout: std::time::Duration,
    param_file: Option<&ParamFile>,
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
        ("attitude", Stream::Attitude),
        ("local_position", Stream::Position),
        ("attitude_target", Stream::Action),
    ]
    .into_iter()
    .map(|(name, source)| (name, session.resampler().stats(source).rate_hz))
    .collect();
    let mut all = findings_before;
    all.extend(findings(status.flavour, &params, &rates));
    all.extend(telemetry_findings(
        session.freshest().or_else(|| session.latest()),
    ));
    let mut param_differences = Vec::new();
    if let Some(file) = param_file {
        if file.flavour != status.flavour {
            all.push(Finding {
                severity: Severity::Error,
                text: format!(
                    "the parameter file is for {:?} but the vehicle is {:?}",
                    file.flavour, status.flavour
                ),
            });
        } else {
            param_differences = compare(session, status.flavour, file).await?;
            for d in &param_differences {
                let vehicle = d
                    .vehicle
                    .map_or_else(|| "missing".to_owned(), |v| v.to_string());
                all.push(Finding {
                    severity: Severity::Warning,
                    text: format!(
                        "{} is {vehicle}, the file says {}: {}",
                        d.name, d.file, d.why
                    ),
                });
            }
        }
    }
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
        param_differences,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ardupilot_without_guid_options_bit_3_is_not_ready_and_says_what_to_set() {
        let params = BTreeMap::from([("GUID_OPTIONS", 0.0), ("GUID_TIMEOUT", 3.0)]);
        let rates = BTreeMap::from([("attitude", 50.0)]);
        let found = findings(Flavour::Ardupilot, &params, &rates);
        assert_eq!(found.len(), 1);
        assert!(found[0].text.contains("set GUID_OPTIONS to 8"), "{found:?}");
    }

    #[test]
    fn telemetry_that_no_vehicle_has_is_an_error_naming_the_field() {
        let sane = Sample::held(
            1.0,
            crate::dynamics::EulerState::from_array(&[0.0; 12]),
            crate::telemetry::Action {
                rates_rad_s: Vector3::zeros(),
                thrust: 0.5,
            },
        );
        assert!(telemetry_findings(Some(&sane)).is_empty());
        let mut nan = sane;
        nan.state.euler_rad.x = f64::NAN;
        let found = telemetry_findings(Some(&nan));
        assert_eq!(found.len(), 1, "{found:?}");
        assert!(
            found[0].text.contains("ATTITUDE attitude is not finite"),
            "{found:?}"
        );
        let mut far = sane;
        far.state.position_ned_m.x = 1e30;
        let found = telemetry_findings(Some(&far));
        assert!(
            found[0].text.contains("LOCAL_POSITION_NED position"),
            "{found:?}"
        );
        assert!(found.iter().all(|f| f.severity == Severity::Error));
    }

    #[test]
    fn slow_streams_and_dangerous_failsafes_are_errors() {
        let params = BTreeMap::from([("COM_OBL_RC_ACT", 7.0), ("COM_OF_LOSS_T", 1.0)]);
        let rates = BTreeMap::from([("attitude", 50.0), ("local_position", 4.0)]);
        let found = findings(Flavour::Px4, &params, &rates);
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
