//! The flight: take the vehicle, fly the controller's setpoints under the safety
//! supervisor, hand the vehicle back to the autopilot on any violation, and take it again
//! once it has settled; the ground station reads and retunes it through its parameters.
//!
//! [`machine`] is the pure state machine (sample, vehicle time, link health and ground
//! requests in; what to do out). [`fly`] is its edge: it pumps the autopilot session,
//! records every grid sample, and carries the decisions out. Nothing here builds a
//! setpoint: what streams is what the supervisor approved. The flight never leaves the
//! vehicle in offboard without a stream: every way out hands it back first.

mod fly;
pub mod ground;
pub mod machine;
mod options;
pub mod report;

pub use fly::fly;
pub use machine::{Decision, Flight};
pub use options::{FlightError, FlightOptions, FlightSummary, Gauge};
