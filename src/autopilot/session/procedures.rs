//! The flavour's procedures: mode changes, arming, takeoff, entering and leaving offboard,
//! each confirmed from the heartbeat.

use std::time::Duration;

use tokio::time::Instant;

use crate::protocol::dialect::{MavCmd, MavParamType, MavResult};

use super::{CONFIRM_TIMEOUT, Session, SessionError};
use crate::autopilot::command::CommandError;
use crate::autopilot::{Flavour, Mode, VehicleStatus};
use crate::protocol::GUID_OPTIONS_THRUST_IS_THRUST;

/// Rounds of retransmissions [`Session::hand_back`] tries before it gives up.
const HAND_BACK_ROUNDS: u32 = 3;

impl Session {
    async fn confirm(
        &mut self,
        wanted: &'static str,
        check: impl Fn(&VehicleStatus) -> bool,
    ) -> Result<(), SessionError> {
        let deadline = self.now() + CONFIRM_TIMEOUT;
        loop {
            if self.status.as_ref().is_some_and(&check) {
                return Ok(());
            }
            if self.now() >= deadline {
                let actual = self.status.map_or("no heartbeat", |s| s.mode_name);
                return Err(SessionError::NotConfirmed {
                    wanted,
                    actual,
                    timeout: CONFIRM_TIMEOUT,
                });
            }
            self.pump().await?;
        }
    }

    /// Switches mode and waits until the heartbeat shows it.
    ///
    /// # Errors
    /// [`SessionError`] if the mode is refused, unknown, or not confirmed.
    #[tracing::instrument(skip(self))]
    pub async fn set_mode(&mut self, mode: Mode) -> Result<(), SessionError> {
        let flavour = self.status.map_or(Flavour::Px4, |s| s.flavour);
        let custom = flavour
            .custom_mode(mode)
            .ok_or(SessionError::NoSuchMode(mode))?;
        let params = match flavour {
            Flavour::Px4 => [
                1.0,
                f32::from((custom >> 16) as u8),
                f32::from((custom >> 24) as u8),
                0.0,
                0.0,
                0.0,
                0.0,
            ],
            Flavour::Ardupilot => [1.0, custom as f32, 0.0, 0.0, 0.0, 0.0, 0.0],
        };
        self.command(MavCmd::MAV_CMD_DO_SET_MODE, params).await?;
        self.confirm(mode.name(), |s| s.mode == Some(mode)).await
    }

    /// Arms, retrying while the autopilot says "not yet" (its estimator converging), and
    /// waits for the heartbeat to show it.
    ///
    /// # Errors
    /// [`SessionError`] if arming is refused for good or never confirmed.
    #[tracing::instrument(skip_all)]
    pub async fn arm(&mut self) -> Result<(), SessionError> {
        let deadline = self.now() + Duration::from_secs(15);
        loop {
            match self
                .command(
                    MavCmd::MAV_CMD_COMPONENT_ARM_DISARM,
                    [1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0],
                )
                .await
            {
                Ok(()) => break,
                Err(SessionError::Command(CommandError::Rejected {
                    result: MavResult::MAV_RESULT_TEMPORARILY_REJECTED,
                    ..
                })) if self.now() < deadline => {
                    let wait_until = self.now() + Duration::from_millis(250);
                    while self.now() < wait_until {
                        self.pump().await?;
                    }
                }
                Err(error) => return Err(error),
            }
        }
        self.confirm("ARMED", |s| s.armed).await
    }

    /// Takes off to `altitude_m` above the ground and waits until there. PX4 takes the
    /// altitude from MIS_TAKEOFF_ALT (NAV_TAKEOFF's param7 is AMSL there); ArduCopter
    /// from param7, in GUIDED.
    ///
    /// # Errors
    /// [`SessionError`] if a step is refused or the climb does not finish in time.
    #[tracing::instrument(skip(self))]
    pub async fn takeoff(&mut self, altitude_m: f64) -> Result<(), SessionError> {
        let flavour = self.status.map_or(Flavour::Px4, |s| s.flavour);
        let param7 = match flavour {
            Flavour::Px4 => {
                self.set_param(
                    "MIS_TAKEOFF_ALT",
                    altitude_m as f32,
                    MavParamType::MAV_PARAM_TYPE_REAL32,
                )
                .await?;
                f32::NAN
            }
            Flavour::Ardupilot => {
                if self.status.and_then(|s| s.mode) != Some(Mode::Guided) {
                    self.set_mode(Mode::Guided).await?;
                }
                altitude_m as f32
            }
        };
        if !self.status.is_some_and(|s| s.armed) {
            self.arm().await?;
        }
        self.command(
            MavCmd::MAV_CMD_NAV_TAKEOFF,
            [0.0, 0.0, 0.0, f32::NAN, 0.0, 0.0, param7],
        )
        .await?;
        let start = self.vehicle_time_s();
        let timeout_s = 10.0 + altitude_m / 0.5;
        loop {
            self.pump().await?;
            let latest = self.latest();
            let height = latest.map_or(0.0, |s| -s.state.position_ned_m.z);
            let climbing = latest.map_or(1.0, |s| s.state.velocity_body_m_s.norm());
            if height > altitude_m - 0.3 && climbing < 0.2 {
                return Ok(());
            }
            if self.vehicle_time_s() - start > timeout_s {
                return Err(SessionError::ClimbTimeout {
                    wanted_m: altitude_m,
                    actual_m: height,
                    timeout_s,
                });
            }
        }
    }

