//! The flight loop: the session's pump, the recorder, the ground station, and the mode
//! changes each decision needs. It stands by until the vehicle is handed over (at once
//! with `engage = "auto"`), flies [`Flight`] while the daemon has the vehicle, and stands
//! by again when the pilot takes it back.

use std::sync::Arc;
use std::time::Duration;

use crate::protocol::dialect::MavSeverity;
use tokio_util::sync::CancellationToken;

use super::engagement::Engagement;
use super::ground::{OwnParams, named_value};
use super::machine::Flight;
use super::options::{FlightError, FlightOptions, FlightSummary, Gauge};
use crate::autopilot::Mode;
use crate::autopilot::session::{Report, Session};
use crate::config::Engage;
use crate::model::online::{Change, OnlineIdentifier};
use crate::model::query::Query;
use crate::policy::report::{Tick, Tracking};
use crate::replay::Source;
use crate::replay::pace::Admit;
use crate::replay::recorder::Recorder;
use crate::safety::supervisor::Interrupt;

mod act;
mod handover;
mod online;

use act::{carry_out, follow, log_phase_change};
use online::adapted;

/// Flies for `options.duration_s` of vehicle time from the first hand-over (or until
/// `stop` is cancelled), recording every grid sample with `recorder`. With
/// `engage = "auto"` it takes off if the vehicle is on the ground and takes the vehicle
/// itself; with `"pilot"` it never arms or takes off, streams a hold while the vehicle is
/// ready to be taken, and flies once the pilot switches to Offboard/GUIDED or the ground
/// station sets `FC_ENGAGE`. At the end the vehicle is handed back.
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
    let height = session.latest().map(|s| -s.state.position_ned_m.z);
    if options.engage == Engage::Auto {
        match height {
            None => session.takeoff(options.takeoff_m).await?,
            Some(h) if h < ON_GROUND_M => session.takeoff(options.takeoff_m).await?,
            Some(h) if h < options.settings.envelope.min_height_m => {
                climb_back(session, options).await?;
            }
            Some(_) => {}
        }
    }
    if options.engage == Engage::Pilot {
        // Before anything streams: the pilot may switch to GUIDED at any moment.
        session.check_rates_fly().await?;
    }
    session.keep_samples(true);
    session.take_samples();
    let mut flying = Flying {
        params: OwnParams::new(&options.settings),
        flight: None,
        started_s: None,
        tracking_since_s: None,
        interrupts: Vec::new(),
        chirps: 0,
        ticks: Vec::new(),
        worst_step_s: 0.0,
        engagement: Engagement::new(options.engage),
        notices: options.notices.clone(),
        log_ticks: options.sorties.is_none(),
        online: None,
        adapted: None,
        vehicle_changes: Vec::new(),
        settling: None,
    };
    let result = flying.fly(session, recorder, options, gauges, stop).await;
    let flying_us = session
        .status()
        .and_then(|s| s.mode)
        .is_some_and(Mode::follows_external_setpoints);
    if session.streaming() && flying_us {
        // Whatever happened, the autopilot gets the vehicle back before we return.
        if let Err(error) = session.hand_back().await {
            tracing::error!(%error, "could not hand the vehicle back at the end of the flight");
        }
    }
    // A standby hold while the pilot flies just stops: the pilot's mode is the pilot's.
    session.stop_stream();
    recorder.flush()?;
    result
}

/// Below this height \[m] a vehicle is on the ground (and takes off).
const ON_GROUND_M: f64 = 0.5;
/// The longest a climb back may take [s of vehicle time].
const CLIMB_BACK_S: f64 = 30.0;

/// A vehicle the daemon flies itself (engage "auto": the built-in SITL) found in the air
/// below the envelope, as a flight handed back low leaves it (the autopilot holds where it
/// was, and neither a takeoff nor a hand-over is possible there): the autopilot's own
/// position controller climbs it to the takeoff height above where it is, through a
/// position hold the supervisor approves, and takes it back.
async fn climb_back(session: &mut Session, options: &FlightOptions) -> Result<(), FlightError> {
    let Some(here) = session.latest().map(|s| s.state) else {
        return Err(FlightError::NoTelemetry);
    };
    let above = nalgebra::Vector3::new(
        here.position_ned_m.x,
        here.position_ned_m.y,
        -options.takeoff_m,
    );
    tracing::warn!(
        height_m = -here.position_ned_m.z,
        "in the air below the envelope: climbing back to {} m",
        options.takeoff_m
    );
    let hold = crate::safety::Supervisor::new(options.settings.limits(), above)
        .hold_origin(here.euler_rad.z);
    session.stream(hold);
    session.enter_offboard().await?;
    let start = session.vehicle_time_s();
    while session.vehicle_time_s() - start < CLIMB_BACK_S {
        session.pump().await?;
        let height = session.latest().map_or(0.0, |s| -s.state.position_ned_m.z);
        if height > options.takeoff_m - 0.3 {
            break;
        }
    }
    session.hand_back().await?;
    session.stop_stream();
    Ok(())
}

