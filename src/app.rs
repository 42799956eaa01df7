//! Wiring: turns the parsed command line into work and reports it.

use std::fmt;
use std::io::Write;
use std::path::PathBuf;
use std::time::Instant;

use anyhow::Context;
use clap::{Parser, Subcommand, ValueEnum};

use crate::autopilot::check::{CheckReport, check};
use crate::autopilot::session::Session;
use crate::bench;
use crate::link::Address;
use crate::link::transport::Transport;
use crate::link::{Link, LinkConfig};
use crate::sim::endpoint::server::{Pacing, ServeOptions, serve};
use crate::sim::endpoint::{Faults, Flavour, Sitl, SitlConfig};
use crate::sim::environment::WindConfig;
use crate::sim::mission::{DemoPlan, FlightReport, fly_demo};
use crate::sim::{Sim, SimConfig};

/// falcon-companion: learns a multirotor's dynamics in flight over MAVLink.
#[derive(Debug, Parser)]
#[command(version, about)]
pub struct Cli {
    /// The vehicle: udpin:HOST:PORT (or udp:), udpout:, tcpin:, tcpout:,
    /// serial:PORT:BAUD, or sim (the built-in SITL, the default when left out).
    #[arg(long, global = true, value_name = "ADDR")]
    pub connect: Option<String>,
    /// Where recorded data goes (the link's tlog among it).
    #[arg(long, global = true, value_name = "DIR")]
    pub data_dir: Option<PathBuf>,
    #[command(subcommand)]
    pub command: Option<Command>,
}

#[derive(Debug, Subcommand)]
pub enum Command {
    /// (default) Fly the vehicle: at this stage, the scripted takeoff / hover / forward /
    /// hover / land on the built-in SITL, with the tracking error of each phase.
    Run(RunArgs),
    /// Serve the built-in SITL over MAVLink, as PX4 (or ArduCopter) SITL does.
    Sim(SimArgs),
    /// Preflight: connect, identify, and report whether the vehicle is set up right (exit
    /// code 0 ready, 1 not ready or unreachable).
    Check(CheckArgs),
    /// Benchmark figures beside their baseline.
    Bench(BenchArgs),
}

#[derive(Debug, clap::Args)]
pub struct CheckArgs {
    /// Seconds to wait for the autopilot's first heartbeat.
    #[arg(long, default_value_t = 10.0)]
    pub timeout: f64,
    /// Print one JSON object on stdout instead of the report.
    #[arg(long)]
    pub json: bool,
}

#[derive(Debug, clap::Args)]
pub struct SimArgs {
    /// Where to serve: udpin:HOST:PORT (clients connect with udpout:), udpout:, tcpin:,
    /// tcpout:, serial:PORT:BAUD. Port 0 picks a free port; the first line says which.
    #[arg(long, default_value = "udpin:127.0.0.1:14540", value_name = "ADDR")]
    pub listen: String,
    /// The autopilot to impersonate.
    #[arg(long, value_enum, default_value_t = Flavour::Px4)]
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
    /// Record every frame in and out to this .tlog.
    #[arg(long, value_name = "FILE.tlog")]
    pub record: Option<PathBuf>,
    /// Stop after this many seconds of vehicle time (default: run until SIGINT/SIGTERM).
    #[arg(long, value_name = "SECONDS")]
    pub duration: Option<f64>,
    /// Faults to inject, as a TOML file with keys packet_loss, latency_ms,
    /// refuse_mode_changes, tip_at_s, [motor_failure] at_s/motor/thrust_fraction.
    #[arg(long, value_name = "FILE.toml")]
    pub faults: Option<PathBuf>,
    /// Drop this fraction of frames each way (0..1).
    #[arg(long, value_name = "FRACTION")]
    pub packet_loss: Option<f64>,
    /// Delay every frame each way by this much [ms].
    #[arg(long, value_name = "MS")]
    pub latency_ms: Option<f64>,
    /// Refuse every mode change.
    #[arg(long)]
    pub refuse_mode_changes: bool,
    /// Tip the vehicle past 45 degrees with a gust at this vehicle time [s].
    #[arg(long, value_name = "SECONDS")]
    pub tip_at: Option<f64>,
    /// Reboot the autopilot at this vehicle time [s].
    #[arg(long, value_name = "SECONDS")]
    pub reboot_at: Option<f64>,
    /// Print the closing summary as one JSON object on stdout.
    #[arg(long)]
    pub json: bool,
}

