//! The flight's state machine: each tick it takes the newest sample, the vehicle time and
//! the link's health, asks the controller what to fly and the supervisor whether it may,
//! and says what to do. Ground-station requests retune the chirp and the envelope. Pure:
//! nothing is sent from here.

use std::collections::VecDeque;
use std::sync::Arc;

use crate::config::Config;
use crate::controller::schedule::Phase;
use crate::controller::track::{Pilot, Track};
use crate::controller::trim::TrimGains;
use crate::controller::{Controller, Demand, Excitation, Hold};
use crate::model::query::Query;
use crate::model::{ACTION, STATE};
use crate::policy::targets::{Schedule as TargetSchedule, Targets};
use crate::protocol::Mode;
use crate::replay::Source;
use crate::safety::supervisor::{Cause, Interrupt};
use crate::safety::{Approved, Limits, RateCommand, Supervisor, Verdict};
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
    /// The sticks when the vehicle was handed over (RC_CHANNELS 1 to 4 \[µs]).
    sticks: Option<[u16; 4]>,
    rc_deadband_us: f64,
    /// The world model the supervisor consults, while one is given and its limit is on.
    monitor: Option<Monitor>,
    model_limit: f64,
}

/// The world model's view of the commands: the model, and what was commanded at its last
/// grid periods (the actions it reads beside the current one).
#[derive(Debug, Clone)]
struct Monitor {
    query: Arc<Query>,
    /// Commands at the last grid periods, newest first.
    previous: VecDeque<[f64; ACTION]>,
    next_grid_s: f64,
}

impl Monitor {
    /// The members' disagreement about one grid period from `state` under `command`.
    fn disagreement(&mut self, now_s: f64, state: &[f64; STATE], command: [f64; ACTION]) -> f64 {
        let period = 1.0 / crate::telemetry::GRID_HZ;
        let previous: Vec<[f64; ACTION]> = self.previous.iter().copied().collect();
        let disagreement = self
            .query
            .step(state, &command, &previous, period)
            .disagreement;
        if now_s >= self.next_grid_s {
            self.previous.push_front(command);
            self.previous.truncate(self.query.action_memory());
            self.next_grid_s = now_s + period;
        }
        disagreement
    }
}

impl Flight {
    /// A flight with `settings` (trims drawn with `seed`, toward the speeds least in
    /// `flown_s`) starting at vehicle time `now_s` around `first`'s position and heading,
    /// the transmitter's sticks where `sticks` says.
    pub fn new(
        settings: &Config,
        seed: u64,
        flown_s: [f64; crate::replay::SPEED_BINS_M_S.len()],
        first: &Sample,
        sticks: Option<[u16; 4]>,
        now_s: f64,
    ) -> Self {
        let hold = Hold {
            origin_ned_m: first.state.position_ned_m,
            yaw_rad: first.state.euler_rad.z,
            gains: TrimGains::default(),
        };
        Self {
            supervisor: Supervisor::new(settings.limits(), hold.origin_ned_m),
            controller: Controller::Excitation(Excitation::new(
                crate::controller::schedule::Schedule {
                    flown_s,
                    ..settings.schedule(seed)
                },
                now_s,
                hold,
            )),
            hold,
            sticks,
            rc_deadband_us: settings.flight.rc_deadband_us,
            monitor: None,
            model_limit: settings.limits().max_model_disagreement,
        }
    }

    /// The world model the supervisor consults from the next tick on (a newer snapshot
    /// replaces the last), where `envelope.max_model_disagreement` is on.
    pub fn set_model(&mut self, query: Arc<Query>) {
        if self
            .monitor
            .as_ref()
            .is_some_and(|m| Arc::ptr_eq(&m.query, &query))
        {
            return;
        }
        let previous = self.monitor.take().map(|m| m.previous).unwrap_or_default();
        self.monitor = Some(Monitor {
            query,
            previous,
            next_grid_s: f64::NEG_INFINITY,
        });
    }

    /// Follows the policy's schedule `targets` from `now_s` with `pilot` flying it, in
    /// place of the excitation, from the next tick on.
    pub fn follow(&mut self, targets: Targets, pilot: Pilot, now_s: f64) {
        let schedule =
            TargetSchedule::new(targets, self.hold.origin_ned_m, self.hold.yaw_rad, now_s);
        self.controller = Controller::Track(Track::new(schedule, pilot));
    }

    /// The schedule being followed, if it is.
    pub fn track_mut(&mut self) -> Option<&mut Track> {
        match &mut self.controller {
            Controller::Track(track) => Some(track),
            Controller::Excitation(_) => None,
        }
    }

