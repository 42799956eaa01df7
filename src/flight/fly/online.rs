//! The online identification in the flight loop: every recorded transition fed to it,
//! the changes it tells said to the ground station and published to the trainers, and
//! the supervisor's world model flown over its estimate.

use std::sync::Arc;

use super::Flying;
use crate::autopilot::session::Session;
use crate::flight::options::{FlightError, FlightOptions};
use crate::model::online::{NewVehicle, OnlineIdentifier, SETTLE_S};
use crate::model::query::Query;
use crate::protocol::dialect::MavSeverity;
use crate::replay::Transition;

/// `query` over the online identification's estimate once it has warmed up (made again
/// from a new release, or a second after the last), else as released.
pub(super) fn adapted(
    kept: &mut Option<(Arc<Query>, Arc<Query>, u64)>,
    online: Option<&OnlineIdentifier>,
    query: Arc<Query>,
) -> Arc<Query> {
    let Some(online) = online.filter(|online| online.warm()) else {
        return query;
    };
    if let Some((source, adapted, rows)) = kept.as_ref()
        && Arc::ptr_eq(source, &query)
        && online.rows() < rows + ADAPT_EVERY_ROWS
    {
        return adapted.clone();
    }
    let adapted = Arc::new(query.with_nominal(&online.nominal(query.nominal())));
    *kept = Some((query, adapted.clone(), online.rows()));
    adapted
}

/// Grid steps between two updates of the supervisor's world model to the online
/// estimate (a second: each is a copy of the model's weights).
const ADAPT_EVERY_ROWS: u64 = 20;

impl Flying {
    /// Takes a recorded transition and the newest motor outputs into the online
    /// identification (started on the first, from the world model's nominal model where
    /// there is one, else the prior of `[vehicle]`), tells the log and the ground station of a change it finds, and
    /// publishes the vehicle to the trainers once the estimate has settled after it.
    pub(super) fn learn_online(
        &mut self,
        session: &mut Session,
        options: &FlightOptions,
        transition: &Transition,
    ) -> Result<(), FlightError> {
        let online = self.online.get_or_insert_with(|| {
            let mass_kg = options.settings.vehicle.mass_kg;
            let period_s = 1.0 / crate::telemetry::GRID_HZ;
            let model = options.model.as_ref().and_then(|feed| {
                feed.borrow()
                    .due(u64::MAX)
                    .map(|query| query.nominal().clone())
            });
            match model {
                Some(nominal) => OnlineIdentifier::new(&nominal, mass_kg, period_s),
                None => OnlineIdentifier::from_prior(mass_kg, transition.action[3], period_s),
            }
        });
        if let Some(outputs) = session.motor_outputs() {
            online.motors(outputs);
        }
        if let Some(change) = online.step(transition) {
            tracing::warn!(at_s = change.at_s, "{change}");
            session.announce(MavSeverity::MAV_SEVERITY_WARNING, &change.to_string())?;
            self.vehicle_changes.push(change);
            self.settling = Some(change);
        }
        if let Some(change) = self.settling
            && transition.time_s >= change.at_s + SETTLE_S
        {
            self.settling = None;
            if let Some(vehicle) = &options.vehicle {
                let nominal = online.vehicle();
                tracing::info!(
                    thrust_n = nominal.thrust_n,
                    "the vehicle settled after the change: the trainers adopt it"
                );
                vehicle.send_replace(Some(NewVehicle {
                    since_s: change.at_s,
                    nominal,
                }));
            }
        }
        Ok(())
    }
}
