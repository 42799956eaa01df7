//! A pilot on the transmitter, scripted on the vehicle clock: what a person does that the
//! daemon must follow. With a script the SITL has an RC link: it streams RC_CHANNELS, and
//! the pilot flies the vehicle up, flips the mode switch to Offboard (GUIDED) and back, and
//! moves a stick, each once, at the times given; and flies patterns on the sticks, in
//! Position (the sticks ask for a velocity) and in Stabilized (they ask for a tilt), as a
//! pilot's flight in a real log does. Deterministic in lockstep, so engagement and override
//! are tested in vehicle time.

use nalgebra::{UnitQuaternion, Vector3};

use crate::protocol::dialect::{MavMessage, RC_CHANNELS_DATA};
use crate::sim::control::{Setpoint, TrajectorySetpoint};

use super::{Flavour, Mode, Sitl, Task};

/// Stick centre and full deflection \[µs].
const CENTRE_US: f64 = 1500.0;
const FULL_US: f64 = 500.0;
/// The roll deflection of [`PilotScript::stick_at_s`] (300 µs), and how long it lasts \[s].
const STICK: f64 = 0.6;
const STICK_S: f64 = 1.0;
/// How long each pattern lasts \[s].
pub(super) const PATTERN_S: f64 = 16.0;
/// The steepest tilt full stick asks for in Stabilized \[rad] (PX4's MPC_MAN_TILT_MAX 35
/// deg), and the fastest speed in Position [m/s] (a modest MPC_VEL_MANUAL).
pub(super) const MAX_TILT_RAD: f64 = 0.61;
pub(super) const MAX_SPEED_M_S: f64 = 5.0;

/// The sticks, each -1..1: roll right, pitch forward, yaw right, throttle up.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub(super) struct Sticks {
    pub roll: f64,
    pub pitch: f64,
    pub yaw: f64,
    pub throttle: f64,
}

impl Sticks {
    /// Whether a horizontal stick is off centre.
    pub(super) fn moved(&self) -> bool {
        self.roll != 0.0 || self.pitch != 0.0
    }
}

/// 0 to 1 and back over a leg of `length_s`, with half-second ramps: a thumb, not a step.
fn ramp(t: f64, length_s: f64) -> f64 {
    let edge = |x: f64| {
        let x = (x / 0.5).clamp(0.0, 1.0);
        x * x * (3.0 - 2.0 * x)
    };
    edge(t) * edge(length_s - t)
}

/// What the pilot does, in vehicle seconds. The default does nothing (and there is no RC).
#[derive(Debug, Clone, Copy, PartialEq, Default, serde::Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct PilotScript {
    /// Arm and take off to `takeoff_m` \[m] (default 5).
    pub takeoff_at_s: Option<f64>,
    pub takeoff_m: Option<f64>,
    /// Flip the mode switch to Offboard (PX4) or GUIDED (ArduCopter). Refused, as the real
    /// autopilot refuses it, unless a companion streams setpoints.
    pub offboard_at_s: Option<f64>,
    /// Flip it back to Position (PX4 POSCTL, ArduCopter POSHOLD).
    pub release_at_s: Option<f64>,
    /// Hand over again and again: both flips repeat this often \[s], from their first
    /// times (the sorties of a pilot who lends the vehicle every few minutes).
    pub handover_every_s: Option<f64>,
    /// Deflect the roll stick by 300 µs for a second.
    pub stick_at_s: Option<f64>,
    /// Fly a square in Position on the sticks (forward, right, back, left, 4 s each at 60 %
    /// stick), switching to Position first.
    pub position_pattern_at_s: Option<f64>,
    /// Switch to Stabilized (PX4 STABILIZED, ArduCopter STABILIZE), fly tilts and yaw on
    /// the sticks for 16 s holding the height with the throttle, then switch to Position.
    pub manual_pattern_at_s: Option<f64>,
}

impl PilotScript {
    /// Whether there is a pilot at all (and so an RC link).
    pub fn present(&self) -> bool {
        *self != Self::default()
    }

