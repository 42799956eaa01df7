//! Who has the vehicle: the rules by which the daemon stands by, is handed the vehicle and
//! lets it go, and who flies the command schedule once it has it ([`schedule`]). Pure: the
//! flight loop tells it what the autopilot reports, and does what it answers.
//!
//! Only a switch *into* Offboard (GUIDED) hands the vehicle over: one found there that
//! nobody handed over (left by a daemon that died) is not taken, and under the pilot's
//! rules it gets no setpoints at all, so that the autopilot's own offboard-loss failsafe
//! takes it. After a take-back the daemon stays silent for a quiet period.

use crate::autopilot::Mode;
use crate::config::Engage;

/// What the autopilot reports while the daemon stands by.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Standing {
    /// Vehicle time \[s].
    pub now_s: f64,
    pub armed: bool,
    /// In Offboard (PX4) or GUIDED (ArduPilot).
    pub in_offboard: bool,
    /// The ground station asked for the vehicle (`FC_ENGAGE` 1).
    pub requested: bool,
}

/// What to do this tick while standing by.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Standby<H> {
    /// Stream nothing.
    Silent,
    /// Stream `H`, the hold that lets the pilot switch to Offboard.
    Hold(H),
    /// Stream `H` and take the vehicle: `by_pilot` when the pilot switched into Offboard
    /// (the autopilot is there already), else the daemon switches it itself.
    Take { hold: H, by_pilot: bool },
}

/// The engagement rules' memory.
#[derive(Debug, Clone, PartialEq)]
pub struct Engagement {
    engage: Engage,
    /// The vehicle has been seen outside Offboard since the last release.
    seen_outside_offboard: bool,
    /// No hold is streamed before this vehicle time \[s].
    quiet_until_s: f64,
}

impl Engagement {
    pub fn new(engage: Engage) -> Self {
        Self {
            engage,
            seen_outside_offboard: false,
            quiet_until_s: f64::NEG_INFINITY,
        }
    }

    /// One tick of standing by. `hold` is the hold the vehicle could be taken with
    /// ([`super::machine::standby_hold`]: `None` unless it is inside the envelope); it is
    /// asked for only where one may be streamed.
    pub fn stand_by<H>(&mut self, at: Standing, hold: impl FnOnce() -> Option<H>) -> Standby<H> {
        self.seen_outside_offboard |= !at.in_offboard;
        let by_pilot = at.in_offboard && self.seen_outside_offboard;
        let orphaned = at.in_offboard && !self.seen_outside_offboard;
        let may_stream = !(orphaned && self.engage == Engage::Pilot);
        let Some(hold) = (at.armed && may_stream && at.now_s >= self.quiet_until_s)
            .then(hold)
            .flatten()
        else {
            return Standby::Silent;
        };
        let handed = match self.engage {
            Engage::Auto => true,
            Engage::Pilot => by_pilot || at.requested,
        };
        match handed {
            true => Standby::Take { hold, by_pilot },
            false => Standby::Hold(hold),
        }
    }

    /// The pilot or the ground station took the vehicle back at `now_s`: stand by, silent
    /// for `quiet_s`, for a switch into Offboard anew. Returns the mode to switch the
    /// autopilot to if it still follows the daemon (`still_ours`), so that it is not left
    /// in Offboard without setpoints: Hold when the ground station asked, Position when
    /// a stick moved.
    pub fn released(
        &mut self,
        now_s: f64,
        quiet_s: f64,
        still_ours: bool,
        by_ground: bool,
    ) -> Option<Mode> {
        self.seen_outside_offboard = false;
        self.quiet_until_s = now_s + quiet_s;
        still_ours.then_some(if by_ground {
            Mode::Hold
        } else {
            Mode::Position
        })
    }
}

/// Who may fly the command schedule ([`crate::flight::options::PilotFeed`]), with the
/// policy's newest actor that is due, if any.
#[derive(Debug, Clone, PartialEq)]
pub enum Offer<A> {
    Autopilot,
    Policy(Option<A>),
}

