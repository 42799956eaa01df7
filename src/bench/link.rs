//! `bench link`: the daemon's link layer. Decode throughput beside the mavlink crate's own
//! reader on the same bytes; telemetry-to-setpoint turnaround in process and over UDP
//! loopback beside the 200 us target; and the cost of flying at 50 Hz telemetry without
//! training (CPU share of one core, resident memory) against a `falcon-companion sim` in
//! another process.

use std::fmt;
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use crate::protocol::dialect::*;
use mavlink::{MavHeader, MavlinkReader, MavlinkVersion};
use serde::Serialize;

use super::quantile;
use crate::autopilot::session::{Session, SessionError};
use crate::link::{Address, Decoder, Link, LinkConfig, encode};
use crate::safety::{Limits, RateCommand, Supervisor, Verdict};

pub const TARGET_P99_US: f64 = 200.0;
pub const TARGET_CPU_PERCENT: f64 = 5.0;
pub const TARGET_RSS_MB: f64 = 50.0;

#[derive(Debug, Clone, Serialize)]
pub struct Decode {
    pub messages: usize,
    pub messages_per_s: f64,
    pub baseline_name: &'static str,
    pub baseline_messages_per_s: f64,
}

#[derive(Debug, Clone, Serialize)]
pub struct Turnaround {
    pub name: &'static str,
    pub samples: usize,
    pub p50_us: f64,
    pub p99_us: f64,
}

#[derive(Debug, Clone, Serialize)]
pub struct Flying {
    pub seconds: f64,
    pub telemetry_hz: f64,
    pub cpu_percent_of_one_core: f64,
    pub rss_mb: f64,
    pub target_cpu_percent: f64,
    pub target_rss_mb: f64,
}

#[derive(Debug, Clone, Serialize)]
pub struct LinkBench {
    pub bench: &'static str,
    pub optimized_build: bool,
    pub decode: Decode,
    /// In process (the target's figure) and over UDP loopback (the baseline).
    pub telemetry_to_setpoint: Vec<Turnaround>,
    pub target_p99_us: f64,
    pub meets_latency_target: bool,
    pub flying: Option<Flying>,
}