    /// Every time the script names, for validation.
    pub(super) fn times(&self) -> [Option<f64>; 8] {
        [
            self.takeoff_at_s,
            self.takeoff_m,
            self.offboard_at_s,
            self.release_at_s,
            self.handover_every_s,
            self.stick_at_s,
            self.position_pattern_at_s,
            self.manual_pattern_at_s,
        ]
    }

    /// Where the sticks stand at `now` \[s] (centred outside the script's stick inputs).
    pub(super) fn sticks(&self, now: f64) -> Sticks {
        let since = |at: Option<f64>| {
            at.map(|at| now - at)
                .filter(|t| (0.0..PATTERN_S).contains(t))
        };
        let mut sticks = Sticks::default();
        if self
            .stick_at_s
            .is_some_and(|t| (t..t + STICK_S).contains(&now))
        {
            sticks.roll = STICK;
        }
        if let Some(t) = since(self.position_pattern_at_s) {
            let leg = (t / 4.0).floor();
            let push = STICK * ramp(t - 4.0 * leg, 4.0);
            match leg as u8 {
                0 => sticks.pitch = push,
                1 => sticks.roll = push,
                2 => sticks.pitch = -push,
                _ => sticks.roll = -push,
            }
        }
        if let Some(t) = since(self.manual_pattern_at_s) {
            let wave = |amplitude: f64, hz: f64, phase: f64| {
                amplitude * ramp(t, PATTERN_S) * (std::f64::consts::TAU * hz * t + phase).sin()
            };
            sticks.roll = wave(0.4, 0.35, 0.0);
            sticks.pitch = wave(0.4, 0.25, 1.0);
            sticks.yaw = wave(0.3, 0.15, 2.0);
        }
        sticks
    }
}

/// Which of the script's events have happened: each once, but the flips to Offboard and
/// back, which are counted.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub(super) struct PilotState {
    done: [bool; 4],
    handovers: u32,
    releases: u32,
}

