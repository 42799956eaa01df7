//! The link owns the bytes: address parsing, MAVLink framing, transports and tlog
//! recording. It knows nothing of flight.

pub mod address;
pub mod connection;
pub mod frame;
pub mod tlog;
pub mod transport;

pub use address::{Address, AddressError};
pub use connection::{Link, LinkConfig, LinkError, LinkStats};
pub use frame::{DecodeStats, Decoder, Frame, Rejection, Signer, encode};

#[cfg(test)]
mod tests;
