//! `falcon-companion sim --demo`: the scripted demo flight on the built-in simulator.

use std::time::Instant;

use anyhow::Context;

use super::Failure;
use super::say;
use crate::sim::mission::{DemoPlan, FlightReport, fly_demo};
use crate::sim::{Sim, SimConfig};

pub(super) fn run_demo(seed: u64, json: bool) -> Result<(), Failure> {
    let notice = format!(
        "falcon-companion: no vehicle given, flying the built-in SITL (quad-X, PX4-like controllers, seed {})",
        seed
    );
    if json {
        tracing::info!("{notice}");
    } else {
        super::emit(&format!("{notice}\n"))?;
    }
    let mut sim = Sim::new(SimConfig {
        seed,
        ..Default::default()
    })
    .map_err(|e| Failure::usage(e.into()))?;
    let wall = Instant::now();
    let report = fly_demo(&mut sim, &DemoPlan::default())
        .context("the demo flight failed")
        .map_err(Failure::runtime)?;
    let wall_s = wall.elapsed().as_secs_f64();
    let mut out = String::new();
    if json {
        let json = serde_json::json!({ "flight": report, "wall_s": wall_s });
        say!(out, "{json}");
    } else {
        print_flight(&report, wall_s, &mut out);
    }
    super::emit(&out)?;
    if report.landed {
        Ok(())
    } else {
        Err(Failure::runtime(anyhow::anyhow!(
            "the vehicle did not end the flight on the ground"
        )))
    }
}

fn print_flight(report: &FlightReport, wall_s: f64, out: &mut String) {
    say!(
        out,
        "{:<8} {:>9} {:>9} {:>11} {:>12} {:>11}",
        "phase",
        "time [s]",
        "pos RMS",
        "vel RMS",
        "max pos err",
        "peak speed"
    );
    for p in &report.phases {
        say!(
            out,
            "{:<8} {:>9.1} {:>7.3} m {:>7.3} m/s {:>10.3} m {:>7.2} m/s",
            p.name,
            p.duration_s,
            p.position_rms_m,
            p.velocity_rms_m_s,
            p.max_position_error_m,
            p.peak_speed_m_s
        );
    }
    let [n, e, d] = report.landing_position_ned_m;
    say!(
        out,
        "landed: {} at N {n:.2} E {e:.2} D {d:.2} m after {:.1} s of flight (simulated in {wall_s:.2} s, {:.0}x real time)",
        if report.landed { "yes" } else { "NO" },
        report.flight_time_s,
        report.flight_time_s / wall_s
    );
}