    /// Whether body-rate setpoints fly as meant on this autopilot: ArduCopter reads
    /// SET_ATTITUDE_TARGET thrust as a climb rate unless GUID_OPTIONS has bit 3.
    ///
    /// # Errors
    /// [`SessionError::GuidedThrustIsClimbRate`], or the parameter read's error.
    pub async fn check_rates_fly(&mut self) -> Result<(), SessionError> {
        if self.status.is_some_and(|s| s.flavour == Flavour::Ardupilot) {
            let options = self.read_param("GUID_OPTIONS").await? as u32;
            if options & GUID_OPTIONS_THRUST_IS_THRUST == 0 {
                return Err(SessionError::GuidedThrustIsClimbRate(options));
            }
        }
        Ok(())
    }

    /// Hands control to the companion: PX4 OFFBOARD as soon as a setpoint of the stream has
    /// gone out (PX4 asks only that the last one be younger than COM_OF_LOSS_T); ArduCopter
    /// GUIDED once GUID_OPTIONS says thrust is thrust.
    ///
    /// # Errors
    /// [`SessionError`] if there is no stream, ArduCopter is set up to read thrust as a
    /// climb rate, or the mode is refused.
    #[tracing::instrument(skip_all)]
    pub async fn enter_offboard(&mut self) -> Result<(), SessionError> {
        let flavour = self.status.map_or(Flavour::Px4, |s| s.flavour);
        let mode = flavour.offboard_mode();
        if self.stream.is_none() {
            return Err(SessionError::NoStream(mode));
        }
        self.check_rates_fly().await?;
        // Two stream periods: at least one setpoint has left. PX4 answers
        // TEMPORARILY_REJECTED if it has not arrived (a lost datagram): stream on, ask again.
        let mut attempts = 0;
        let mut wait_s = 2.0 / super::STREAM_HZ;
        loop {
            let start = self.vehicle_time_s();
            while self.vehicle_time_s() - start < wait_s {
                self.pump().await?;
            }
            wait_s = 0.5;
            attempts += 1;
            match self.set_mode(mode).await {
                Err(SessionError::Command(CommandError::Rejected {
                    result: MavResult::MAV_RESULT_TEMPORARILY_REJECTED,
                    ..
                })) if attempts < 3 => {
                    tracing::info!(attempts, "{} not accepted yet; streaming on", mode.name());
                }
                result => return result,
            }
        }
    }

    /// Gives the vehicle back to the autopilot's own controller; the stream stops only once
    /// the heartbeat confirms the new mode, so the vehicle is never in offboard without it.
    ///
    /// # Errors
    /// [`SessionError`] if the fallback mode is refused or not confirmed (the stream keeps
    /// going, so the autopilot keeps a setpoint).
    #[tracing::instrument(skip_all)]
    pub async fn hand_back(&mut self) -> Result<(), SessionError> {
        let flavour = self.status.map_or(Flavour::Px4, |s| s.flavour);
        let fallback = flavour.fallback_mode();
        // A lossy link must not keep the vehicle with us: when a round of retransmissions
        // goes unanswered, ask again (the stream keeps the vehicle flying meanwhile), unless
        // the heartbeat already shows the switch and only its ACK was lost.
        let mut rounds = 1;
        loop {
            match self.set_mode(fallback).await {
                Err(SessionError::Command(CommandError::NoAck { .. }))
                    if self.status.is_some_and(|s| s.mode == Some(fallback)) =>
                {
                    break;
                }
                Err(SessionError::Command(CommandError::NoAck { attempts, .. }))
                    if rounds < HAND_BACK_ROUNDS =>
                {
                    rounds += 1;
                    tracing::warn!(
                        attempts,
                        rounds,
                        "the hand-back went unanswered; asking again"
                    );
                }
                result => {
                    result?;
                    break;
                }
            }
        }
        self.stop_stream();
        Ok(())
    }

    /// Keeps the session going for `seconds` of vehicle time.
    ///
    /// # Errors
    /// [`SessionError::Link`] if the link fails.
    pub async fn run_for(&mut self, seconds: f64) -> Result<(), SessionError> {
        let start = self.vehicle_time_s();
        let wall_deadline = Instant::now() + Duration::from_secs_f64(seconds * 4.0 + 5.0);
        while self.vehicle_time_s() - start < seconds && Instant::now() < wall_deadline {
            self.pump().await?;
        }
        Ok(())
    }
}
