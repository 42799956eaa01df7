//! `falcon-companion collect`: the paper's data collection, made safe to run on a vehicle.
//! Chirps over randomised trims in offboard; between them the autopilot's position
//! controller brings the vehicle home; the supervisor hands the vehicle back the moment
//! anything leaves the envelope, and collection resumes once it has settled. Every grid
//! sample becomes a transition in the replay.

use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::mpsc::Sender;
use std::time::Duration;

use mavlink::dialects::common::MavSeverity;
use nalgebra::{UnitQuaternion, Vector3};

use super::gcs::{OwnParams, named_value};
use crate::autopilot::session::{Session, SessionError};
use crate::controller::schedule::{Phase, Schedule, Scheduler};
use crate::controller::trim::{TrimGains, excite, hold_velocity};
use crate::replay::store::{Interrupt, ReplayWriter, StoreError};
use crate::replay::{ReplayBuffer, Source, Transition};
use crate::safety::{Limits, Supervisor, Verdict};
use crate::telemetry::Sample;

/// What `collect` does.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CollectOptions {
    /// Vehicle seconds of collection after takeoff. Default 100 (the paper's).
    pub duration_s: f64,
    pub schedule: Schedule,
    pub limits: Limits,
    /// Takeoff height when starting on the ground [m]. Default 5.
    pub takeoff_m: f64,
    /// The model grid [Hz]. Default 20.
    pub grid_hz: f64,
    /// Seconds that fill the replay before training (`run`): announced to the ground
    /// station when reached.
    pub fill_s: Option<f64>,
    /// With a lockstep SITL: fly at real time once filled (training shares the CPU).
    pub realtime_after_fill: bool,
}

impl Default for CollectOptions {
    fn default() -> Self {
        Self {
            duration_s: 100.0,
            schedule: Schedule::default(),
            limits: Limits::default(),
            takeoff_m: 5.0,
            grid_hz: 20.0,
            fill_s: None,
            realtime_after_fill: false,
        }
    }
}

#[derive(Debug, thiserror::Error)]
pub enum CollectError {
    #[error(transparent)]
    Session(#[from] SessionError),
    #[error(transparent)]
    Store(#[from] StoreError),
    #[error(
        "no telemetry from the vehicle after it took off; check that it streams attitude and position"
    )]
    NoTelemetry,
}

/// What a collection did.
#[derive(Debug, Clone, Default, PartialEq, serde::Serialize)]
pub struct CollectSummary {
    pub transitions: u64,
    pub chirp_transitions: u64,
    pub segments: u32,
    pub chirps: u32,
    pub interrupts: Vec<crate::safety::supervisor::Interrupt>,
    pub vehicle_time_s: f64,
    pub replay: PathBuf,
}

/// What the flight loop shares with the rest of the daemon.
#[derive(Debug, Default)]
pub struct Shared {
    /// Where else each stored transition goes (the trainers of `run`).
    pub taps: Vec<Sender<Transition>>,
    /// Figures to show in the ground station's graphs once a second, as NAMED_VALUE_FLOAT
    /// (name at most 10 characters, value as `f64::to_bits`; NaN is not sent).
    pub gauges: Vec<(&'static str, Arc<AtomicU64>)>,
    /// The systems whose PARAM_SET is honoured; `None` honours anyone's.
    pub ground_systems: Option<Vec<u8>>,
}

/// Turns grid samples into transitions (each written once the next sample gives its dt).
struct Recorder {
    pending: Option<(Sample, Source)>,
    /// Where else each stored transition goes (the trainers of `run`).
    taps: Vec<Sender<Transition>>,
    segment: u32,
    period_s: f64,
    buffer: ReplayBuffer,
    summary: CollectSummary,
}

impl Recorder {
    fn new(grid_hz: f64, first_segment: u32, replay: &Path, taps: Vec<Sender<Transition>>) -> Self {
        Self {
            pending: None,
            taps,
            segment: first_segment,
            period_s: 1.0 / grid_hz,
            buffer: ReplayBuffer::new(1 << 20),
            summary: CollectSummary {
                replay: replay.to_owned(),
                ..Default::default()
            },
        }
    }

    /// Starts a new segment at the next sample (interrupt, re-engagement).
    fn cut(&mut self) {
        self.pending = None;
        self.segment += 1;
    }

