//! The guide: what the daemon does and how to use it, a page at a time. Each page is a
//! Markdown file beside this one, so it reads the same on the forge and in `cargo doc`;
//! the command-line reference is generated from the command line itself, and a test keeps
//! it so.

#[doc = include_str!("real-vehicle.md")]
pub mod real_vehicle {}

#[doc = include_str!("run.md")]
pub mod run {}

#[doc = include_str!("service.md")]
pub mod service {}

#[doc = include_str!("configuration.md")]
pub mod configuration {}

#[doc = include_str!("models.md")]
pub mod models {}

#[doc = include_str!("policy.md")]
pub mod policy {}

#[doc = include_str!("logs.md")]
pub mod logs {}

#[doc = include_str!("simulator.md")]
pub mod simulator {}

#[doc = include_str!("design.md")]
pub mod design {}

#[doc = include_str!("internals.md")]
pub mod internals {}

#[doc = include_str!("cli.md")]
pub mod cli {}

#[cfg(test)]
mod tests;
