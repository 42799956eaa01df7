//! The hand-over: taking the vehicle when it is handed over, and letting it go the moment
//! the pilot or the ground station takes it back.

use crate::autopilot::Mode;
use crate::autopilot::session::Session;
use crate::config::Engage;
use crate::protocol::dialect::MavSeverity;
use crate::replay::recorder::Recorder;
use crate::safety::supervisor::Interrupt;

use std::sync::atomic::Ordering;

use super::Flying;
use crate::controller::track::Pilot;
use crate::flight::engagement::{Standby, Standing};
use crate::flight::machine::{Flight, standby_hold};
use crate::flight::options::{FlightError, FlightOptions};
use crate::service::task::{Flown, choose};

impl Flying {
    /// Not flying: stream a hold while the vehicle could be taken, and take it when it is
    /// handed over.
    pub(super) async fn stand_by(
        &mut self,
        session: &mut Session,
        options: &FlightOptions,
        offboard: Mode,
        latest: &crate::telemetry::Sample,
    ) -> Result<(), FlightError> {
        let now = session.vehicle_time_s();
        let status = session.status().copied();
        let standing = Standing {
            now_s: now,
            armed: status.is_some_and(|s| s.armed),
            in_offboard: status.and_then(|s| s.mode) == Some(offboard),
            requested: self.params.engage_requested(),
        };
        let limits = self.params.settings().limits();
        let link_alive = session.link_alive();
        let by_pilot = match self
            .engagement
            .stand_by(standing, || standby_hold(limits, latest, now, link_alive))
        {
            Standby::Silent => {
                session.stop_stream();
                return Ok(());
            }
            Standby::Hold(hold) => {
                session.stream(hold);
                return Ok(());
            }
            Standby::Take { hold, by_pilot } => {
                session.stream(hold);
                by_pilot
            }
        };
        if !by_pilot {
            // The daemon was asked (auto, or the ground station): it switches itself.
            if let Err(error) = session.enter_offboard().await {
                if options.engage == Engage::Auto {
                    return Err(error.into());
                }
                tracing::warn!(%error, "could not take the vehicle");
                session.announce(
                    MavSeverity::MAV_SEVERITY_WARNING,
                    &format!("not engaged: {error}"),
                )?;
                self.params.withdraw_engage();
                session.stop_stream();
                return Ok(());
            }
        }
        let now = session.vehicle_time_s();
        let here = *session.freshest().unwrap_or(latest);
        let mut flight = Flight::new(
            self.params.settings(),
            options.seed,
            options.flown_s,
            &here,
            session.rc_sticks(),
            now,
        );
        session.stream(flight.hold_origin());
        flight.resume(now);
        self.started_s.get_or_insert(now);
        self.params.set_engaged(true);
        let flies = self.choose_sortie(options, &mut flight, now);
        tracing::info!(by_pilot, "engaged: {flies}");
        session.announce(MavSeverity::MAV_SEVERITY_INFO, &flies)?;
        self.flight = Some(flight);
        Ok(())
    }

    /// What this hand-over flies, said in a line. The service's sorties
    /// ([`FlightOptions::sorties`]) fly what `serve.task` chooses: the promoted policy's
    /// schedule from the first tick, or the excitation; anything else flies the excitation.
    fn choose_sortie(&self, options: &FlightOptions, flight: &mut Flight, now: f64) -> String {
        let Some(plan) = &options.sorties else {
            return "collection started".to_owned();
        };
        let number = plan.flown.fetch_add(1, Ordering::Relaxed) + 1;
        let settings = self.params.settings();
        let offered = plan.policy.borrow().clone();
        let serve = &settings.serve;
        let flown = choose(serve.task, number, serve.excite_fraction, offered.is_some());
        match (flown, offered) {
            (Flown::Policy, Some(policy)) => {
                let pilot = Pilot::Policy(policy.actor);
                flight.follow(settings.policy.targets(), pilot, now);
                format!("sortie {number}: policy gen {}", policy.generation)
            }
            _ => format!("sortie {number}: excitation"),
        }
    }

    /// The pilot or the ground station took the vehicle: stop streaming at once (to Position
    /// first when a stick moved or the ground station asked, so the vehicle is not left
    /// in offboard), count it, and stand by for a new hand-over.
    pub(super) async fn let_go(
        &mut self,
        session: &mut Session,
        recorder: &mut Recorder,
        interrupt: &Interrupt,
        by_ground: bool,
    ) -> Result<(), FlightError> {
        let cause = &interrupt.cause;
        tracing::warn!(%cause, "the vehicle was taken back; standing by");
        recorder.interrupt(interrupt);
        let still_ours = session
            .status()
            .and_then(|s| s.mode)
            .is_some_and(|m| m.follows_external_setpoints());
        let quiet_s = self.params.settings().envelope.recover_after_s;
        let now = session.vehicle_time_s();
        if let Some(mode) = self
            .engagement
            .released(now, quiet_s, still_ours, by_ground)
            && let Err(error) = session.set_mode(mode).await
        {
            tracing::error!(%error, "could not switch to {mode} after the take-over");
        }
        session.stop_stream();
        session.announce(
            MavSeverity::MAV_SEVERITY_WARNING,
            &format!("released: {cause}"),
        )?;
        self.params.withdraw_engage();
        self.params.set_engaged(false);
        if let Some(flight) = self.flight.take() {
            self.keep(flight);
        }
        Ok(())
    }
}
