//! A changed vehicle adopted while training: the physics model flies its nominal model,
//! and the next batches come from what was recorded since the change.

use super::Trainer;
use crate::model::WorldModel;

/// A vehicle the trainer adopted after a change.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Adoption {
    /// The update it was adopted after.
    pub update: u64,
    /// Vehicle time of the change \[s].
    pub since_s: f64,
    /// The thrust per command adopted \[N] (the physics model's; none for the LSTM).
    pub thrust_n: Option<f64>,
}

/// Batches drawn from what was recorded since `since_s` until `until_update`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(super) struct RecentFirst {
    pub(super) since_s: f64,
    pub(super) until_update: u64,
}

/// Updates after a change whose batches come from after it alone: at the pace the
/// built-in SITL trains the physics model, ten seconds of flight.
pub const RECENT_FIRST_UPDATES: u64 = 500;

impl Trainer {
    /// The vehicle changed (`vehicle`: the online identification's estimate once it
    /// settled). The physics model flies its nominal model under the residual from the
    /// next update on (and its checkpoints keep it), and the next
    /// [`RECENT_FIRST_UPDATES`] batches of either model come from what was recorded since
    /// the change: the model learns the vehicle as it is before the older flights weigh
    /// in again.
    pub fn adopt(&mut self, vehicle: &crate::model::online::NewVehicle) {
        let thrust_n = match &mut self.model {
            WorldModel::Physics(model) => {
                model.set_nominal(vehicle.nominal.clone());
                self.model_config.nominal = Some(vehicle.nominal.clone());
                Some(vehicle.nominal.thrust_n)
            }
            WorldModel::Rnn(_) => None,
        };
        self.recent_first = Some(RecentFirst {
            since_s: vehicle.since_s,
            until_update: self.updates + RECENT_FIRST_UPDATES,
        });
        self.adopted.push(Adoption {
            update: self.updates,
            since_s: vehicle.since_s,
            thrust_n,
        });
    }
}
