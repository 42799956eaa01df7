//! `falcon-companion check`: preflight report on a vehicle.

use std::path::PathBuf;

use super::say;
use super::{Failure, link_config, with_vehicle};
use crate::autopilot::check::{CheckReport, Severity, check};
use crate::link::Address;

#[derive(Debug, clap::Args)]
pub struct CheckArgs {
    /// Seconds to wait for the autopilot's first heartbeat.
    #[arg(long, default_value_t = 10.0)]
    pub timeout: f64,
    /// Compare the vehicle's parameters with this file (firmware-params/*.params for PX4,
    /// *.parm for ArduPilot) and say what differs.
    #[arg(long, value_name = "FILE")]
    pub params: Option<PathBuf>,
    /// Print one JSON object on stdout instead of the report.
    #[arg(long)]
    pub json: bool,
}

pub(super) fn run_check(
    address: Address,
    data_dir: Option<PathBuf>,
    settings: &crate::config::Config,
    args: &CheckArgs,
) -> Result<(), Failure> {
    if !(args.timeout.is_finite() && args.timeout > 0.0) {
        return Err(Failure::usage(anyhow::anyhow!(
            "--timeout must be above zero seconds"
        )));
    }
    let param_file = args
        .params
        .as_deref()
        .map(crate::autopilot::param_file::read)
        .transpose()
        .map_err(|e| Failure::usage(e.into()))?;
    let config = link_config(address, data_dir, settings)?;
    let timeout = std::time::Duration::from_secs_f64(args.timeout);
    let report = with_vehicle(
        config,
        Default::default(),
        "stopping the check",
        async |session, _| Ok(check(session, timeout, param_file.as_ref()).await?),
    )?;
    super::report(&report, args.json, print_check)?;
    if report.ready {
        Ok(())
    } else {
        Err(Failure::runtime(anyhow::anyhow!(
            "the vehicle is not ready for falcon-companion (see the findings above)"
        )))
    }
}

fn print_check(report: &CheckReport, out: &mut String) {
    say!(
        out,
        "autopilot: {} (system {}, component {}), mode {}, {}",
        report.autopilot,
        report.system_id,
        report.component_id,
        report.mode,
        if report.armed { "armed" } else { "disarmed" }
    );
    for (name, rate) in &report.message_rates_hz {
        say!(out, "  {name:<16} {rate:>6.1} Hz");
    }
    for (name, value) in &report.params {
        say!(out, "  {name:<16} {value}");
    }
    if report.findings.is_empty() {
        say!(out, "ready: yes");
    } else {
        for finding in &report.findings {
            say!(
                out,
                "{}: {}",
                if finding.severity == Severity::Error {
                    "ERROR"
                } else {
                    "warning"
                },
                finding.text
            );
        }
        say!(out, "ready: {}", if report.ready { "yes" } else { "NO" });
    }
}
