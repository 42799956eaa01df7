//! The flight's state machine: each tick it takes the newest sample, the vehicle time and
//! the link's health, asks the controller what to fly and the supervisor whether it may,
//! and says what to do. Ground-station requests retune the chirp and the envelope. Pure:
//! nothing is sent from here.

use mavlink::dialects::common::MavMessage;
use nalgebra::Vector3;

use super::ground::{Answer, OwnParams};
use crate::config::Config;
use crate::controller::schedule::Phase;
use crate::controller::trim::TrimGains;
use crate::controller::{Controller, Demand, Excitation, Hold};
use crate::replay::Source;
use crate::safety::supervisor::Interrupt;
use crate::safety::{Approved, Supervisor, Verdict};
use crate::telemetry::Sample;

/// What to do this tick.
#[derive(Debug, Clone, PartialEq)]
pub enum Decision {
    /// Keep streaming this setpoint.
    Stream(Approved),
    /// Give the vehicle back to the autopilot now: this tick's interrupt.
    HandBack(Interrupt),
    /// Calm again: stream this, take the vehicle (offboard), then [`Flight::resume`].
    Engage(Approved),
    /// The autopilot has the vehicle; nothing to do.
    Idle,
}

/// One flight around the origin where it started.
#[derive(Debug, Clone)]
pub struct Flight {
    supervisor: Supervisor,
    controller: Controller,
    hold: Hold,
    /// The settings in force, as the ground station has tuned them.
    params: OwnParams,
}

impl Flight {
    /// A flight with `settings` (trims drawn with `seed`) starting at vehicle time `now_s`
    /// around `first`'s position and heading.
    pub fn new(settings: &Config, seed: u64, first: &Sample, now_s: f64) -> Self {
        let hold = Hold {
            origin_ned_m: first.state.position_ned_m,
            yaw_rad: first.state.euler_rad.z,
            gains: TrimGains::default(),
        };
        Self {
            supervisor: Supervisor::new(settings.limits(), hold.origin_ned_m),
            controller: Controller::Excitation(Excitation::new(
                settings.schedule(seed),
                now_s,
                hold,
            )),
            hold,
            params: OwnParams::new(settings),
        }
    }

    /// The setpoint that holds the origin: what streams before the vehicle is taken.
    pub fn hold_origin(&self) -> Approved {
        self.supervisor.hold_origin(self.hold.yaw_rad)
    }

    pub fn origin_ned_m(&self) -> Vector3<f64> {
        self.hold.origin_ned_m
    }

    pub fn engaged(&self) -> bool {
        self.supervisor.engaged()
    }

    /// Who flies the vehicle now, as the replay records it.
    pub fn source(&self) -> Source {
        if self.engaged() {
            self.controller.source()
        } else {
            Source::Autopilot
        }
    }

    pub fn phase(&self) -> Option<Phase> {
        self.controller.phase()
    }

    pub fn chirps_started(&self) -> u32 {
        self.controller.chirps_started()
    }

    pub fn interrupts(&self) -> &[Interrupt] {
        self.supervisor.interrupts()
    }

    /// One tick at vehicle time `now_s` with the newest `sample`.
    pub fn step(&mut self, now_s: f64, sample: &Sample, link_alive: bool) -> Decision {
        if !self.engaged() {
            let calm = self.hold.demand(&sample.state);
            let verdict = self.check(now_s, sample, link_alive, calm);
            self.params.set_engaged(self.engaged());
            return match verdict {
                Verdict::Fly(_) => Decision::Engage(self.hold_origin()),
                Verdict::HandBack(_) | Verdict::Wait => Decision::Idle,
            };
        }
        let demand = self.controller.demand(now_s, &sample.state);
        let decision = match self.check(now_s, sample, link_alive, demand) {
            Verdict::Fly(approved) => Decision::Stream(match demand {
                Demand::Rates(_) => approved,
                Demand::HoldOrigin { .. } => self.hold_origin(),
            }),
            Verdict::HandBack(_) => Decision::HandBack(
                self.interrupts()
                    .last()
                    .expect("a hand-back is counted")
                    .clone(),
            ),
            Verdict::Wait => Decision::Idle,
        };
        self.params.set_engaged(self.engaged());
        decision
    }

    fn check(&mut self, now_s: f64, sample: &Sample, link_alive: bool, demand: Demand) -> Verdict {
        let command = match demand {
            Demand::Rates(command) | Demand::HoldOrigin { vetted: command } => command,
        };
        self.supervisor
            .check(now_s, Some(sample), link_alive, command)
    }

    /// The vehicle has been taken again at `now_s` after an [`Decision::Engage`].
    pub fn resume(&mut self, now_s: f64) {
        self.controller.restart(now_s);
    }

    /// Answers a ground station's parameter request from `system`; a set that changes a
    /// value retunes the chirp and the envelope at once.
    pub fn answer(&mut self, system: u8, request: &MavMessage) -> Answer {
        let allowed = self
            .params
            .settings()
            .link
            .ground_system_ids
            .contains(&system);
        let answer = self
            .params
            .answer(request, allowed.then_some(()).ok_or(system));
        if answer.changed {
            let settings = self.params.settings();
            self.controller.retune(settings.chirp());
            self.supervisor.set_limits(settings.limits());
        }
        answer
    }
}