    /// The setpoint that holds the origin: what streams before the vehicle is taken.
    pub fn hold_origin(&self) -> Approved {
        self.supervisor.hold_origin(self.hold.yaw_rad)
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
            let calm = self.hold.command(&sample.state);
            let verdict = self.check(now_s, sample, link_alive, calm);
            return match verdict {
                // Held where it is: the return walks from there to the origin.
                Verdict::Fly(_) => Decision::Engage(
                    self.supervisor
                        .hold_at(sample.state.position_ned_m, self.hold.yaw_rad),
                ),
                Verdict::HandBack(_) | Verdict::Wait => Decision::Idle,
            };
        }
        let demand = self.controller.demand(now_s, sample);
        let vetted = match &demand {
            Demand::Rates(command)
            | Demand::Hold {
                vetted: command, ..
            }
            | Demand::Velocity {
                vetted: command, ..
            } => *command,
            Demand::Refused { why } => {
                // Nothing the controller has is fit to send: the autopilot takes over.
                let refusal = why.clone();
                return Decision::HandBack(
                    self.supervisor.release(now_s, Cause::Command { refusal }),
                );
            }
        };
        // The autopilot's position controller flies a hold: only our rates are the model's.
        let disagreement = match (&mut self.monitor, &demand) {
            (Some(monitor), Demand::Rates(c)) if self.model_limit > 0.0 => {
                let r = c.rates_rad_s;
                Some(monitor.disagreement(
                    now_s,
                    &sample.state.to_array(),
                    [r.x, r.y, r.z, c.thrust],
                ))
            }
            _ => None,
        };
        self.supervisor.consider_model(disagreement);
        match self.check(now_s, sample, link_alive, vetted) {
            Verdict::Fly(approved) => Decision::Stream(match demand {
                Demand::Rates(_) | Demand::Refused { .. } => approved,
                Demand::Hold { at_ned_m, .. } => {
                    self.supervisor.hold_at(at_ned_m, self.hold.yaw_rad)
                }
                Demand::Velocity {
                    ned_m_s, yaw_rad, ..
                } => self.supervisor.velocity(ned_m_s, yaw_rad),
            }),
            Verdict::HandBack(_) => Decision::HandBack(
                self.interrupts()
                    .last()
                    .expect("a hand-back is counted")
                    .clone(),
            ),
            Verdict::Wait => Decision::Idle,
        }
    }

    fn check(
        &mut self,
        now_s: f64,
        sample: &Sample,
        link_alive: bool,
        command: RateCommand,
    ) -> Verdict {
        self.supervisor
            .check(now_s, Some(sample), link_alive, command)
    }

    /// The vehicle has been taken again at `now_s` after an [`Decision::Engage`].
    pub fn resume(&mut self, now_s: f64) {
        self.controller.restart(now_s);
    }

    /// Takes up retuned `settings` (a ground station's PARAM_SET) from the next tick on.
    pub fn retune(&mut self, settings: &Config) {
        self.controller.retune(settings.chirp());
        self.supervisor.set_limits(settings.limits());
        self.model_limit = settings.limits().max_model_disagreement;
        self.rc_deadband_us = settings.flight.rc_deadband_us;
    }

    /// The ground station took the vehicle back (FC_ENGAGE set to 0): counted like a pilot.
    pub fn release_to_ground(&mut self, now_s: f64) -> Interrupt {
        self.supervisor.release(
            now_s,
            Cause::Pilot {
                what: "the ground station set FC_ENGAGE to 0".to_owned(),
            },
        )
    }

    /// Whether the pilot (or a ground station, or a failsafe) has taken the vehicle: the
    /// autopilot is in `mode` (`offboard` is the mode that flies us), which is neither
    /// ours nor the hand-back's, or a roll, pitch or yaw stick moved past the deadband
    /// from where it was at hand-over. The interrupt is counted; the authorisation is void.
    pub fn taken_over(
        &mut self,
        now_s: f64,
        mode: Option<Mode>,
        offboard: Mode,
        sticks: Option<[u16; 4]>,
    ) -> Option<Interrupt> {
        let expected = if self.engaged() {
            mode.is_some_and(|m| {
                m == offboard || m == Mode::GuidedNoGps && offboard == Mode::Guided
            })
        } else {
            mode == Some(Mode::Hold)
        };
        let what = if expected {
            let moved = match (self.sticks, sticks) {
                (Some(then), Some(now)) => [0, 1, 3]
                    .into_iter()
                    .map(|i| (f64::from(now[i]) - f64::from(then[i])).abs())
                    .fold(0.0, f64::max),
                _ => 0.0,
            };
            (moved > self.rc_deadband_us).then(|| format!("stick moved {moved:.0} us"))
        } else {
            Some(format!(
                "mode switched to {}",
                mode.map_or("unknown", Mode::name)
            ))
        }?;
        Some(self.supervisor.release(now_s, Cause::Pilot { what }))
    }
}

/// While the daemon waits to be handed the vehicle: the hold to stream so that the pilot
/// may switch to Offboard, if the vehicle is ready to be taken (armed, inside the envelope
/// at `limits`, above the minimum height), else `None`.
pub fn standby_hold(
    limits: Limits,
    sample: &Sample,
    now_s: f64,
    link_alive: bool,
) -> Option<Approved> {
    let hold = Hold {
        origin_ned_m: sample.state.position_ned_m,
        yaw_rad: sample.state.euler_rad.z,
        gains: TrimGains::default(),
    };
    let mut probe = Supervisor::new(limits, hold.origin_ned_m);
    match probe.check(now_s, Some(sample), link_alive, hold.command(&sample.state)) {
        Verdict::Fly(_) => Some(probe.hold_origin(hold.yaw_rad)),
        Verdict::HandBack(_) | Verdict::Wait => None,
    }
}

#[cfg(test)]
mod tests;