/// Whether the `count`-th time of an event first due at `at` and repeating `every` is due.
fn repeat_due(at: Option<f64>, every: Option<f64>, count: u32, now: f64) -> bool {
    match (at, every) {
        (Some(at), Some(every)) if every > 0.0 => now >= at + f64::from(count) * every,
        (Some(at), _) => count == 0 && now >= at,
        (None, _) => false,
    }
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
        let every = script.handover_every_s;
        if repeat_due(script.offboard_at_s, every, self.pilot.handovers, now) {
            self.pilot.handovers += 1;
            let mode = match self.config.personality {
                Flavour::Px4 => Mode::Offboard,
                Flavour::Ardupilot => Mode::Guided,
            };
            tracing::info!(target: "sitl", "pilot: mode switch to {mode}");
            self.request_mode(Some(mode));
        }
        if repeat_due(script.release_at_s, every, self.pilot.releases, now) {
            self.pilot.releases += 1;
            tracing::info!(target: "sitl", "pilot: mode switch to POSITION");
            self.request_mode(Some(Mode::Position));
            if every.is_some() {
                self.pilot_climb_back(script.takeoff_m.unwrap_or(5.0));
            }
        }
        if due(script.position_pattern_at_s, self.pilot.done[1]) {
            self.pilot.done[1] = true;
            tracing::info!(target: "sitl", "pilot: mode switch to POSITION, a square on the sticks");
            self.request_mode(Some(Mode::Position));
        }
        if due(script.manual_pattern_at_s, self.pilot.done[2]) {
            self.pilot.done[2] = true;
            let mode = match self.config.personality {
                Flavour::Px4 => Mode::PX4_STABILIZED,
                Flavour::Ardupilot => Mode::STABILIZE,
            };
            tracing::info!(target: "sitl", "pilot: mode switch to STABILIZED, tilts on the sticks");
            self.request_mode(Some(mode));
        }
        let manual_done = script.manual_pattern_at_s.map(|t| t + PATTERN_S);
        if due(manual_done, self.pilot.done[3]) {
            self.pilot.done[3] = true;
            tracing::info!(target: "sitl", "pilot: mode switch to POSITION");
            self.request_mode(Some(Mode::Position));
        }
    }

    /// Back to the takeoff height in Position, where the vehicle was handed back low or
    /// high: what a pilot who lends it again and again does before the next time.
    fn pilot_climb_back(&mut self, altitude_m: f64) {
        let here = self.sim.estimate().position_ned_m;
        if self.mode == Mode::Position && (-here.z - altitude_m).abs() > 1.0 {
            tracing::info!(target: "sitl", altitude_m, "pilot: climbing back");
            self.task = Task::Climb {
                from_ned_m: here,
                target_ned_m: Vector3::new(here.x, here.y, -altitude_m),
                started_s: self.sim.time_s(),
            };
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

    /// Position on the sticks, as PX4's POSCTL flies them: a horizontal velocity in the
    /// heading's frame, the height held at `hold`'s; where the sticks centre, the vehicle
    /// holds where it is then.
    pub(super) fn fly_position_sticks(
        &mut self,
        sticks: Sticks,
        hold: Vector3<f64>,
        yaw_rad: f64,
    ) -> Setpoint {
        let (sin, cos) = yaw_rad.sin_cos();
        let forward = sticks.pitch * MAX_SPEED_M_S;
        let right = sticks.roll * MAX_SPEED_M_S;
        let here = self.sim.estimate().position_ned_m;
        self.task = Task::HoldAt {
            position_ned_m: Vector3::new(here.x, here.y, hold.z),
            yaw_rad,
        };
        Setpoint::Trajectory(TrajectorySetpoint {
            position_ned_m: [None, None, Some(hold.z)],
            velocity_ned_m_s: [
                Some(cos * forward - sin * right),
                Some(sin * forward + cos * right),
                None,
            ],
            acceleration_ned_m_s2: [0.0; 3],
            yaw_rad,
        })
    }

    /// Stabilized on the sticks: a tilt for each (full stick MAX_TILT_RAD), the heading
    /// turned by the yaw stick, and a pilot's slow hand on the throttle holding `down_m`.
    pub(super) fn fly_stabilized_sticks(
        &self,
        sticks: Sticks,
        yaw_rad: f64,
        down_m: f64,
    ) -> Setpoint {
        let hover = match self.config.personality {
            Flavour::Px4 => self.params.get("MPC_THR_HOVER"),
            Flavour::Ardupilot => self.params.get("MOT_THST_HOVER"),
        };
        let roll = sticks.roll * MAX_TILT_RAD;
        let pitch = -sticks.pitch * MAX_TILT_RAD;
        let estimate = self.sim.estimate();
        let below_m = estimate.position_ned_m.z - down_m;
        let sinking_m_s = estimate.velocity_ned_m_s.z;
        let thrust = hover / (roll.cos() * pitch.cos()) + 0.05 * below_m + 0.08 * sinking_m_s;
        Setpoint::Attitude {
            attitude: UnitQuaternion::from_euler_angles(roll, pitch, yaw_rad + 0.5 * sticks.yaw),
            thrust: thrust.clamp(0.05, 0.95),
        }
    }

    /// RC_CHANNELS as the transmitter's sticks stand (`None` without a pilot).
    pub(super) fn rc_channels(&self) -> Option<MavMessage> {
        let script = self.config.faults.pilot;
        if !script.present() {
            return None;
        }
        let sticks = script.sticks(self.sim.time_s());
        // Pitch forward is a low pulse on a transmitter, as PX4 and ArduPilot read it.
        let us = |stick: f64| (CENTRE_US + FULL_US * stick).round() as u16;
        Some(MavMessage::RC_CHANNELS(RC_CHANNELS_DATA {
            time_boot_ms: self.time_boot_ms(),
            chancount: 8,
            chan1_raw: us(sticks.roll),
            chan2_raw: us(-sticks.pitch),
            chan3_raw: us(sticks.throttle),
            chan4_raw: us(sticks.yaw),
            chan5_raw: 1000,
            chan6_raw: 1000,
            chan7_raw: 1000,
            chan8_raw: 1000,
            rssi: 255,
            ..Default::default()
        }))
    }
}
