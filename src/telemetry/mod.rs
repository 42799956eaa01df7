//! Telemetry to model inputs: MAVLink messages become the paper's 12-D state and the
//! applied action on a fixed grid of the vehicle's clock, interpolated between samples,
//! with explicit gaps where samples are missing, and statistics of rate, jitter and
//! dropouts per source.
//!
//! Pure: it reads message timestamps, never a clock.

mod grid;
mod intake;
mod measured;
mod observe;
mod stats;

pub use grid::{GridPoint, Resampler, Sample, Stream};
pub use intake::Intake;
pub use measured::Measured;
pub use observe::{Action, Observation, Rank, observe};
pub use stats::StreamStats;

/// The model grid's rate \[Hz] (the paper's 20 Hz).
pub const GRID_HZ: f64 = 20.0;

#[cfg(test)]
mod tests;
