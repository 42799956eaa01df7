//! Command producers: each tick they turn (state, time, seed) into a [`Command`] of body
//! rates and thrust. Pure functions; they never send anything: the safety supervisor
//! decides what reaches the vehicle.
//!
//! [`Command`]: crate::safety::Command

pub mod excitation;
pub mod schedule;
pub mod trim;
