//! The link owns the bytes: address parsing, MAVLink framing, transports and tlog
//! recording. It knows nothing of flight.

pub mod address;
pub mod frame;
pub mod tlog;
pub mod transport;

pub use address::{Address, AddressError};
pub use frame::{DecodeStats, Decoder, Frame, encode};
