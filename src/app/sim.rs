//! `falcon-companion sim`: the built-in SITL on a socket or serial port.

use std::path::PathBuf;

use anyhow::Context;

use super::say;
use super::{Failure, runtime};
use crate::link::Address;
use crate::link::transport::Transport;
use crate::sim::SimConfig;
use crate::sim::endpoint::server::{Pacing, ServeOptions, serve};
use crate::sim::endpoint::telemetry::REAL_LOG_STREAMS;
use crate::sim::endpoint::{Faults, Flavour, Home, Sitl, SitlConfig};
use crate::sim::environment::WindConfig;
use crate::sim::sensors::SensorNoise;

#[derive(Debug, clap::Args)]
pub struct SimArgs {
    /// Where to serve: udpin:HOST:PORT (clients connect with udpout:), udpout:, tcpin:,
    /// tcpout:, serial:PORT:BAUD. Port 0 picks a free port; the first line says which.
    #[arg(long, default_value = "udpin:127.0.0.1:14540", value_name = "ADDR")]
    pub listen: String,
    /// The autopilot to impersonate: px4 or ardupilot.
    #[arg(long, default_value = "px4")]
    pub autopilot: Flavour,
    /// Vehicle seconds per wall second (1 = real time).
    #[arg(long, default_value_t = 1.0)]
    pub speed: f64,
    /// Seed for wind, sensor noise and injected packet loss.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Steady wind N,E,D [m/s], e.g. --wind 3,0,0.
    #[arg(long, value_name = "N,E,D", value_parser = parse_wind)]
    pub wind: Option<[f64; 3]>,
    /// Home (where the local frame's origin is) as LAT,LON,ALT: degrees and metres above
    /// mean sea level, e.g. --home -35.363261,149.165230,584 (ArduPilot SITL's CMAC).
    /// Default: PX4 SITL's, 47.397742,8.545594,488.
    #[arg(long, value_name = "LAT,LON,ALT", value_parser = parse_home)]
    pub home: Option<Home>,
    /// Record every frame in and out to this .tlog.
    #[arg(long, value_name = "FILE.tlog")]
    pub record: Option<PathBuf>,
    /// Stop after this many seconds of vehicle time (default: run until SIGINT/SIGTERM).
    #[arg(long, value_name = "SECONDS")]
    pub duration: Option<f64>,
    /// The airframe to fly instead of the reference quad, as a TOML file of its keys
    /// (mass_kg, inertia_kg_m2, arm_length_m, thrust_coefficient, torque_coefficient,
    /// motor_time_constant_s, max_rotor_speed_rad_s, rotor_drag_coefficient, drag_area_m2,
    /// air_density_kg_m3; those left out are the reference's).
    #[arg(long, value_name = "FILE.toml")]
    pub airframe: Option<PathBuf>,
    /// Faults to inject, as a TOML file with keys packet_loss, latency_ms,
    /// refuse_mode_changes, tip_at_s, [motor_failure] at_s/motor/thrust_fraction, a
    /// scripted pilot: [pilot] takeoff_at_s/takeoff_m/offboard_at_s/release_at_s/
    /// handover_every_s/stick_at_s/position_pattern_at_s/manual_pattern_at_s, and changes
    /// to the vehicle: [payload] at_s/mass_fraction/offset_m, [motor_wear]
    /// start_s/ramp_s/motor/thrust_fraction, [efficiency_loss] at_s/thrust_fraction,
    /// [battery_sag] start_s/thrust_loss_per_min/min_thrust_fraction, [wind_change]
    /// at_s/steady_ned_m_s/ramp_s.
    // The comment above is the flag's --help, plain text: its TOML sections are no links.
    #[allow(rustdoc::broken_intra_doc_links)]
    #[arg(long, value_name = "FILE.toml")]
    pub faults: Option<PathBuf>,
    /// Drop this fraction of frames each way (0..1).
    #[arg(long, value_name = "FRACTION")]
    pub packet_loss: Option<f64>,
    /// Delay every frame each way by this many milliseconds.
    #[arg(long, value_name = "MS")]
    pub latency_ms: Option<f64>,
    /// Refuse every mode change.
    #[arg(long)]
    pub refuse_mode_changes: bool,
    /// Tip the vehicle past 45 degrees with a gust at this vehicle time, in seconds.
    #[arg(long, value_name = "SECONDS")]
    pub tip_at: Option<f64>,
    /// Reboot the autopilot at this vehicle time, in seconds.
    #[arg(long, value_name = "SECONDS")]
    pub reboot_at: Option<f64>,
    /// What the sensors and the estimator show: `gazebo` (a well-converged EKF in PX4's
    /// Gazebo, the default) or `real-log` (what a real flight log shows: the estimate 0.1 s
    /// behind the truth with wandering biases, vibration on the rates, position at 10 Hz
    /// and attitude at 20 Hz however fast they are asked for).
    #[arg(long, value_enum, default_value = "gazebo")]
    pub sensors: Sensors,
    /// Print the closing summary as one JSON object on stdout.
    #[arg(long)]
    pub json: bool,
    /// Sign with this MAVLink 2 key (32 bytes raw or 64 hex digits, mode 0600) and reject
    /// every frame without a valid signature, as a signed autopilot does.
    #[arg(long, value_name = "FILE")]
    pub signing_key: Option<PathBuf>,
    /// Serve nothing: fly the scripted demo flight (takeoff, hover, 60 m forward at 5 m/s,
    /// hover, land) in-process and print each phase's tracking error against the truth.
    #[arg(long)]
    pub demo: bool,
}

