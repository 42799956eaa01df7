//! RateCommand producers: each tick they turn (state, time, seed) into a [`Demand`] of body
//! rates and thrust. Pure functions; they never send anything: the safety supervisor
//! decides what reaches the vehicle.

pub mod excitation;
pub mod schedule;
pub mod trim;

use nalgebra::{UnitQuaternion, Vector3};

use crate::dynamics::EulerState;
use crate::replay::Source;
use crate::safety::RateCommand;
use excitation::Chirp;
use schedule::{Phase, Schedule, Scheduler};
use trim::{TrimGains, excite, hold_velocity};

/// What a controller wants flown this tick.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Demand {
    /// Body rates and thrust, flown as they are.
    Rates(RateCommand),
    /// The autopilot's own position controller holds the origin. `vetted` is the command a
    /// velocity hold would give from here: the supervisor checks it in the hold's place.
    HoldOrigin { vetted: RateCommand },
}

/// What produces the setpoints while the daemon has the vehicle: one variant per kind, so
/// the learned policy is one more variant, not new wiring in the flight loop.
#[derive(Debug, Clone)]
pub enum Controller {
    /// The paper's excitation: chirps over randomised trims, a return home between them.
    Excitation(Excitation),
}

impl Controller {
    /// What to fly at `now_s` from `state`.
    pub fn demand(&mut self, now_s: f64, state: &EulerState) -> Demand {
        match self {
            Self::Excitation(excitation) => excitation.demand(now_s, state),
        }
    }

    /// Starts over after the vehicle was handed back and taken again at `now_s`.
    pub fn restart(&mut self, now_s: f64) {
        match self {
            Self::Excitation(excitation) => excitation.scheduler.restart(now_s),
        }
    }

    /// Takes up a retuned chirp (a ground station's PARAM_SET) from the next tick on.
    pub fn retune(&mut self, chirp: Chirp) {
        match self {
            Self::Excitation(excitation) => excitation.chirp = chirp,
        }
    }

    /// Where the collection schedule is, for a controller that follows one.
    pub fn phase(&self) -> Option<Phase> {
        match self {
            Self::Excitation(excitation) => Some(excitation.scheduler.phase()),
        }
    }

    /// Chirps begun so far.
    pub fn chirps_started(&self) -> u32 {
        match self {
            Self::Excitation(excitation) => excitation.scheduler.chirps_started(),
        }
    }

    /// Who flies while this controller's current demand is flown.
    pub fn source(&self) -> Source {
        match self {
            Self::Excitation(excitation) => match excitation.scheduler.phase() {
                Phase::Chirp { .. } => Source::Chirp,
                Phase::Return { .. } => Source::Autopilot,
            },
        }
    }
}

/// Holds the origin at a fixed heading through the autopilot's position controller.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Hold {
    pub origin_ned_m: Vector3<f64>,
    pub yaw_rad: f64,
    pub gains: TrimGains,
}

impl Hold {
    /// The rates and thrust a velocity hold at zero would give from `state`: what the
    /// supervisor vets in the position hold's place.
    pub fn command(&self, state: &EulerState) -> RateCommand {
        hold_velocity(&self.gains, state, &Vector3::zeros(), self.yaw_rad)
    }

    pub fn demand(&self, state: &EulerState) -> Demand {
        Demand::HoldOrigin {
            vetted: self.command(state),
        }
    }
}

/// The collection schedule flown: chirps on trims, and the hold between them.
#[derive(Debug, Clone)]
pub struct Excitation {
    scheduler: Scheduler,
    /// The chirp flown (a ground station may retune its amplitudes in flight).
    chirp: Chirp,
    hold: Hold,
}

impl Excitation {
    /// The schedule from `now_s`, starting with a return to `hold`'s origin.
    pub fn new(schedule: Schedule, now_s: f64, hold: Hold) -> Self {
        Self {
            scheduler: Scheduler::new(schedule, now_s),
            chirp: schedule.chirp,
            hold,
        }
    }

    fn demand(&mut self, now_s: f64, state: &EulerState) -> Demand {
        let e = state.euler_rad;
        let velocity = UnitQuaternion::from_euler_angles(e.x, e.y, e.z) * state.velocity_body_m_s;
        let distance = (state.position_ned_m - self.hold.origin_ned_m).xy().norm();
        match self.scheduler.update(now_s, distance, velocity.norm()) {
            Phase::Chirp {
                trim_ned_m_s,
                start_s,
                ..
            } => Demand::Rates(excite(
                &self.hold.gains,
                &self.chirp,
                state,
                &trim_ned_m_s,
                self.hold.yaw_rad,
                now_s - start_s,
            )),
            Phase::Return { .. } => self.hold.demand(state),
        }
    }
}
