//! What a tick decided, carried out: the state machine's decision, the schedule's
//! hand-over between the excitation, the autopilot's velocity controller and the policy,
//! and the phase changes in the log.

use crate::autopilot::session::Session;
use crate::controller::schedule::Phase;
use crate::controller::track::Pilot;
use crate::protocol::dialect::MavSeverity;
use crate::replay::recorder::Recorder;

use crate::flight::machine::{Decision, Flight};
use crate::flight::options::{FlightError, PilotFeed, TrackPlan};

/// Hands the flight to the policy's schedule as `plan` says: the autopilot's velocity
/// controller at once; the policy once an actor is due (with `recorded` transitions
/// recorded) and the excitation is between sorties (returning home); either only once
/// settled at home when the plan's start is settled; then each newer actor
/// as it falls due, without waiting on the trainer (reading the feed takes no lock the
/// trainer holds while it trains).
pub(super) fn follow(
    session: &mut Session,
    flight: &mut Flight,
    plan: &TrackPlan,
    now_s: f64,
    recorded: u64,
) -> Result<(), FlightError> {
    let settled = matches!(
        flight.phase(),
        Some(Phase::Return {
            settled_since_s: Some(_),
            ..
        })
    );
    if plan.settled_start && !settled && flight.track_mut().is_none() {
        return Ok(());
    }
    match (&plan.pilot, flight.track_mut()) {
        (PilotFeed::Autopilot, None) => {
            tracing::info!("following the schedule with the autopilot's velocity controller");
            flight.follow(plan.targets, Pilot::Autopilot, now_s);
        }
        (PilotFeed::Policy(actor), None) => {
            let between = matches!(flight.phase(), Some(Phase::Return { .. }));
            let due = actor.borrow().due(recorded).cloned();
            if let Some(actor) = due.filter(|_| between) {
                tracing::info!("the policy takes over from the excitation");
                session.announce(MavSeverity::MAV_SEVERITY_INFO, "policy flying")?;
                flight.follow(plan.targets, Pilot::Policy(actor), now_s);
            }
        }
        (PilotFeed::Policy(actor), Some(track)) => {
            let due = actor.borrow().due(recorded).cloned();
            if let Some(due) = due {
                track.set_actor(due);
            }
        }
        (PilotFeed::Autopilot, Some(_)) => {}
    }
    Ok(())
}

/// Does what the state machine decided.
pub(super) async fn carry_out(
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
            recorder.interrupt(&interrupt);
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

pub(super) fn log_phase_change(before: Option<Phase>, after: Option<Phase>) {
    let (Some(before), Some(after)) = (before, after) else {
        return;
    };
    let same = match (before, after) {
        (Phase::Chirp { index: a, .. }, Phase::Chirp { index: b, .. }) => a == b,
        (Phase::Return { .. }, Phase::Return { .. })
        | (Phase::Brake { .. }, Phase::Brake { .. }) => true,
        _ => false,
    };
    if same {
        return;
    }
    match after {
        Phase::Chirp {
            index,
            leg,
            trim_ned_m_s,
            ..
        } => tracing::info!(
            index,
            leg,
            trim_n = trim_ned_m_s.x,
            trim_e = trim_ned_m_s.y,
            trim_d = trim_ned_m_s.z,
            "chirp"
        ),
        Phase::Brake { .. } => tracing::debug!("braking to a stop"),
        Phase::Return { .. } => tracing::debug!("returning to the origin"),
    }
}
