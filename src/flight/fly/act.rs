//! What a tick decided, carried out: the state machine's decision, the schedule's
//! hand-over between the excitation, the autopilot's velocity controller and the policy,
//! and the phase changes in the log.

use crate::autopilot::session::Session;
use crate::controller::schedule::Phase;
use crate::controller::track::Pilot;
use crate::protocol::dialect::MavSeverity;
use crate::replay::recorder::Recorder;

use crate::flight::engagement::{Offer, Schedule, schedule};
use crate::flight::machine::{Decision, Flight};
use crate::flight::options::{FlightError, PilotFeed, TrackPlan};

/// Hands the command schedule over as `plan` says and [`schedule`] rules (the policy's
/// actor read from its feed without waiting on the trainer: reading it takes no lock the
/// trainer holds while it trains), saying so in the log and to the ground station.
pub(super) fn follow(
    session: &mut Session,
    flight: &mut Flight,
    plan: &TrackPlan,
    now_s: f64,
    recorded: u64,
) -> Result<(), FlightError> {
    let offer = match &plan.pilot {
        PilotFeed::Autopilot => Offer::Autopilot,
        PilotFeed::Policy(actor) => Offer::Policy(actor.borrow().due(recorded).cloned()),
    };
    let tracking = flight.track_mut().is_some();
    match schedule(flight.phase(), tracking, plan.settled_start, offer) {
        Schedule::Keep => {}
        Schedule::Autopilot => {
            tracing::info!("following the schedule with the autopilot's velocity controller");
            flight.follow(plan.targets, Pilot::Autopilot, now_s);
        }
        Schedule::Policy(actor) => {
            tracing::info!("the policy takes over from the excitation");
            session.announce(MavSeverity::MAV_SEVERITY_INFO, "policy flying")?;
            flight.follow(plan.targets, Pilot::Policy(actor), now_s);
        }
        Schedule::Swap(actor) => {
            if let Some(track) = flight.track_mut() {
                track.set_actor(actor);
            }
        }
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