fn parse_wind(text: &str) -> Result<[f64; 3], String> {
    let parts: Vec<f64> = text
        .split(',')
        .map(|p| p.trim().parse::<f64>())
        .collect::<Result<_, _>>()
        .map_err(|e| format!("{e}: expected N,E,D in m/s, e.g. 3,0,0"))?;
    <[f64; 3]>::try_from(parts)
        .map_err(|_| "expected three numbers N,E,D in m/s, e.g. 3,0,0".to_owned())
}

#[derive(Debug, Default, clap::Args)]
pub struct RunArgs {
    /// Seed for the simulator's wind and sensor noise.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Print one JSON object on stdout instead of the table.
    #[arg(long)]
    pub json: bool,
}

#[derive(Debug, clap::Args)]
pub struct BenchArgs {
    /// What to measure.
    pub target: BenchTarget,
    /// Vehicle seconds per timed run (sim: default 300; link: seconds of offboard hover
    /// whose turnarounds are timed, default 10).
    #[arg(long)]
    pub seconds: Option<f64>,
    /// link: wall seconds of real-time flight whose CPU and memory cost is measured
    /// (0 skips it).
    #[arg(long, default_value_t = 20.0)]
    pub flying_seconds: f64,
    /// Timed runs per figure (the median is reported).
    #[arg(long, default_value_t = 5)]
    pub runs: usize,
    /// Print one JSON object on stdout instead of the table.
    #[arg(long)]
    pub json: bool,
}

#[derive(Debug, Clone, Copy, ValueEnum)]
pub enum BenchTarget {
    /// The simulated vehicle: physics + motors + aerodynamics + controllers, one core.
    Sim,
    /// The link: decode throughput, telemetry-to-setpoint latency, cost of flying.
    Link,
}

/// A failed command, with the exit code the command line contract gives it.
#[derive(Debug)]
pub struct Failure {
    exit_code: u8,
    error: anyhow::Error,
}

impl Failure {
    /// Bad usage or bad input: exit code 2.
    fn usage(error: anyhow::Error) -> Self {
        Self {
            exit_code: 2,
            error,
        }
    }

    /// The work itself failed: exit code 1.
    fn runtime(error: anyhow::Error) -> Self {
        Self {
            exit_code: 1,
            error,
        }
    }

    pub fn exit_code(&self) -> u8 {
        self.exit_code
    }
}

impl fmt::Display for Failure {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{:#}", self.error)
    }
}

/// Runs the command.
///
/// # Errors
/// A [`Failure`] carrying exit code 2 for bad usage and 1 for a run that failed.
pub fn run(cli: Cli) -> Result<(), Failure> {
    let address: Address = match cli.connect.as_deref() {
        None => Address::Sim,
        Some(text) => text
            .parse()
            .map_err(|e: crate::link::AddressError| Failure::usage(e.into()))?,
    };
    match cli.command.unwrap_or(Command::Run(RunArgs::default())) {
        Command::Run(args) => {
            if address != Address::Sim {
                return Err(Failure::usage(anyhow::anyhow!(
                    "--connect {address}: flying a real vehicle (excite, record, learn) is not built yet; \
                     `falcon-companion --connect {address} check` checks it is set up, and no --connect flies the built-in SITL"
                )));
            }
            run_demo(&args)
        }
        Command::Check(args) => run_check(address, cli.data_dir, &args),
        Command::Sim(args) => run_sim(&args),
        Command::Bench(args) => run_bench(&args),
    }
}