#[derive(Debug, thiserror::Error)]
pub enum BenchError {
    #[error(transparent)]
    Session(#[from] SessionError),
    #[error("cannot start `falcon-companion sim` for the flying measurement: {0}")]
    Spawn(std::io::Error),
    #[error("`falcon-companion sim` did not say where it listens")]
    NoAddress,
    #[error("cannot start the built-in SITL: {0}")]
    Sim(#[from] crate::sim::SimError),
    #[error("no telemetry after takeoff")]
    NoTelemetry,
    #[error("the supervisor refused a level hover after takeoff")]
    NotApproved,
}

/// A telemetry mix as PX4 streams it to an onboard link.
fn telemetry_bytes(messages: usize) -> Vec<u8> {
    let mut bytes = Vec::new();
    for i in 0..messages {
        let t = i as u32;
        let message = match i % 4 {
            0 => MavMessage::ATTITUDE_QUATERNION(ATTITUDE_QUATERNION_DATA {
                time_boot_ms: t,
                q1: 1.0,
                rollspeed: 0.01,
                ..Default::default()
            }),
            1 => MavMessage::LOCAL_POSITION_NED(LOCAL_POSITION_NED_DATA {
                time_boot_ms: t,
                z: -5.0,
                vx: 1.0,
                ..Default::default()
            }),
            2 => MavMessage::ATTITUDE_TARGET(ATTITUDE_TARGET_DATA {
                time_boot_ms: t,
                thrust: 0.5,
                q: [1.0, 0.0, 0.0, 0.0],
                ..Default::default()
            }),
            _ => MavMessage::HIGHRES_IMU(HIGHRES_IMU_DATA {
                time_usec: u64::from(t),
                zacc: -9.8,
                ..Default::default()
            }),
        };
        bytes.extend(encode(
            MavlinkVersion::V2,
            MavHeader {
                system_id: 1,
                component_id: 1,
                sequence: i as u8,
            },
            &message,
        ));
    }
    bytes
}

fn decode_throughput(messages: usize) -> Decode {
    let bytes = telemetry_bytes(messages);
    let ours = {
        let start = Instant::now();
        // As the daemon decodes without a tlog: the frames' bytes are not kept.
        let mut decoder = Decoder::new(false);

        let mut n = 0;
        for chunk in bytes.chunks(1472) {
            decoder.push(chunk);
            while decoder.next_frame().is_some() {
                n += 1;
            }
        }
        assert_eq!(n, messages, "the decoder lost frames");
        messages as f64 / start.elapsed().as_secs_f64()
    };
    let baseline = {
        let start = Instant::now();
        let mut reader = MavlinkReader::new(&bytes[..]);
        let mut n = 0;
        while reader
            .read_message::<MavMessage>(MavlinkVersion::V2)
            .is_ok()
        {
            n += 1;
        }
        assert_eq!(n, messages, "the baseline reader lost frames");
        messages as f64 / start.elapsed().as_secs_f64()
    };
    Decode {
        messages,
        messages_per_s: ours,
        baseline_name: "mavlink crate MavlinkReader",
        baseline_messages_per_s: baseline,
    }
}

/// Identify, take off to 3 m, and hover in offboard on a zero-rate stream.
async fn hover_in_offboard(session: &mut Session) -> Result<(), BenchError> {
    session.identify(Duration::from_secs(10)).await?;
    session.configure_streams().await?;
    session.takeoff(3.0).await?;
    let hovering = *session.latest().ok_or(BenchError::NoTelemetry)?;
    let hover = RateCommand {
        rates_rad_s: nalgebra::Vector3::zeros(),
        thrust: 0.5,
    };
    let mut supervisor = Supervisor::new(Limits::default(), hovering.state.position_ned_m);
    let now = session.vehicle_time_s();
    let Verdict::Fly(hover) = supervisor.check(now, Some(&hovering), session.link_alive(), hover)
    else {
        return Err(BenchError::NotApproved);
    };
    session.stream(hover);
    session.enter_offboard().await?;
    Ok(())
}

/// Hovers in offboard for `seconds` of vehicle time, measuring every turnaround.
async fn turnaround(
    name: &'static str,
    mut session: Session,
    seconds: f64,
) -> Result<Turnaround, BenchError> {
    hover_in_offboard(&mut session).await?;
    session.measure_turnaround(true);
    session.run_for(seconds).await?;
    let mut us: Vec<f64> = session
        .take_turnarounds()
        .iter()
        .map(|d| d.as_secs_f64() * 1e6)
        .collect();
    session.hand_back().await?;
    Ok(Turnaround {
        name,
        samples: us.len(),
        p50_us: quantile(&mut us, 0.5),
        p99_us: quantile(&mut us, 0.99),
    })
}

fn spawn_sim(speed: f64) -> Result<(Child, String), BenchError> {
    use std::io::BufRead;
    let exe = std::env::current_exe().map_err(BenchError::Spawn)?;
    let mut child = Command::new(exe)
        .args([
            "sim",
            "--listen",
            "udpin:127.0.0.1:0",
            "--speed",
            &speed.to_string(),
        ])
        .env("FALCON_LOG", "warn")
        .stdout(Stdio::piped())
        .stderr(Stdio::null())
        .spawn()
        .map_err(BenchError::Spawn)?;
    let mut line = String::new();
    let stdout = child.stdout.take().ok_or(BenchError::NoAddress)?;
    std::io::BufReader::new(stdout)
        .read_line(&mut line)
        .map_err(BenchError::Spawn)?;
    let address = line
        .split("listening on ")
        .nth(1)
        .and_then(|rest| rest.split_whitespace().next())
        .ok_or(BenchError::NoAddress)?;
    let port = address.rsplit(':').next().ok_or(BenchError::NoAddress)?;
    Ok((child, format!("udpout:127.0.0.1:{port}")))
}

async fn udp_session(address: &str) -> Result<Session, BenchError> {
    let address: Address = address.parse().map_err(|_| BenchError::NoAddress)?;
    let link = Link::open(LinkConfig::new(address))
        .await
        .map_err(SessionError::from)?;
    Ok(Session::new(link))
}

/// CPU time of this process \[s] and its resident set [MB], from /proc (Linux).
fn usage() -> Option<(f64, f64)> {
    let stat = std::fs::read_to_string("/proc/self/stat").ok()?;
    let fields: Vec<&str> = stat.rsplit_once(')')?.1.split_whitespace().collect();
    let ticks = fields.get(11)?.parse::<f64>().ok()? + fields.get(12)?.parse::<f64>().ok()?;
    let status = std::fs::read_to_string("/proc/self/status").ok()?;
    let rss_kb = status
        .lines()
        .find(|l| l.starts_with("VmRSS:"))?
        .split_whitespace()
        .nth(1)?
        .parse::<f64>()
        .ok()?;
    // USER_HZ is 100 on every Linux the project targets.
    Some((ticks / 100.0, rss_kb / 1024.0))
}

/// Flies the real-time SITL in another process for `seconds`, measuring this process.
async fn flying(seconds: f64) -> Result<Option<Flying>, BenchError> {
    let (mut child, address) = spawn_sim(1.0)?;
    let result = async {
        let mut session = udp_session(&address).await?;
        hover_in_offboard(&mut session).await?;
        let Some((cpu_start, _)) = usage() else {
            return Ok(None);
        };
        let wall = Instant::now();
        session.run_for(seconds).await?;
        let Some((cpu_end, rss_mb)) = usage() else {
            return Ok(None);
        };
        session.hand_back().await?;
        let telemetry_hz = session
            .resampler()
            .stats(crate::telemetry::Stream::Attitude)
            .rate_hz;
        Ok(Some(Flying {
            seconds,
            telemetry_hz,
            cpu_percent_of_one_core: 100.0 * (cpu_end - cpu_start) / wall.elapsed().as_secs_f64(),
            rss_mb,
            target_cpu_percent: TARGET_CPU_PERCENT,
            target_rss_mb: TARGET_RSS_MB,
        }))
    }
    .await;
    if let Err(error) = child.kill() {
        tracing::warn!(%error, "could not stop the benchmark's sim");
    }
    if let Err(error) = child.wait() {
        tracing::warn!(%error, "could not reap the benchmark's sim");
    }
    result
}

/// Runs every link figure. `flying_s` of 0 skips the flying measurement.
///
/// # Errors
/// [`BenchError`] if a benchmark flight fails.
pub async fn link(seconds: f64, flying_s: f64) -> Result<LinkBench, BenchError> {
    let decode = decode_throughput(200_000);
    let sitl = crate::sim::endpoint::Sitl::new(Default::default())?;
    let (link, _sitl_task) = crate::sim::endpoint::server::in_process(sitl, None, 0)
        .link(LinkConfig::new(Address::Sim))
        .map_err(SessionError::from)?;
    let in_process = Session::new(link);
    let mut figures = vec![turnaround("in process (lockstep)", in_process, seconds).await?];
    let (mut child, address) = spawn_sim(5.0)?;
    let udp = async {
        turnaround(
            "UDP loopback (sim in another process)",
            udp_session(&address).await?,
            seconds,
        )
        .await
    }
    .await;
    if let Err(error) = child.kill().and_then(|()| child.wait().map(|_| ())) {
        tracing::warn!(%error, "could not stop the benchmark's sim");
    }
    figures.push(udp?);
    let flying = if flying_s > 0.0 {
        flying(flying_s).await?
    } else {
        None
    };
    Ok(LinkBench {
        bench: "link",
        optimized_build: !cfg!(debug_assertions),
        decode,
        meets_latency_target: figures[0].p99_us < TARGET_P99_US,
        telemetry_to_setpoint: figures,
        target_p99_us: TARGET_P99_US,
        flying,
    })
}

impl fmt::Display for LinkBench {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let d = &self.decode;
        writeln!(f, "bench link: decode {} telemetry frames", d.messages)?;
        writeln!(
            f,
            "  {:<40} {:>12.0} msg/s",
            "falcon-companion Decoder", d.messages_per_s
        )?;
        writeln!(
            f,
            "  {:<40} {:>12.0} msg/s  ({:.2}x)",
            d.baseline_name,
            d.baseline_messages_per_s,
            d.messages_per_s / d.baseline_messages_per_s
        )?;
        writeln!(
            f,
            "telemetry batch in -> setpoint out (target p99 < {:.0} us)",
            self.target_p99_us
        )?;
        for t in &self.telemetry_to_setpoint {
            writeln!(
                f,
                "  {:<40} p50 {:>7.1} us  p99 {:>7.1} us  ({} samples)",
                t.name, t.p50_us, t.p99_us, t.samples
            )?;
        }
        write!(
            f,
            "latency target: {}",
            if self.meets_latency_target {
                "met"
            } else {
                "NOT met"
            }
        )?;
        if let Some(fly) = &self.flying {
            write!(
                f,
                "\nflying {:.0} s at {:.0} Hz telemetry, no training: {:.2} % of one core (target < {:.0} %), {:.1} MB resident (target < {:.0} MB)",
                fly.seconds,
                fly.telemetry_hz,
                fly.cpu_percent_of_one_core,
                fly.target_cpu_percent,
                fly.rss_mb,
                fly.target_rss_mb
            )?;
        }
        if !self.optimized_build {
            write!(
                f,
                "\n(debug build: figures are meaningless; use `cargo run --release -- bench link`)"
            )?;
        }
        Ok(())
    }
}
