//! RateCommand producers: each tick they turn (state, time, seed) into a [`Demand`] of body
//! rates and thrust. Pure functions; they never send anything: the safety supervisor
//! decides what reaches the vehicle.

pub mod excitation;
pub mod schedule;
pub mod track;
pub mod trim;

use nalgebra::{UnitQuaternion, Vector3};

use crate::dynamics::EulerState;
use crate::replay::Source;
use crate::safety::RateCommand;
use crate::telemetry::Sample;
use excitation::Axes;
use excitation::Chirp;
use schedule::{Phase, Schedule, Scheduler};
use trim::{Leg, TrimGains, excite, hold_velocity};

/// What a controller wants flown this tick.
#[derive(Debug, Clone, PartialEq)]
pub enum Demand {
    /// Body rates and thrust, flown as they are.
    Rates(RateCommand),
    /// The autopilot's own position controller holds a point on the way to the origin.
    /// `vetted` is the command a velocity hold would give from here: the supervisor
    /// checks it in the hold's place.
    Hold {
        at_ned_m: Vector3<f64>,
        vetted: RateCommand,
    },
    /// The autopilot's own velocity controller flies this velocity and heading; `vetted`
    /// as for a hold.
    Velocity {
        ned_m_s: Vector3<f64>,
        yaw_rad: f64,
        vetted: RateCommand,
    },
    /// The controller has nothing fit to fly (a policy whose output is not finite or
    /// presses its bounds): the supervisor hands the vehicle back, counting `why`.
    Refused { why: String },
}

/// How fast the point a return holds moves toward the origin [m/s]. A position setpoint
/// metres away is a step the autopilot's position controller answers at full tilt (PX4
/// flies an offboard position-only setpoint without its trajectory smoothing); a point
/// that walks there asks it for a gentle return.
pub const RETURN_SPEED_M_S: f64 = 2.5;

/// What produces the setpoints while the daemon has the vehicle: one variant per kind, so
/// the learned policy is one more variant, not new wiring in the flight loop.
// One per flight; boxing buys nothing.
#[allow(clippy::large_enum_variant)]
#[derive(Debug, Clone)]
pub enum Controller {
    /// The paper's excitation: chirps over randomised trims, a return home between them.
    Excitation(Excitation),
    /// The policy's command schedule, flown by the policy or the autopilot.
    Track(track::Track),
}

impl Controller {
    /// What to fly at `now_s` from `sample`.
    pub fn demand(&mut self, now_s: f64, sample: &Sample) -> Demand {
        match self {
            Self::Excitation(excitation) => excitation.demand(now_s, &sample.state),
            Self::Track(track) => track.demand(now_s, sample),
        }
    }

    /// Starts over after the vehicle was handed back and taken again at `now_s`.
    pub fn restart(&mut self, now_s: f64) {
        match self {
            Self::Excitation(excitation) => {
                excitation.return_from = None;
                excitation.scheduler.restart(now_s);
            }
            Self::Track(track) => track.restart(now_s),
        }
    }

    /// Takes up a retuned chirp (a ground station's PARAM_SET) from the next tick on.
    pub fn retune(&mut self, chirp: Chirp) {
        match self {
            Self::Excitation(excitation) => excitation.chirp = chirp,
            Self::Track(_) => {}
        }
    }

    /// Where the collection schedule is, for a controller that follows one.
    pub fn phase(&self) -> Option<Phase> {
        match self {
            Self::Excitation(excitation) => Some(excitation.scheduler.phase()),
            Self::Track(_) => None,
        }
    }

    /// Chirps begun so far.
    pub fn chirps_started(&self) -> u32 {
        match self {
            Self::Excitation(excitation) => excitation.scheduler.chirps_started(),
            Self::Track(_) => 0,
        }
    }

    /// Who flies while this controller's current demand is flown.
    pub fn source(&self) -> Source {
        match self {
            Self::Excitation(excitation) => match excitation.scheduler.phase() {
                Phase::Chirp { .. } | Phase::Brake { .. } => Source::Chirp,
                Phase::Return { .. } => Source::Autopilot,
            },
            Self::Track(track) => match track.pilot() {
                track::Pilot::Policy(_) => Source::Policy,
                track::Pilot::Autopilot => Source::Autopilot,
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

    /// Hold `at_ned_m` (the origin, or a point on the way there).
    pub fn demand(&self, state: &EulerState, at_ned_m: Vector3<f64>) -> Demand {
        Demand::Hold {
            at_ned_m,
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
    /// Where and when the current return began.
    return_from: Option<(f64, Vector3<f64>)>,
}

impl Excitation {
    /// The schedule from `now_s`, starting with a return to `hold`'s origin.
    pub fn new(schedule: Schedule, now_s: f64, hold: Hold) -> Self {
        Self {
            scheduler: Scheduler::new(schedule, now_s),
            chirp: schedule.chirp,
            hold,
            return_from: None,
        }
    }

    /// The point a return holds at `now_s`: walking from where it began to the origin at
    /// [`RETURN_SPEED_M_S`].
    fn return_point(&mut self, now_s: f64, position_ned_m: Vector3<f64>) -> Vector3<f64> {
        let (since_s, from) = *self.return_from.get_or_insert((now_s, position_ned_m));
        let way = self.hold.origin_ned_m - from;
        let share = (RETURN_SPEED_M_S * (now_s - since_s) / way.norm().max(1e-9)).min(1.0);
        from + way * share
    }

    fn demand(&mut self, now_s: f64, state: &EulerState) -> Demand {
        let e = state.euler_rad;
        let velocity = UnitQuaternion::from_euler_angles(e.x, e.y, e.z) * state.velocity_body_m_s;
        let offset = (state.position_ned_m - self.hold.origin_ned_m).xy();
        let height = -state.position_ned_m.z;
        let phase = self
            .scheduler
            .update(now_s, offset, height, velocity.norm());
        if !matches!(phase, Phase::Return { .. }) {
            self.return_from = None;
        }
        match phase {
            Phase::Chirp {
                index,
                trim_ned_m_s,
                start_s,
                ..
            } => {
                let leg = Leg {
                    chirp: &self.chirp,
                    axes: Axes::of_chirp(index),
                    trim_ned_m_s,
                    yaw_rad: self.hold.yaw_rad,
                    max_tilt_rad: self.scheduler.schedule().max_tilt_rad,
                };
                Demand::Rates(excite(&self.hold.gains, &leg, state, now_s - start_s))
            }
            Phase::Brake { .. } => Demand::Rates(hold_velocity(
                &self.hold.gains,
                state,
                &Vector3::zeros(),
                self.hold.yaw_rad,
            )),
            Phase::Return { .. } => {
                let at = self.return_point(now_s, state.position_ned_m);
                self.hold.demand(state, at)
            }
        }
    }
}
