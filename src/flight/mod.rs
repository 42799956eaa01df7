//! The flight: be handed the vehicle (by the pilot or the ground station, or, on the
//! built-in SITL, take it), fly the controller's setpoints under the safety supervisor,
//! hand the vehicle back to the autopilot on any violation and take it again once it has
//! settled, and let go the moment the pilot takes it back; the ground station reads and
//! retunes it through its parameters.
//!
//! [`machine`] is the pure state machine of a flight (freshest sample, vehicle time, link
//! health, the autopilot's mode and the pilot's sticks in; what to do out), and
//! [`engagement`] the pure rules of who has the vehicle between flights (when it may be
//! taken, when it must be let go). [`fly`] is their edge: it
//! pumps the autopilot session, records every grid sample, answers the ground station and
//! carries the decisions out. Nothing here builds a setpoint: what streams is what the
//! supervisor approved. It must never leave the vehicle in offboard without a stream, nor
//! take a vehicle it was not handed: every way out hands it back first.

pub mod engagement;
mod fly;
pub mod ground;
pub mod machine;
mod options;
pub mod report;

pub use fly::fly;
pub use machine::{Decision, Flight};
pub use options::{
    FlightError, FlightOptions, FlightSummary, Gauge, ModelFeed, OfferedPolicy, PilotFeed,
    PolicyFeed, SortiePlan, TrackPlan,
};
