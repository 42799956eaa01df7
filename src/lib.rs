//! falcon-companion: a companion-computer daemon that learns a multirotor's dynamics in
//! flight over MAVLink, after "Dreaming Falcon" (Vytla et al.).
//!
//! The pure core ([`dynamics`], the controllers and vehicle model in [`sim`], the
//! service's books in [`service`]) takes values and returns values; I/O lives at the
//! edges ([`app`], [`link`], the replay's store).
//!
//! How to use it, from a first flight on the simulator to a service on a real vehicle, is
//! the [`guide`].

pub mod app;
pub mod autopilot;
pub mod bench;
pub mod config;
pub mod controller;
pub mod durable;
pub mod dynamics;
pub mod eval;
pub mod flight;
pub mod guide;
pub mod link;
pub mod model;
pub mod policy;
pub mod protocol;
pub mod replay;
pub mod safety;
#[cfg(test)]
pub(crate) mod scratch;
pub mod service;
pub mod sim;
pub mod systemd;
pub mod telemetry;
