//! The link owns the bytes: address parsing, MAVLink framing, transports and tlog
//! recording. It knows nothing of flight.

pub mod address;
pub mod connection;
pub mod frame;
mod stats;
pub mod tlog;
pub mod transport;

pub use address::{Address, AddressError};
pub use connection::{Link, LinkConfig, LinkError};
pub use frame::{DecodeStats, Decoder, Frame, Rejection, Signer, encode};
pub use stats::LinkStats;

#[cfg(test)]
mod tests;