/// The loop's state across hand-overs.
#[derive(Debug)]
struct Flying {
    params: OwnParams,
    /// While the daemon has (or has just handed back) the vehicle.
    flight: Option<Flight>,
    /// Vehicle time of the first hand-over.
    started_s: Option<f64>,
    /// Vehicle time the schedule was first taken (a [`TrackPlan`] with a settled start
    /// counts its duration from here).
    tracking_since_s: Option<f64>,
    interrupts: Vec<Interrupt>,
    chirps: u32,
    /// The ticks the policy's schedule was followed on.
    ticks: Vec<Tick>,
    /// The longest a tick took to decide [s of wall time].
    worst_step_s: f64,
    /// Who has the vehicle between flights, and when it may be taken.
    engagement: Engagement,
    /// [`FlightOptions::notices`], this flight's own view of them.
    notices: Option<tokio::sync::watch::Receiver<String>>,
    /// Whether the policy's ticks are kept for the summary's tracking report: not by the
    /// service, whose connections last for days.
    log_ticks: bool,
    /// The nominal model tracked on every transition recorded, from the first.
    online: Option<OnlineIdentifier>,
    /// The world model the supervisor consults over the online estimate: the release it
    /// was made from, and the rows the estimate had then.
    adapted: Option<(Arc<Query>, Arc<Query>, u64)>,
    /// The changes of the vehicle the online identification found.
    vehicle_changes: Vec<Change>,
    /// The last change, until its estimate has settled and is published
    /// ([`FlightOptions::vehicle`]).
    settling: Option<Change>,
}

impl Flying {
    async fn fly(
        &mut self,
        session: &mut Session,
        recorder: &mut Recorder,
        options: &FlightOptions,
        gauges: &[Gauge],
        stop: &CancellationToken,
    ) -> Result<FlightSummary, FlightError> {
        let offboard = session
            .status()
            .map_or(Mode::Offboard, |s| s.flavour.offboard_mode());
        // The duration runs from the first hand-over; a run that is never handed the
        // vehicle ends after waiting that long.
        let waiting_since = session.vehicle_time_s();
        let mut next_report_s = waiting_since;
        let mut filled = false;
        if options.engage == Engage::Pilot {
            tracing::info!("waiting for the pilot: switch to {offboard} (or set FC_ENGAGE to 1)");
            session.announce(
                MavSeverity::MAV_SEVERITY_NOTICE,
                &format!("ready: switch to {offboard} to engage"),
            )?;
        }
        loop {
            let now = session.vehicle_time_s();
            let settled_pass = options.track.as_ref().is_some_and(|p| p.settled_start);
            let since = match self.tracking_since_s {
                Some(tracking) if settled_pass => tracking,
                _ => self.started_s.unwrap_or(waiting_since),
            };
            if now - since >= options.duration_s {
                break;
            }
            let elapsed = self.started_s.map_or(0.0, |start| now - start);
            if stop.is_cancelled() {
                tracing::info!("stop requested: handing the vehicle back");
                break;
            }
            let past_fill = options.fill_s.is_some_and(|fill| elapsed >= fill);
            // What has been recorded before this turn's telemetry: what a paced trainer's
            // release is due by (it cannot have been reached before the release was made).
            let recorded = recorder.recorded().transitions;
            if let Some(pace) = &options.pace {
                // Lockstep SITL only (never a real vehicle): the vehicle waits for training.
                tokio::select! {
                    admit = pace.admit(recorded) => if admit == Admit::Finished {
                        tracing::info!("every trainer is done: handing the vehicle back");
                        break;
                    },
                    () = stop.cancelled() => continue,
                }
            }
            session.pump().await?;
            let released_by_ground = self.answer_ground(session)?;
            if let Some(notices) = &mut self.notices
                && notices.has_changed().unwrap_or(false)
            {
                let notice = notices.borrow_and_update().clone();
                session.announce(MavSeverity::MAV_SEVERITY_INFO, &notice)?;
            }
            if past_fill && !filled {
                filled = true;
                tracing::info!("replay filled; training while flying on");
                session.announce(MavSeverity::MAV_SEVERITY_INFO, "replay filled, training")?;
            }
            let now = session.vehicle_time_s();
            if now >= next_report_s {
                next_report_s = now + 1.0;
                self.report_gauges(session, gauges, now)?;
            }
            let source = match &self.flight {
                Some(flight) => flight.source(),
                None if options.engage == Engage::Pilot => Source::Pilot,
                None => Source::Autopilot,
            };
            for sample in session.take_samples() {
                if let Some(transition) = recorder.record(sample, source) {
                    self.learn_online(session, options, &transition)?;
                }
            }
            if let Some(notice) = recorder.take_notice() {
                session.announce(MavSeverity::MAV_SEVERITY_WARNING, &notice)?;
            }
            // Safety and control act on the freshest telemetry, not the grid behind it.
            let Some(latest) = session.freshest().copied() else {
                continue;
            };
            if self.flight.is_none() {
                self.stand_by(session, options, offboard, &latest).await?;
                continue;
            }
            let status = session.status().copied();
            let flight = self.flight.as_mut().expect("flying");
            let taken = if released_by_ground {
                Some(flight.release_to_ground(now))
            } else {
                flight.taken_over(
                    now,
                    status.and_then(|s| s.mode),
                    offboard,
                    session.rc_sticks(),
                )
            };
            if let Some(interrupt) = taken {
                self.let_go(session, recorder, &interrupt, released_by_ground)
                    .await?;
                continue;
            }
            if let Some(query) = options
                .model
                .as_ref()
                .and_then(|feed| feed.borrow().due(recorded).cloned())
            {
                flight.set_model(adapted(&mut self.adapted, self.online.as_ref(), query));
            }
            let deciding = std::time::Instant::now();
            if let Some(plan) = &options.track {
                follow(session, flight, plan, now, recorded)?;
                if flight.track_mut().is_some() {
                    self.tracking_since_s.get_or_insert(now);
                }
            }
            let before = flight.phase();
            let decision = flight.step(now, &latest, session.link_alive());
            self.worst_step_s = self.worst_step_s.max(deciding.elapsed().as_secs_f64());
            log_phase_change(before, flight.phase());
            carry_out(session, recorder, flight, decision).await?;
            self.params.set_engaged(flight.engaged());
        }
        if let Some(flight) = self.flight.take() {
            session.hand_back().await?;
            self.keep(flight);
        }
        for sample in session.take_samples() {
            recorder.record(sample, Source::Autopilot);
        }
        let ticks = std::mem::take(&mut self.ticks);
        let tracking = ticks.first().map(|first| {
            let during: Vec<Interrupt> = self
                .interrupts
                .iter()
                .filter(|i| i.time_s >= first.time_s)
                .cloned()
                .collect();
            Tracking::of(&ticks, &during, 1.0 / crate::telemetry::GRID_HZ)
        });
        Ok(FlightSummary {
            recorded: recorder.recorded(),
            chirps: self.chirps,
            tracking,
            ticks,
            worst_step_ms: self.worst_step_s * 1e3,
            interrupts: std::mem::take(&mut self.interrupts),
            vehicle_changes: std::mem::take(&mut self.vehicle_changes),
            vehicle_time_s: self
                .started_s
                .map_or(0.0, |start| session.vehicle_time_s() - start),
            replay: recorder.writer().path().to_owned(),
        })
    }

