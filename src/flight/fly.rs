//! The flight loop around [`Flight`]: the session's pump, the recorder, the ground
//! station, and the mode changes each decision needs.

use std::time::Duration;

use mavlink::dialects::common::MavSeverity;
use tokio_util::sync::CancellationToken;

use super::ground::named_value;
use super::machine::{Decision, Flight};
use crate::autopilot::session::{Report, Session, SessionError};
use crate::config::Config;
use crate::controller::schedule::Phase;
use crate::replay::Source;
use crate::replay::recorder::{Recorded, Recorder};
use crate::replay::store::StoreError;
use crate::safety::supervisor::Interrupt;

/// What a flight does.
#[derive(Debug, Clone, PartialEq)]
pub struct FlightOptions {
    /// Vehicle seconds of flight after takeoff. Default 100 (the paper's collection).
    pub duration_s: f64,
    /// The chirp, the schedule and the envelope (which a ground station may retune), and
    /// the ground stations allowed to (`link.ground_system_ids`).
    pub settings: Config,
    /// Seeds the trims.
    pub seed: u64,
    /// Takeoff height when starting on the ground [m]. Default 5.
    pub takeoff_m: f64,
    /// Seconds that fill the replay before training (`run`): announced to the ground
    /// station when reached.
    pub fill_s: Option<f64>,
    /// With a lockstep SITL: fly at real time once filled (training shares the CPU).
    pub realtime_after_fill: bool,
}

impl Default for FlightOptions {
    fn default() -> Self {
        Self {
            duration_s: 100.0,
            settings: Config::default(),
            seed: 0,
            takeoff_m: 5.0,
            fill_s: None,
            realtime_after_fill: false,
        }
    }
}

/// A figure shown in the ground station's graphs once a second as NAMED_VALUE_FLOAT
/// (name at most 10 characters; NaN is not sent).
#[derive(Debug, Clone)]
pub struct Gauge {
    pub name: &'static str,
    pub value: tokio::sync::watch::Receiver<f64>,
}

#[derive(Debug, thiserror::Error)]
pub enum FlightError {
    #[error(transparent)]
    Session(#[from] SessionError),
    #[error(transparent)]
    Store(#[from] StoreError),
    #[error(
        "no telemetry from the vehicle after it took off; check that it streams attitude and position"
    )]
    NoTelemetry,
}

/// What a flight did.
#[derive(Debug, Clone, Default, PartialEq, serde::Serialize)]
pub struct FlightSummary {
    #[serde(flatten)]
    pub recorded: Recorded,
    pub chirps: u32,
    pub interrupts: Vec<Interrupt>,
    pub vehicle_time_s: f64,
    pub replay: std::path::PathBuf,
}

/// Flies for `options.duration_s` of vehicle time (or until `stop` is cancelled), recording every grid
/// sample with `recorder`: takes off if the vehicle is on the ground, takes it into
/// offboard, and hands it back at the end.
///
/// # Errors
/// [`FlightError`] if the vehicle cannot be flown or the replay cannot be written. Once
/// flying, the vehicle is handed back to the autopilot before any error is returned.
#[tracing::instrument(name = "flight", skip_all, fields(duration_s = options.duration_s))]
pub async fn fly(
    session: &mut Session,
    recorder: &mut Recorder,
    options: &FlightOptions,
    gauges: &[Gauge],
    stop: &CancellationToken,
) -> Result<FlightSummary, FlightError> {
    session.identify(Duration::from_secs(10)).await?;
    session.configure_streams().await?;
    session.run_for(0.5).await?;
    if session
        .latest()
        .is_none_or(|s| -s.state.position_ned_m.z < options.settings.envelope.min_height_m)
    {
        session.takeoff(options.takeoff_m).await?;
    }
    session.keep_samples(true);
    session.take_samples();
    let result = fly_engaged(session, recorder, options, gauges, stop).await;
    if session.streaming() {
        // Whatever happened, the autopilot gets the vehicle back before we return.
        if let Err(error) = session.hand_back().await {
            tracing::error!(%error, "could not hand the vehicle back at the end of the flight");
        }
    }
    recorder.flush()?;
    result
}