    fn record(
        &mut self,
        writer: &mut ReplayWriter,
        sample: Sample,
        source: Source,
    ) -> Result<(), StoreError> {
        if let Some((previous, previous_source)) = self.pending.take() {
            let dt = sample.time_s - previous.time_s;
            // A change of who flies (chirp to return) does not cut the segment: the vehicle
            // flew on continuously and the action is what the autopilot applied either
            // way, so a model's rollout may run across it. Interrupts and gaps do cut.
            if dt > 0.0 && dt <= 1.5 * self.period_s {
                let transition =
                    Transition::from_sample(&previous, dt, previous_source, self.segment);
                if self.buffer.push(transition).is_ok() {
                    writer.append(&transition)?;
                    // A trainer that has finished has dropped its receiver; that is fine.
                    self.taps.retain(|tap| tap.send(transition).is_ok());
                    self.summary.transitions += 1;
                    self.summary.chirp_transitions += u64::from(source == Source::Chirp);
                }
            } else {
                self.segment += 1;
            }
        }
        self.pending = Some((sample, source));
        Ok(())
    }
}

fn speed_and_distance(sample: &Sample, origin: &Vector3<f64>) -> (f64, f64) {
    let e = sample.state.euler_rad;
    let velocity =
        UnitQuaternion::from_euler_angles(e.x, e.y, e.z) * sample.state.velocity_body_m_s;
    (
        velocity.norm(),
        (sample.state.position_ned_m - origin).xy().norm(),
    )
}

/// Collects for `options.duration_s` of vehicle time into `writer` (appending after what
/// it holds, in new segments).
///
/// # Errors
/// [`CollectError`] if the vehicle cannot be flown or the replay cannot be written. The
/// vehicle is handed back to the autopilot before any error is returned once flying.
#[tracing::instrument(name = "collect", skip_all, fields(duration_s = options.duration_s))]
pub async fn collect(
    session: &mut Session,
    writer: &mut ReplayWriter,
    first_segment: u32,
    replay: &Path,
    options: &CollectOptions,
    mut shared: Shared,
    stop: &tokio::sync::watch::Receiver<bool>,
) -> Result<CollectSummary, CollectError> {
    session.identify(Duration::from_secs(10)).await?;
    session.configure_streams().await?;
    session.run_for(0.5).await?;
    if session
        .latest()
        .is_none_or(|s| -s.state.position_ned_m.z < options.limits.min_height_m)
    {
        session.takeoff(options.takeoff_m).await?;
    }
    session.keep_samples(true);
    session.take_samples();
    let recorder = Recorder::new(
        options.grid_hz,
        first_segment,
        replay,
        std::mem::take(&mut shared.taps),
    );
    let result = fly(session, writer, recorder, options, &shared, stop).await;
    if session.streaming() {
        // Whatever happened, the autopilot gets the vehicle back before we return.
        if let Err(error) = session.hand_back().await {
            tracing::error!(%error, "could not hand the vehicle back at the end of collection");
        }
    }
    writer.flush()?;
    result
}

async fn fly(
    session: &mut Session,
    writer: &mut ReplayWriter,
    mut recorder: Recorder,
    options: &CollectOptions,
    shared: &Shared,
    stop: &tokio::sync::watch::Receiver<bool>,
) -> Result<CollectSummary, CollectError> {
    let first = *session.latest().ok_or(CollectError::NoTelemetry)?;
    let origin = first.state.position_ned_m;
    let yaw = first.state.euler_rad.z;
    let gains = TrimGains::default();
    let mut supervisor = Supervisor::new(options.limits, origin);
    let mut schedule = options.schedule;
    let mut params = OwnParams::new(&schedule, &options.limits);
    let mut next_report_s = session.vehicle_time_s();
    let mut filled = false;
    session.stream(supervisor.hold_origin(yaw));
    session.enter_offboard().await?;
    let start = session.vehicle_time_s();
    let mut scheduler = Scheduler::new(options.schedule, start);
    let hover = |s: &Sample| hold_velocity(&gains, &s.state, &Vector3::zeros(), yaw);
    tracing::info!(duration_s = options.duration_s, "collection started");
    session.announce(MavSeverity::MAV_SEVERITY_INFO, "collection started")?;
    let mut pace: Option<(f64, std::time::Instant)> = None;
    while session.vehicle_time_s() - start < options.duration_s {
        if *stop.borrow() {
            tracing::info!("stop requested: handing the vehicle back");
            break;
        }
        let elapsed = session.vehicle_time_s() - start;
        if options.realtime_after_fill && options.fill_s.is_some_and(|fill| elapsed >= fill) {
            // Lockstep SITL only (never a real vehicle): hold vehicle time to wall time.
            let (vehicle0, wall0) = *pace.get_or_insert((elapsed, std::time::Instant::now()));
            let due = wall0 + Duration::from_secs_f64(elapsed - vehicle0);
            tokio::time::sleep_until(due.into()).await;
        }
        session.pump().await?;
        for (system, _, request) in session.take_ground_requests() {
            let allowed = shared
                .ground_systems
                .as_ref()
                .is_none_or(|ids| ids.contains(&system));
            let answer = params.answer(&request, allowed.then_some(()).ok_or(system));
            for reply in &answer.replies {
                session.send_own(reply)?;
            }
            if let Some(why) = &answer.refused {
                tracing::warn!("ground station: {why}");
                session.announce(MavSeverity::MAV_SEVERITY_WARNING, why)?;
            }
            if answer.changed {
                schedule = params.schedule(&options.schedule);
                supervisor.set_limits(params.limits(&options.limits));
                tracing::info!("ground station changed a parameter; the chirp and envelope follow");
            }
        }
        if options.fill_s.is_some_and(|fill| elapsed >= fill) && !filled {
            filled = true;
            tracing::info!("replay filled; training while flying on");
            session.announce(MavSeverity::MAV_SEVERITY_INFO, "replay filled, training")?;
        }
        let now = session.vehicle_time_s();
        if now >= next_report_s {
            next_report_s = now + 1.0;
            let time_boot_ms = (now * 1e3) as u32;
            let interrupts = supervisor.interrupts().len() as f64;
            session.send_own(&named_value(time_boot_ms, "interrupts", interrupts))?;
            for (name, bits) in &shared.gauges {
                let value = f64::from_bits(bits.load(Ordering::Relaxed));
                if value.is_finite() {
                    session.send_own(&named_value(time_boot_ms, name, value))?;
                }
            }
        }
        params.set_engaged(supervisor.engaged());
        let source = match (supervisor.engaged(), scheduler.phase()) {
            (true, Phase::Chirp { .. }) => Source::Chirp,
            _ => Source::Autopilot,
        };
        for sample in session.take_samples() {
            recorder.record(writer, sample, source)?;
        }
        let Some(latest) = session.latest().copied() else {
            continue;
        };
        let now = session.vehicle_time_s();
        let alive = session.link_alive();
        if !supervisor.engaged() {
            if let Verdict::Fly(_) = supervisor.check(now, Some(&latest), alive, hover(&latest)) {
                tracing::info!("vehicle settled; re-engaging");
                session.announce(
                    MavSeverity::MAV_SEVERITY_NOTICE,
                    "settled, resuming excitation",
                )?;
                session.stream(supervisor.hold_origin(yaw));
                session.enter_offboard().await?;
                scheduler.restart(session.vehicle_time_s());
                recorder.cut();
            }
            continue;
        }
        let (speed, distance) = speed_and_distance(&latest, &origin);
        let before = scheduler.phase();
        let phase = scheduler.update(now, distance, speed);
        if std::mem::discriminant(&before) != std::mem::discriminant(&phase) {
            match phase {
                Phase::Chirp {
                    index,
                    trim_ned_m_s,
                    ..
                } => {
                    tracing::info!(
                        index,
                        trim_n = trim_ned_m_s.x,
                        trim_e = trim_ned_m_s.y,
                        trim_d = trim_ned_m_s.z,
                        "chirp"
                    );
                }
                Phase::Return { .. } => tracing::debug!("returning to the origin"),
            }
        }
        let command = match phase {
            Phase::Chirp {
                trim_ned_m_s,
                start_s,
                ..
            } => excite(
                &gains,
                &schedule.chirp,
                &latest.state,
                &trim_ned_m_s,
                yaw,
                now - start_s,
            ),
            Phase::Return { .. } => hover(&latest),
        };
        match supervisor.check(now, Some(&latest), alive, command) {
            Verdict::Fly(approved) => match phase {
                Phase::Chirp { .. } => session.stream(approved),
                Phase::Return { .. } => session.stream(supervisor.hold_origin(yaw)),
            },
            Verdict::HandBack(cause) => {
                tracing::warn!(%cause, "envelope left: handing the vehicle back to the autopilot");
                writer.append_interrupt(&Interrupt {
                    time_s: now,
                    cause: cause.to_string(),
                })?;
                session.announce(
                    MavSeverity::MAV_SEVERITY_WARNING,
                    &format!("fallback: {cause}"),
                )?;
                recorder.cut();
                session.hand_back().await?;
            }
            Verdict::Wait => {}
        }
    }
    session.hand_back().await?;
    for sample in session.take_samples() {
        recorder.record(writer, sample, Source::Autopilot)?;
    }
    let mut summary = recorder.summary;
    summary.segments = recorder.buffer.segments() as u32;
    summary.chirps = scheduler.chirps_started();
    summary.interrupts = supervisor.interrupts().to_vec();
    summary.vehicle_time_s = session.vehicle_time_s() - start;
    Ok(summary)
}

#[derive(Debug, clap::Args)]
pub struct CollectArgs {
    /// Seconds of vehicle time to collect for.
    #[arg(long, default_value_t = 100.0)]
    pub duration: f64,
    /// Seed for the trims (and, with the built-in SITL, its wind and sensors).
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// With the built-in SITL (no --connect): vehicle seconds per wall second, 1 = real
    /// time. Default: lockstep, as fast as the CPU allows.
    #[arg(long)]
    pub speed: Option<f64>,
    /// Print the summary as one JSON object on stdout.
    #[arg(long)]
    pub json: bool,
}

pub(super) fn run_collect(
    address: crate::link::Address,
    settings: &crate::config::Config,
    args: &CollectArgs,
) -> Result<(), super::Failure> {
    let data_dir = settings.data_dir.clone();
    use super::Failure;
    if !(args.duration.is_finite() && args.duration > 0.0) {
        return Err(Failure::usage(anyhow::anyhow!(
            "--duration must be above zero seconds"
        )));
    }
    if args.speed.is_some_and(|s| !(s.is_finite() && s > 0.0)) {
        return Err(Failure::usage(anyhow::anyhow!(
            "--speed must be above zero (1 = real time)"
        )));
    }
    if args.speed.is_some() && address != crate::link::Address::Sim {
        return Err(Failure::usage(anyhow::anyhow!(
            "--speed paces the built-in SITL; a real vehicle ({address}) flies in real time"
        )));
    }
    let mut config = super::link_config(address, Some(data_dir.clone()), settings)?;
    config.sim_speed = args.speed;
    config.sim.sim.seed = args.seed;
    let replay = data_dir.join(super::replay::REPLAY_FILE);
    let (mut writer, loaded) = ReplayWriter::open(&replay).map_err(|e| Failure::usage(e.into()))?;
    if loaded.corrupt_tail_bytes > 0 {
        eprintln!(
            "warning: {} ended in a torn record ({} bytes, a write cut short); it was cut off",
            replay.display(),
            loaded.corrupt_tail_bytes
        );
    }
    let first_segment = loaded.next_segment();
    let options = CollectOptions {
        duration_s: args.duration,
        schedule: settings.schedule(args.seed),
        limits: settings.limits(),
        ..CollectOptions::default()
    };
    let summary = super::runtime()?.block_on(async {
        let (stop_tx, stop) = tokio::sync::watch::channel(false);
        tokio::spawn(async move {
            super::sim::shutdown_signal().await;
            stop_tx.send_replace(true);
        });
        let link = crate::link::Link::open(config)
            .await
            .map_err(|e| Failure::runtime(e.into()))?;
        let mut session = Session::new(link, options.grid_hz);
        collect(
            &mut session,
            &mut writer,
            first_segment,
            &replay,
            &options,
            Shared::default(),
            &stop,
        )
        .await
        .map_err(|e| Failure::runtime(e.into()))
    })?;
    super::report(&summary, args.json, |summary| {
        print_summary("collected", summary)
    });
    Ok(())
}

/// The collection's line (and its interrupts) for people.
pub(super) fn print_summary(verb: &str, summary: &CollectSummary) {
    println!(
        "{verb} {:.1} s: {} transitions ({} during chirps) in {} segments, {} chirps, {} interrupts -> {}",
        summary.vehicle_time_s,
        summary.transitions,
        summary.chirp_transitions,
        summary.segments,
        summary.chirps,
        summary.interrupts.len(),
        summary.replay.display()
    );
    for interrupt in &summary.interrupts {
        println!(
            "  interrupt at t = {:.1} s: {}",
            interrupt.time_s, interrupt.cause
        );
    }
}