/// What the flight does with the schedule this tick.
#[derive(Debug, Clone, PartialEq)]
pub enum Schedule<A> {
    /// Nothing changes.
    Keep,
    /// The autopilot's velocity controller takes the schedule.
    Autopilot,
    /// The policy takes over from the excitation with this actor.
    Policy(A),
    /// The policy flying the schedule goes on with this newer actor.
    Swap(A),
}

/// The schedule's hand-over rules: the autopilot's velocity controller takes it at once;
/// the policy takes over only between sorties (while the excitation returns home), since
/// cutting into a chirp would fly a command the excitation did not plan for; with a
/// `settled_start`, either waits until the vehicle has settled at home. Once a policy
/// flies, each newer actor that falls due is swapped in.
pub fn schedule<A>(
    phase: Option<crate::controller::schedule::Phase>,
    tracking: bool,
    settled_start: bool,
    offer: Offer<A>,
) -> Schedule<A> {
    use crate::controller::schedule::Phase;
    let returning = matches!(phase, Some(Phase::Return { .. }));
    let settled = matches!(
        phase,
        Some(Phase::Return {
            settled_since_s: Some(_),
            ..
        })
    );
    if settled_start && !settled && !tracking {
        return Schedule::Keep;
    }
    match (offer, tracking) {
        (Offer::Autopilot, false) => Schedule::Autopilot,
        (Offer::Policy(Some(actor)), false) if returning => Schedule::Policy(actor),
        (Offer::Policy(Some(actor)), true) => Schedule::Swap(actor),
        _ => Schedule::Keep,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn at(now_s: f64, in_offboard: bool) -> Standing {
        Standing {
            now_s,
            armed: true,
            in_offboard,
            requested: false,
        }
    }

    const HOLD: Option<&str> = Some("hold");

    #[test]
    fn only_a_switch_into_offboard_hands_the_vehicle_over() {
        let mut rules = Engagement::new(Engage::Pilot);
        assert_eq!(
            rules.stand_by(at(0.0, false), || HOLD),
            Standby::Hold("hold")
        );
        assert_eq!(
            rules.stand_by(at(0.1, true), || HOLD),
            Standby::Take {
                hold: "hold",
                by_pilot: true
            }
        );
    }

    #[test]
    fn a_vehicle_found_in_offboard_is_neither_taken_nor_streamed_to() {
        let mut rules = Engagement::new(Engage::Pilot);
        for k in 0..100 {
            let asked = std::cell::Cell::new(false);
            let answer = rules.stand_by(at(f64::from(k) * 0.1, true), || {
                asked.set(true);
                HOLD
            });
            assert_eq!(answer, Standby::Silent, "tick {k}");
            assert!(!asked.get(), "tick {k}: a hold was asked for");
        }
        // Once the pilot has it out of Offboard, a switch back in counts.
        rules.stand_by(at(10.0, false), || HOLD);
        assert!(matches!(
            rules.stand_by(at(10.1, true), || HOLD),
            Standby::Take { by_pilot: true, .. }
        ));
    }

    #[test]
    fn the_ground_station_hands_the_vehicle_over_and_the_daemon_switches_it() {
        let mut rules = Engagement::new(Engage::Pilot);
        let requested = Standing {
            requested: true,
            ..at(0.0, false)
        };
        assert_eq!(
            rules.stand_by(requested, || HOLD),
            Standby::Take {
                hold: "hold",
                by_pilot: false
            }
        );
    }

    #[test]
    fn nothing_is_streamed_to_a_disarmed_vehicle_or_one_outside_the_envelope() {
        let mut rules = Engagement::new(Engage::Auto);
        let disarmed = Standing {
            armed: false,
            ..at(0.0, false)
        };
        assert_eq!(rules.stand_by(disarmed, || HOLD), Standby::Silent);
        assert_eq!(
            rules.stand_by(at(0.1, false), || None::<&str>),
            Standby::Silent
        );
        // Auto takes a vehicle that can be held, in Offboard or not.
        assert!(matches!(
            rules.stand_by(at(0.2, true), || HOLD),
            Standby::Take { .. }
        ));
    }

    #[test]
    fn after_a_take_back_it_is_silent_for_the_quiet_period_and_needs_a_new_switch() {
        let mut rules = Engagement::new(Engage::Pilot);
        rules.stand_by(at(0.0, false), || HOLD);
        assert!(matches!(
            rules.stand_by(at(1.0, true), || HOLD),
            Standby::Take { .. }
        ));
        // Taken back by a stick while the autopilot is still in Offboard: it is switched
        // to Position, and no hold goes out for the quiet period.
        assert_eq!(rules.released(5.0, 3.0, true, false), Some(Mode::Position));
        for k in 0..30 {
            let now = 5.0 + f64::from(k) * 0.1;
            assert_eq!(
                rules.stand_by(at(now, false), || HOLD),
                Standby::Silent,
                "{now}"
            );
        }
        assert_eq!(
            rules.stand_by(at(8.0, false), || HOLD),
            Standby::Hold("hold")
        );
        assert!(matches!(
            rules.stand_by(at(8.1, true), || HOLD),
            Standby::Take { by_pilot: true, .. }
        ));
        // Released where the autopilot stayed in Offboard (the switch to Position
        // refused): past the quiet period it is still not taken, never switched into anew.
        rules.released(10.0, 3.0, true, false);
        assert_eq!(rules.stand_by(at(13.5, true), || HOLD), Standby::Silent);
    }

    #[test]
    fn a_take_back_by_the_ground_station_holds_and_a_mode_switch_needs_nothing() {
        let mut rules = Engagement::new(Engage::Pilot);
        assert_eq!(rules.released(0.0, 3.0, true, true), Some(Mode::Hold));
        assert_eq!(rules.released(0.0, 3.0, false, false), None);
    }

    use crate::controller::schedule::Phase;

    fn returning(settled: bool) -> Option<Phase> {
        Some(Phase::Return {
            since_s: 0.0,
            settled_since_s: settled.then_some(1.0),
        })
    }

    const CHIRPING: Option<Phase> = Some(Phase::Chirp {
        index: 0,
        leg: 0,
        trim_ned_m_s: nalgebra::Vector3::new(0.0, 0.0, 0.0),
        start_s: 0.0,
    });

    #[test]
    fn the_policy_takes_over_only_between_sorties_and_newer_actors_are_swapped_in() {
        let offer = |a: Option<u32>| Offer::Policy(a);
        assert_eq!(
            schedule(CHIRPING, false, false, offer(Some(1))),
            Schedule::Keep
        );
        let brake = Some(Phase::Brake { since_s: 0.0 });
        assert_eq!(
            schedule(brake, false, false, offer(Some(1))),
            Schedule::Keep
        );
        assert_eq!(
            schedule(returning(false), false, false, offer(None)),
            Schedule::Keep
        );
        assert_eq!(
            schedule(returning(false), false, false, offer(Some(1))),
            Schedule::Policy(1)
        );
        // Flying the schedule, wherever the excitation would be: the newer actor, or none.
        assert_eq!(
            schedule(CHIRPING, true, false, offer(Some(2))),
            Schedule::Swap(2)
        );
        assert_eq!(schedule(CHIRPING, true, false, offer(None)), Schedule::Keep);
    }

    #[test]
    fn the_autopilot_takes_the_schedule_at_once_or_once_settled() {
        assert_eq!(
            schedule(CHIRPING, false, false, Offer::<u32>::Autopilot),
            Schedule::Autopilot
        );
        assert_eq!(
            schedule(CHIRPING, true, false, Offer::<u32>::Autopilot),
            Schedule::Keep
        );
        assert_eq!(
            schedule(returning(false), false, true, Offer::<u32>::Autopilot),
            Schedule::Keep
        );
        assert_eq!(
            schedule(returning(true), false, true, Offer::<u32>::Autopilot),
            Schedule::Autopilot
        );
        assert_eq!(
            schedule(returning(false), false, true, Offer::Policy(Some(1))),
            Schedule::Keep
        );
        assert_eq!(
            schedule(returning(true), false, true, Offer::Policy(Some(1))),
            Schedule::Policy(1)
        );
    }
}