/// The sensor profiles of `sim --sensors`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum Sensors {
    Gazebo,
    RealLog,
}

fn three_numbers(text: &str, expected: &str) -> Result<[f64; 3], String> {
    let parts: Vec<f64> = text
        .split(',')
        .map(|p| p.trim().parse::<f64>())
        .collect::<Result<_, _>>()
        .map_err(|e| format!("{e}: expected {expected}"))?;
    <[f64; 3]>::try_from(parts).map_err(|_| format!("expected three numbers {expected}"))
}

fn parse_wind(text: &str) -> Result<[f64; 3], String> {
    three_numbers(text, "N,E,D in m/s, e.g. 3,0,0")
}

fn parse_home(text: &str) -> Result<Home, String> {
    let [latitude_deg, longitude_deg, altitude_m] = three_numbers(
        text,
        "LAT,LON,ALT in degrees and metres, e.g. 47.397742,8.545594,488",
    )?;
    let home = Home {
        latitude_deg,
        longitude_deg,
        altitude_m,
    };
    home.validate()?;
    Ok(home)
}

fn sim_faults(args: &SimArgs) -> anyhow::Result<Faults> {
    let mut faults = match &args.faults {
        Some(path) => {
            let text = std::fs::read_to_string(path)
                .with_context(|| format!("cannot read the faults file {}", path.display()))?;
            toml::from_str(&text)
                .with_context(|| format!("{} is not a valid faults file", path.display()))?
        }
        None => Faults::default(),
    };
    if let Some(loss) = args.packet_loss {
        faults.packet_loss = loss;
    }
    if let Some(latency) = args.latency_ms {
        faults.latency_ms = latency;
    }
    faults.refuse_mode_changes |= args.refuse_mode_changes;
    if args.tip_at.is_some() {
        faults.tip_at_s = args.tip_at;
    }
    if args.reboot_at.is_some() {
        faults.reboot_at_s = args.reboot_at;
    }
    faults.validate()?;
    Ok(faults)
}