fn run_demo(args: &RunArgs) -> Result<(), Failure> {
    let notice = format!(
        "falcon-companion: no vehicle given, flying the built-in SITL (quad-X, PX4-like controllers, seed {})",
        args.seed
    );
    if args.json {
        tracing::info!("{notice}");
    } else {
        println!("{notice}");
    }
    let mut sim = Sim::new(SimConfig {
        seed: args.seed,
        ..Default::default()
    })
    .map_err(|e| Failure::usage(e.into()))?;
    let wall = Instant::now();
    let report = fly_demo(&mut sim, &DemoPlan::default())
        .context("the demo flight failed")
        .map_err(Failure::runtime)?;
    let wall_s = wall.elapsed().as_secs_f64();
    if args.json {
        let json = serde_json::json!({ "flight": report, "wall_s": wall_s });
        println!("{json}");
    } else {
        print_flight(&report, wall_s);
    }
    if report.landed {
        Ok(())
    } else {
        Err(Failure::runtime(anyhow::anyhow!(
            "the vehicle did not end the flight on the ground"
        )))
    }
}

fn print_flight(report: &FlightReport, wall_s: f64) {
    println!(
        "{:<8} {:>9} {:>9} {:>11} {:>12} {:>11}",
        "phase", "time [s]", "pos RMS", "vel RMS", "max pos err", "peak speed"
    );
    for p in &report.phases {
        println!(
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
    println!(
        "landed: {} at N {n:.2} E {e:.2} D {d:.2} m after {:.1} s of flight (simulated in {wall_s:.2} s, {:.0}x real time)",
        if report.landed { "yes" } else { "NO" },
        report.flight_time_s,
        report.flight_time_s / wall_s
    );
}

fn run_bench(args: &BenchArgs) -> Result<(), Failure> {
    let seconds_ok = args.seconds.is_none_or(|s| s.is_finite() && s > 0.0);
    if !seconds_ok
        || args.runs == 0
        || !(args.flying_seconds.is_finite() && args.flying_seconds >= 0.0)
    {
        return Err(Failure::usage(anyhow::anyhow!(
            "--seconds must be above zero, --runs at least 1 and --flying-seconds at or above zero"
        )));
    }

    match args.target {
        BenchTarget::Sim => {
            let result = bench::sim(args.seconds.unwrap_or(300.0), args.runs)
                .map_err(|e| Failure::runtime(e.into()))?;
            print_figures(&result, args.json);
        }
        BenchTarget::Link => {
            let seconds = args.seconds.unwrap_or(10.0);
            let result = runtime()?
                .block_on(bench::link::link(seconds, args.flying_seconds))
                .map_err(|e| Failure::runtime(e.into()))?;
            print_figures(&result, args.json);
        }
    }
    Ok(())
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

fn run_sim(args: &SimArgs) -> Result<(), Failure> {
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
    let mut sim = SimConfig {
        seed: args.seed,
        ..Default::default()
    };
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
        ..Default::default()
    };
    let sitl = Sitl::new(config).map_err(|e| Failure::usage(e.into()))?;
    let runtime = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .context("cannot start the async runtime")
        .map_err(Failure::runtime)?;
    runtime.block_on(async {
        let transport = Transport::open(&address).await.map_err(|e| Failure::runtime(e.into()))?;
        let shown = match (&address, transport.local_addr()) {
            (Address::UdpIn(_), Some(local)) => Address::UdpIn(local).to_string(),
            (Address::TcpIn(_), Some(local)) => Address::TcpIn(local).to_string(),
            _ => address.to_string(),
        };
        println!("falcon-companion sim: {} SITL listening on {shown} (system {}, speed {}x, seed {})", args.autopilot, config.system_id, args.speed, args.seed);
        std::io::stdout().flush().context("stdout").map_err(Failure::runtime)?;
        let options = ServeOptions { pacing: Pacing::RealTime { speed: args.speed }, record: args.record.clone(), duration_s: args.duration, seed: args.seed, truth: None };
        let summary = serve(sitl, transport, options, shutdown_signal()).await.map_err(|e| Failure::runtime(e.into()))?;
        if args.json {
            println!("{}", serde_json::to_string(&summary).expect("summary serialises"));
        } else {
            println!(
                "sim stopped at t = {:.1} s: {} frames in, {} out, {} dropped by fault injection, {} undecodable",
                summary.vehicle_time_s,
                summary.frames_in,
                summary.frames_out,
                summary.dropped_by_fault,
                summary.decode.bad_crc + summary.decode.unknown_message + summary.decode.malformed
            );
        }
        Ok(())
    })
}

/// Resolves on SIGINT or SIGTERM (systemd's stop).
async fn shutdown_signal() {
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

/// The model grid's rate [Hz] (the paper's 20 Hz).
const GRID_HZ: f64 = 20.0;

fn runtime() -> Result<tokio::runtime::Runtime, Failure> {
    tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .context("cannot start the async runtime")
        .map_err(Failure::runtime)
}

fn link_config(address: Address, data_dir: Option<PathBuf>) -> Result<LinkConfig, Failure> {
    let mut config = LinkConfig::new(address);
    if let Some(dir) = data_dir {
        std::fs::create_dir_all(&dir)
            .with_context(|| format!("cannot create the data directory {}", dir.display()))
            .map_err(Failure::usage)?;
        config.tlog = Some(dir.join("link.tlog"));
    }
    Ok(config)
}

fn run_check(address: Address, data_dir: Option<PathBuf>, args: &CheckArgs) -> Result<(), Failure> {
    if !(args.timeout.is_finite() && args.timeout > 0.0) {
        return Err(Failure::usage(anyhow::anyhow!(
            "--timeout must be above zero seconds"
        )));
    }
    let config = link_config(address, data_dir)?;
    let report = runtime()?.block_on(async {
        let link = Link::open(config)
            .await
            .map_err(|e| Failure::runtime(e.into()))?;
        let mut session = Session::new(link, GRID_HZ);
        check(
            &mut session,
            GRID_HZ,
            std::time::Duration::from_secs_f64(args.timeout),
        )
        .await
        .map_err(|e| Failure::runtime(e.into()))
    })?;
    if args.json {
        println!(
            "{}",
            serde_json::to_string(&report).expect("the report serialises")
        );
    } else {
        print_check(&report);
    }
    if report.ready {
        Ok(())
    } else {
        Err(Failure::runtime(anyhow::anyhow!(
            "the vehicle is not ready for falcon-companion (see the findings above)"
        )))
    }
}

fn print_check(report: &CheckReport) {
    println!(
        "autopilot: {} (system {}, component {}), mode {}, {}",
        report.autopilot,
        report.system_id,
        report.component_id,
        report.mode,
        if report.armed { "armed" } else { "disarmed" }
    );
    for (name, rate) in &report.message_rates_hz {
        println!("  {name:<16} {rate:>6.1} Hz");
    }
    for (name, value) in &report.params {
        println!("  {name:<16} {value}");
    }
    if report.findings.is_empty() {
        println!("ready: yes");
    } else {
        for finding in &report.findings {
            println!(
                "{}: {}",
                if finding.severity == crate::autopilot::check::Severity::Error {
                    "ERROR"
                } else {
                    "warning"
                },
                finding.text
            );
        }
        println!("ready: {}", if report.ready { "yes" } else { "NO" });
    }
}

fn print_figures<T: serde::Serialize + fmt::Display>(figures: &T, json: bool) {
    if json {
        println!(
            "{}",
            serde_json::to_string(figures).expect("bench figures serialise")
        );
    } else {
        println!("{figures}");
    }
}
