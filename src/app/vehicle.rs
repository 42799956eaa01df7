//! The vehicle a command flies, resolved at the edge: a real autopilot over the transport
//! its address names, or, for `sim`, the built-in SITL started here on this runtime
//! (in lockstep, or paced with `--speed`). The link below knows no simulator; this is where
//! the SITL's handle is kept, so that a SITL that fails is reported by its own error rather
//! than as a link that closed.

use anyhow::anyhow;
use tokio_util::sync::CancellationToken;

use super::Failure;
use crate::link::{Address, Link, LinkConfig};
use crate::sim::endpoint::server::{SitlTask, in_process, in_process_paced};
use crate::sim::endpoint::{Sitl, SitlConfig};

/// What the built-in SITL should be when the address is `sim`.
#[derive(Debug, Clone, Copy, Default)]
pub(super) struct BuiltIn {
    pub config: SitlConfig,
    /// Vehicle seconds per wall second; `None` runs in lockstep, as fast as the CPU allows.
    pub speed: Option<f64>,
}

/// Checks a command's `--speed`: above zero, and only for the built-in SITL.
///
/// # Errors
/// A usage [`Failure`] that says which.
pub(super) fn check_speed(address: &Address, speed: Option<f64>) -> Result<(), Failure> {
    if speed.is_some_and(|s| !(s.is_finite() && s > 0.0)) {
        return Err(Failure::usage(anyhow!(
            "--speed must be above zero (1 = real time)"
        )));
    }
    if speed.is_some() && *address != Address::Sim {
        return Err(Failure::usage(anyhow!(
            "--speed paces the built-in SITL; a real vehicle ({address}) flies in real time"
        )));
    }
    Ok(())
}

/// The far end of the link: nothing to hold for a real vehicle, the SITL's task for `sim`.
#[derive(Debug)]
pub(super) struct Vehicle {
    sitl: Option<SitlTask>,
}

/// Opens the link to `config.address`, starting the built-in SITL for `sim` (a paced one
/// runs until `shutdown` is cancelled; one in lockstep until its link is dropped).
///
/// # Errors
/// A usage [`Failure`] for a SITL configuration that cannot fly, a runtime one for a link
/// that cannot be opened.
pub(super) async fn connect(
    config: LinkConfig,
    built_in: BuiltIn,
    shutdown: &CancellationToken,
) -> Result<(Link, Vehicle), Failure> {
    if config.address != Address::Sim {
        let link = Link::open(config)
            .await
            .map_err(|e| Failure::runtime(e.into()))?;
        return Ok((link, Vehicle { sitl: None }));
    }
    let sitl = Sitl::new(built_in.config)
        .map_err(|e| Failure::usage(anyhow!("cannot start the built-in SITL: {e}")))?;
    let seed = built_in.config.sim.seed;
    let started = match built_in.speed {
        Some(speed) => in_process_paced(sitl, speed, seed, shutdown.clone().cancelled_owned()),
        None => in_process(sitl, None, seed),
    };
    let (link, task) = started
        .link(config)
        .map_err(|e| Failure::runtime(e.into()))?;
    Ok((link, Vehicle { sitl: Some(task) }))
}

impl Vehicle {
    /// `error`, unless the built-in SITL has stopped: then why it stopped, which is what
    /// went wrong (the link only saw its peer go).
    pub async fn explain(&mut self, error: anyhow::Error) -> anyhow::Error {
        let Some(task) = self.sitl.take_if(|task| task.is_finished()) else {
            return error;
        };
        match task.await {
            Ok(Err(sitl)) => anyhow!("the built-in SITL stopped: {sitl}"),
            Ok(Ok(summary)) => anyhow!(
                "the built-in SITL finished at t = {:.1} s ({error})",
                summary.vehicle_time_s
            ),
            Err(join) => anyhow!("the built-in SITL panicked: {join}"),
        }
    }

    /// Waits for the built-in SITL to end, once its link has been dropped (lockstep) or the
    /// shutdown cancelled (paced); says so if it failed.
    pub async fn close(self) {
        let Some(task) = self.sitl else { return };
        match task.await {
            Ok(Ok(_)) => {}
            Ok(Err(error)) => tracing::warn!(%error, "the built-in SITL stopped with an error"),
            Err(error) => tracing::warn!(%error, "the built-in SITL panicked"),
        }
    }
}