async fn fly_engaged(
    session: &mut Session,
    recorder: &mut Recorder,
    options: &FlightOptions,
    gauges: &[Gauge],
    stop: &CancellationToken,
) -> Result<FlightSummary, FlightError> {
    let first = *session.latest().ok_or(FlightError::NoTelemetry)?;
    let mut flight = Flight::new(
        &options.settings,
        options.seed,
        &first,
        session.vehicle_time_s(),
    );
    session.stream(flight.hold_origin());
    session.enter_offboard().await?;
    let start = session.vehicle_time_s();
    flight.resume(start);
    let mut next_report_s = start;
    let mut filled = false;
    tracing::info!(duration_s = options.duration_s, "flight started");
    session.announce(MavSeverity::MAV_SEVERITY_INFO, "collection started")?;
    let mut pace: Option<(f64, std::time::Instant)> = None;
    while session.vehicle_time_s() - start < options.duration_s {
        if stop.is_cancelled() {
            tracing::info!("stop requested: handing the vehicle back");
            break;
        }
        let elapsed = session.vehicle_time_s() - start;
        let past_fill = options.fill_s.is_some_and(|fill| elapsed >= fill);
        if options.realtime_after_fill && past_fill {
            // Lockstep SITL only (never a real vehicle): hold vehicle time to wall time.
            let (vehicle0, wall0) = *pace.get_or_insert((elapsed, std::time::Instant::now()));
            let due = wall0 + Duration::from_secs_f64(elapsed - vehicle0);
            tokio::time::sleep_until(due.into()).await;
        }
        session.pump().await?;
        answer_ground(session, &mut flight)?;
        if past_fill && !filled {
            filled = true;
            tracing::info!("replay filled; training while flying on");
            session.announce(MavSeverity::MAV_SEVERITY_INFO, "replay filled, training")?;
        }
        let now = session.vehicle_time_s();
        if now >= next_report_s {
            next_report_s = now + 1.0;
            report_gauges(session, &flight, gauges, now)?;
        }
        let source = flight.source();
        for sample in session.take_samples() {
            recorder.record(sample, source)?;
        }
        let Some(latest) = session.latest().copied() else {
            continue;
        };
        let before = flight.phase();
        let decision = flight.step(now, &latest, session.link_alive());
        log_phase_change(before, flight.phase());
        carry_out(session, recorder, &mut flight, decision).await?;
    }
    session.hand_back().await?;
    for sample in session.take_samples() {
        recorder.record(sample, Source::Autopilot)?;
    }
    Ok(FlightSummary {
        recorded: recorder.recorded(),
        chirps: flight.chirps_started(),
        interrupts: flight.interrupts().to_vec(),
        vehicle_time_s: session.vehicle_time_s() - start,
        replay: recorder.writer().path().to_owned(),
    })
}

/// Does what the state machine decided.
async fn carry_out(
    session: &mut Session,
    recorder: &mut Recorder,
    flight: &mut Flight,
    decision: Decision,
) -> Result<(), FlightError> {
    match decision {
        Decision::Stream(setpoint) => session.stream(setpoint),
        Decision::HandBack(interrupt) => {
            let cause = &interrupt.cause;
            tracing::warn!(%cause, "envelope left: handing the vehicle back to the autopilot");
            recorder.interrupt(&interrupt)?;
            session.announce(
                MavSeverity::MAV_SEVERITY_WARNING,
                &format!("fallback: {cause}"),
            )?;
            session.hand_back().await?;
        }
        Decision::Engage(setpoint) => {
            tracing::info!("vehicle settled; re-engaging");
            session.announce(
                MavSeverity::MAV_SEVERITY_NOTICE,
                "settled, resuming excitation",
            )?;
            session.stream(setpoint);
            session.enter_offboard().await?;
            flight.resume(session.vehicle_time_s());
            recorder.cut();
        }
        Decision::Idle => {}
    }
    Ok(())
}

/// Answers the ground station's parameter requests that arrived with the last pump.
fn answer_ground(session: &mut Session, flight: &mut Flight) -> Result<(), FlightError> {
    for (system, _, request) in session.take_ground_requests() {
        let answer = flight.answer(system, &request);
        for reply in answer.replies {
            session.report(Report::ParamValue(reply))?;
        }
        if let Some(why) = &answer.refused {
            tracing::warn!("ground station: {why}");
            session.announce(MavSeverity::MAV_SEVERITY_WARNING, why)?;
        }
        if answer.changed {
            tracing::info!("ground station changed a parameter; the chirp and envelope follow");
        }
    }
    Ok(())
}

/// The interrupt count and every gauge, as NAMED_VALUE_FLOAT.
fn report_gauges(
    session: &mut Session,
    flight: &Flight,
    gauges: &[Gauge],
    now_s: f64,
) -> Result<(), FlightError> {
    let time_boot_ms = (now_s * 1e3) as u32;
    let interrupts = flight.interrupts().len() as f64;
    session.report(Report::NamedValue(named_value(
        time_boot_ms,
        "interrupts",
        interrupts,
    )))?;
    for gauge in gauges {
        let value = *gauge.value.borrow();
        if value.is_finite() {
            session.report(Report::NamedValue(named_value(
                time_boot_ms,
                gauge.name,
                value,
            )))?;
        }
    }
    Ok(())
}

fn log_phase_change(before: Option<Phase>, after: Option<Phase>) {
    let (Some(before), Some(after)) = (before, after) else {
        return;
    };
    if std::mem::discriminant(&before) == std::mem::discriminant(&after) {
        return;
    }
    match after {
        Phase::Chirp {
            index,
            trim_ned_m_s,
            ..
        } => tracing::info!(
            index,
            trim_n = trim_ned_m_s.x,
            trim_e = trim_ned_m_s.y,
            trim_d = trim_ned_m_s.z,
            "chirp"
        ),
        Phase::Return { .. } => tracing::debug!("returning to the origin"),
    }
}
