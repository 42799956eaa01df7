//! A pilot on the transmitter, scripted on the vehicle clock: what a person does that the
//! daemon must follow. With a script the SITL has an RC link: it streams RC_CHANNELS, and
//! the pilot flies the vehicle up, flips the mode switch to Offboard (GUIDED) and back, and
//! moves a stick, each once, at the times given. Deterministic in lockstep, so engagement
//! and override are tested in vehicle time.

use crate::protocol::dialect::{MavMessage, RC_CHANNELS_DATA};

use super::{Flavour, Mode, Sitl};

/// Stick centre and the roll deflection of [`PilotScript::stick_at_s`] [µs].
const CENTRE_US: u16 = 1500;
const DEFLECTION_US: u16 = 300;
/// How long the stick stays deflected [s].
const STICK_S: f64 = 1.0;

/// What the pilot does, in vehicle seconds. The default does nothing (and there is no RC).
#[derive(Debug, Clone, Copy, PartialEq, Default, serde::Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct PilotScript {
    /// Arm and take off to `takeoff_m` [m] (default 5).
    pub takeoff_at_s: Option<f64>,
    pub takeoff_m: Option<f64>,
    /// Flip the mode switch to Offboard (PX4) or GUIDED (ArduCopter). Refused, as the real
    /// autopilot refuses it, unless a companion streams setpoints.
    pub offboard_at_s: Option<f64>,
    /// Flip it back to Position (PX4 POSCTL, ArduCopter POSHOLD).
    pub release_at_s: Option<f64>,
    /// Deflect the roll stick by 300 µs for a second.
    pub stick_at_s: Option<f64>,
}

impl PilotScript {
    /// Whether there is a pilot at all (and so an RC link).
    pub fn present(&self) -> bool {
        *self != Self::default()
    }

    /// Every time the script names, for validation.
    pub(super) fn times(&self) -> [Option<f64>; 5] {
        [
            self.takeoff_at_s,
            self.takeoff_m,
            self.offboard_at_s,
            self.release_at_s,
            self.stick_at_s,
        ]
    }
}

/// Which of the script's events have happened.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub(super) struct PilotState {
    done: [bool; 3],
}

impl Sitl {
    /// Carries out the pilot's actions that are due.
    pub(super) fn fly_pilot(&mut self) {
        let script = self.config.faults.pilot;
        let now = self.sim.time_s();
        let due = |at: Option<f64>, done: bool| !done && at.is_some_and(|t| now >= t);
        if due(script.takeoff_at_s, self.pilot.done[0]) {
            self.pilot.done[0] = true;
            self.pilot_takeoff(script.takeoff_m.unwrap_or(5.0));
        }
        if due(script.offboard_at_s, self.pilot.done[1]) {
            self.pilot.done[1] = true;
            let mode = match self.config.personality {
                Flavour::Px4 => Mode::Offboard,
                Flavour::Ardupilot => Mode::Guided,
            };
            tracing::info!(target: "sitl", "pilot: mode switch to {mode}");
            self.request_mode(Some(mode));
        }
        if due(script.release_at_s, self.pilot.done[2]) {
            self.pilot.done[2] = true;
            tracing::info!(target: "sitl", "pilot: mode switch to POSITION");
            self.request_mode(Some(Mode::Position));
        }
    }

    fn pilot_takeoff(&mut self, altitude_m: f64) {
        tracing::info!(target: "sitl", altitude_m, "pilot: arm and take off");
        if self.config.personality == Flavour::Ardupilot {
            self.request_mode(Some(Mode::Guided));
        }
        let armed = self.arm();
        // PX4's takeoff altitude is above mean sea level.
        let param7 = match self.config.personality {
            Flavour::Px4 => self.home_altitude_m() + altitude_m,
            Flavour::Ardupilot => altitude_m,
        };
        let took_off = self.takeoff(param7 as f32);
        tracing::info!(target: "sitl", ?armed, ?took_off, "pilot: takeoff");
    }

    /// RC_CHANNELS as the transmitter's sticks stand (`None` without a pilot).
    pub(super) fn rc_channels(&self) -> Option<MavMessage> {
        let script = self.config.faults.pilot;
        if !script.present() {
            return None;
        }
        let now = self.sim.time_s();
        let deflected = script
            .stick_at_s
            .is_some_and(|t| (t..t + STICK_S).contains(&now));
        let roll = CENTRE_US + if deflected { DEFLECTION_US } else { 0 };
        Some(MavMessage::RC_CHANNELS(RC_CHANNELS_DATA {
            time_boot_ms: self.time_boot_ms(),
            chancount: 8,
            chan1_raw: roll,
            chan2_raw: CENTRE_US,
            chan3_raw: CENTRE_US,
            chan4_raw: CENTRE_US,
            chan5_raw: 1000,
            chan6_raw: 1000,
            chan7_raw: 1000,
            chan8_raw: 1000,
            rssi: 255,
            ..Default::default()
        }))
    }
}