    /// What a finished flight counted.
    fn keep(&mut self, mut flight: Flight) {
        self.interrupts.extend_from_slice(flight.interrupts());
        self.chirps += flight.chirps_started();
        if let Some(track) = flight.track_mut() {
            let log = track.take_log();
            if self.log_ticks {
                self.ticks.extend(log);
            }
        }
    }

    /// Answers the ground station's parameter requests that arrived with the last pump;
    /// true when it set FC_ENGAGE to 0 while the daemon flies.
    fn answer_ground(&mut self, session: &mut Session) -> Result<bool, FlightError> {
        let mut released = false;
        for (system, _, request) in session.take_ground_requests() {
            let answer = self.params.answer_from(system, &request);
            for reply in answer.replies {
                session.report(Report::ParamValue(reply))?;
            }
            if let Some(why) = &answer.refused {
                tracing::warn!("ground station: {why}");
                session.announce(MavSeverity::MAV_SEVERITY_WARNING, why)?;
            }
            if answer.changed {
                tracing::info!("ground station changed a parameter; the chirp and envelope follow");
                if let Some(flight) = &mut self.flight {
                    flight.retune(self.params.settings());
                }
            }
            released |= answer.engage == Some(false) && self.flight.is_some();
        }
        Ok(released)
    }

    /// The interrupt count and every gauge, as NAMED_VALUE_FLOAT.
    fn report_gauges(
        &self,
        session: &mut Session,
        gauges: &[Gauge],
        now_s: f64,
    ) -> Result<(), FlightError> {
        let time_boot_ms = (now_s * 1e3) as u32;
        let counted =
            self.interrupts.len() + self.flight.as_ref().map_or(0, |f| f.interrupts().len());
        session.report(Report::NamedValue(named_value(
            time_boot_ms,
            "interrupts",
            counted as f64,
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
}
