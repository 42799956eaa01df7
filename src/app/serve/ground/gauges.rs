//! What the ground trainer and the flight share: the figures shown to the ground
//! station, the verdicts said to it, the policy the sorties may fly, and the vehicle
//! after a change.

use std::sync::Arc;

use crate::model::online::NewVehicle;

/// What the ground trainer shows the ground station (NAMED_VALUE_FLOAT, once a second
/// while the flight loop runs): the generation flying, and how well it predicts the
/// newest flight 15 steps ahead (position RMSE \[m]).
#[derive(Debug)]
pub(in crate::app) struct Gauges {
    pub generation: tokio::sync::watch::Sender<f64>,
    pub err15: tokio::sync::watch::Sender<f64>,
    /// Each generation's verdict, in a line (STATUSTEXT).
    pub notice: tokio::sync::watch::Sender<String>,
    /// The policy the sorties may fly.
    pub policy: tokio::sync::watch::Sender<Option<crate::flight::OfferedPolicy>>,
    /// The vehicle after a change, as the flight publishes it: each model's next
    /// generation adopts it ([`crate::model::train::Trainer::adopt`]) until one that did is
    /// promoted.
    pub vehicle: Arc<tokio::sync::watch::Sender<Option<NewVehicle>>>,
}

impl Gauges {
    pub fn new() -> Self {
        Self {
            generation: tokio::sync::watch::channel(f64::NAN).0,
            err15: tokio::sync::watch::channel(f64::NAN).0,
            notice: tokio::sync::watch::channel(String::new()).0,
            policy: tokio::sync::watch::channel(None).0,
            vehicle: Arc::new(tokio::sync::watch::channel(None).0),
        }
    }

    /// The flight's view of them.
    pub fn shown(&self) -> Vec<crate::flight::Gauge> {
        vec![
            crate::flight::Gauge {
                name: "gen",
                value: self.generation.subscribe(),
            },
            crate::flight::Gauge {
                name: "err15",
                value: self.err15.subscribe(),
            },
        ]
    }
}