pub(super) fn run_sim(args: &SimArgs) -> Result<(), Failure> {
    if args.demo {
        return super::demo::run_demo(args.seed, args.json);
    }
    let address: Address = args
        .listen
        .parse()
        .map_err(|e: crate::link::AddressError| Failure::usage(e.into()))?;
    if address == Address::Sim {
        return Err(Failure::usage(anyhow::anyhow!(
            "--listen sim: the in-process SITL has no address; give a socket or serial port"
        )));
    }
    if !(args.speed.is_finite() && args.speed > 0.0) {
        return Err(Failure::usage(anyhow::anyhow!(
            "--speed must be above zero (1 = real time), got {}",
            args.speed
        )));
    }
    let faults = sim_faults(args).map_err(Failure::usage)?;
    let signing_key = args
        .signing_key
        .as_deref()
        .map(crate::config::read_signing_key)
        .transpose()
        .map_err(|e| Failure::usage(e.into()))?;
    let (noise, stream_caps): (_, &'static [(u32, f64)]) = match args.sensors {
        Sensors::Gazebo => (SensorNoise::default(), &[]),
        Sensors::RealLog => (SensorNoise::REAL_LOG, &REAL_LOG_STREAMS),
    };
    let mut sim = SimConfig {
        seed: args.seed,
        noise,
        ..Default::default()
    };
    if let Some(path) = &args.airframe {
        let text = std::fs::read_to_string(path)
            .with_context(|| format!("cannot read the airframe file {}", path.display()))
            .map_err(Failure::usage)?;
        sim.airframe = toml::from_str(&text)
            .with_context(|| format!("{} is not a valid airframe file", path.display()))
            .map_err(Failure::usage)?;
    }
    if let Some(wind) = args.wind {
        sim.wind = WindConfig {
            steady_ned_m_s: wind,
            ..Default::default()
        };
    }
    let config = SitlConfig {
        sim,
        personality: args.autopilot,
        faults,
        home: args.home.unwrap_or_default(),
        stream_caps,
        ..Default::default()
    };
    let sitl = Sitl::new(config).map_err(|e| Failure::usage(e.into()))?;
    runtime()?.block_on(async {
        let transport = Transport::open(&address).await.map_err(|e| Failure::runtime(e.into()))?;
        let shown = match (&address, transport.local_addr()) {
            (Address::UdpIn(_), Some(local)) => Address::UdpIn(local).to_string(),
            (Address::TcpIn(_), Some(local)) => Address::TcpIn(local).to_string(),
            _ => address.to_string(),
        };
        super::emit(&format!("falcon-companion sim: {} SITL listening on {shown} (system {}, speed {}x, seed {})\n", args.autopilot, config.system_id, args.speed, args.seed))?;
        let options = ServeOptions { pacing: Pacing::RealTime { speed: args.speed }, record: args.record.clone(), duration_s: args.duration, seed: args.seed, truth: None, signing_key };
        let summary = serve(sitl, transport, options, shutdown_signal()).await.map_err(|e| Failure::runtime(e.into()))?;
        super::report(&summary, args.json, |summary, out| {
            say!(out,
                "sim stopped at t = {:.1} s: {} frames in, {} out, {} forwarded, {} dropped by fault injection, {} undecodable, {} rejected unsigned",
                summary.vehicle_time_s,
                summary.frames_in,
                summary.frames_out,
                summary.frames_forwarded,
                summary.dropped_by_fault,
                summary.decode.bad_crc + summary.decode.unknown_message + summary.decode.malformed,
                summary.rejected_unsigned
            );
        })?;
        Ok(())
    })
}

/// Resolves on SIGINT or SIGTERM (systemd's stop).
pub(super) async fn shutdown_signal() {
    let interrupt = tokio::signal::ctrl_c();
    #[cfg(unix)]
    {
        let mut terminate =
            match tokio::signal::unix::signal(tokio::signal::unix::SignalKind::terminate()) {
                Ok(signal) => signal,
                Err(error) => {
                    tracing::warn!(%error, "cannot listen for SIGTERM; only SIGINT stops the SITL");
                    if let Err(error) = interrupt.await {
                        tracing::error!(%error, "cannot listen for SIGINT");
                    }
                    return;
                }
            };
        tokio::select! {
            _ = interrupt => {}
            _ = terminate.recv() => {}
        }
    }
    #[cfg(not(unix))]
    if let Err(error) = interrupt.await {
        tracing::error!(%error, "cannot listen for SIGINT");
    }
}
