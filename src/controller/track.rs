//! Following the policy's command schedule ([`crate::policy::targets`]): flown by the
//! learned policy (body rates and thrust from its actor), or by the autopilot's own velocity
//! controller (velocity setpoints), the baseline the policy is compared with. Each tick is
//! logged (commanded and flown velocity, commanded rates) for the report.

use std::sync::Arc;

use nalgebra::Vector3;

use super::Demand;
use super::trim::{TrimGains, hold_velocity};
use crate::model::ACTION;
use crate::policy::nets::ActorSnapshot;
use crate::policy::report::Tick;
use crate::policy::targets::Schedule;
use crate::policy::task::{observe, velocity_ned};
use crate::safety::RateCommand;
use crate::telemetry::Sample;

/// Past this (before the tanh, `tanh(3.8) = 0.999`) an output presses its bound.
const SATURATED_RAW: f64 = 3.8;
/// An actor pressing a bound this long [s] is taken off the vehicle: it asks for more
/// than the envelope gives, and what it flies is no longer what it learnt.
const SATURATION_S: f64 = 0.5;

/// Who flies the schedule.
#[derive(Debug, Clone)]
pub enum Pilot {
    /// The learned policy (a snapshot the trainer may replace at any tick).
    Policy(Arc<ActorSnapshot>),
    /// The autopilot's velocity controller.
    Autopilot,
}

#[derive(Debug, Clone)]
pub struct Track {
    schedule: Schedule,
    pilot: Pilot,
    gains: TrimGains,
    /// The actor's previous outputs (what it sees of its last command).
    previous: [f64; ACTION],
    saturated_since: Option<f64>,
    log: Vec<Tick>,
    /// When the next tick is logged (one per grid period).
    next_log_s: f64,
}

impl Track {
    pub fn new(schedule: Schedule, pilot: Pilot) -> Self {
        Self {
            schedule,
            pilot,
            gains: TrimGains::default(),
            previous: [0.0; ACTION],
            saturated_since: None,
            log: Vec::new(),
            next_log_s: f64::NEG_INFINITY,
        }
    }

    pub fn pilot(&self) -> &Pilot {
        &self.pilot
    }

    /// Flies `actor` from the next tick on (newer weights from the trainer).
    pub fn set_actor(&mut self, actor: Arc<ActorSnapshot>) {
        if let Pilot::Policy(flying) = &mut self.pilot {
            *flying = actor;
        }
    }

    /// The ticks flown so far, one per grid period, taken out.
    pub fn take_log(&mut self) -> Vec<Tick> {
        std::mem::take(&mut self.log)
    }

    /// Starts the schedule over at `now_s`.
    pub fn restart(&mut self, now_s: f64) {
        self.schedule.restart(now_s);
        self.previous = [0.0; ACTION];
        self.saturated_since = None;
    }

    /// What to fly at `now_s` from `sample`, logged once a grid period.
    pub fn demand(&mut self, now_s: f64, sample: &Sample) -> Demand {
        let state = &sample.state;
        let (part, command) = self.schedule.command(now_s, &state.position_ned_m);
        if now_s >= self.next_log_s {
            // The grid's cadence from the first log on: counted from each logging tick, a
            // 50 Hz loop logged every third tick (60 ms) and the plot, drawn at the grid's
            // period, ran a sixth short. After a gap (a hand-back), from now.
            let period = 1.0 / crate::telemetry::GRID_HZ;
            self.next_log_s = if now_s - self.next_log_s < period {
                self.next_log_s + period
            } else {
                now_s + period
            };
            self.log.push(Tick {
                time_s: now_s,
                part,
                commanded_m_s: command.velocity_ned_m_s,
                flown_m_s: velocity_ned(state),
                offset_m: (state.position_ned_m - self.schedule.origin_ned_m()).norm(),
                rates_rad_s: sample.action.rates_rad_s,
            });
        }
        let vetted = hold_velocity(
            &self.gains,
            state,
            &command.velocity_ned_m_s,
            command.yaw_rad,
        );
        match &self.pilot {
            Pilot::Autopilot => Demand::Velocity {
                ned_m_s: command.velocity_ned_m_s,
                yaw_rad: command.yaw_rad,
                vetted,
            },
            Pilot::Policy(actor) => {
                let act = actor.act(&observe(state, &command, &self.previous));
                if !act.outputs.iter().all(|v| v.is_finite()) {
                    return Demand::Refused {
                        why: format!("the policy's output is not finite: {:?}", act.outputs),
                    };
                }
                let pressing = act.raw.iter().any(|r| r.abs() > SATURATED_RAW);
                self.saturated_since = pressing.then(|| self.saturated_since.unwrap_or(now_s));
                if let Some(since) = self.saturated_since
                    && now_s - since >= SATURATION_S
                {
                    return Demand::Refused {
                        why: format!(
                            "the policy has pressed its output bounds for {:.1} s: {:?}",
                            now_s - since,
                            act.outputs
                        ),
                    };
                }
                self.previous = act.outputs;
                let [p, q, r, thrust] = actor.scale.command(&act.outputs);
                Demand::Rates(RateCommand {
                    rates_rad_s: Vector3::new(p, q, r),
                    thrust,
                })
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::dynamics::EulerState;
    use crate::telemetry::Action;

    #[test]
    fn a_50_hz_loop_logs_on_the_grid_s_cadence() {
        let targets = crate::policy::PolicyConfig::default().targets();
        let origin = Vector3::new(0.0, 0.0, -5.0);
        let mut track = Track::new(Schedule::new(targets, origin, 0.0, 0.0), Pilot::Autopilot);
        let mut state = [0.0; crate::model::STATE];
        state[2] = -5.0;
        let flown_s = 10.0;
        for k in 0..(flown_s * 50.0) as usize {
            let sample = Sample {
                time_s: k as f64 * 0.02,
                state: EulerState::from_array(&state),
                action: Action {
                    rates_rad_s: Vector3::zeros(),
                    thrust: 0.5,
                },
            };
            track.demand(sample.time_s, &sample);
        }
        // One tick a grid period: the plot draws them at that spacing.
        let logged = track.take_log().len() as f64;
        let expected = flown_s * crate::telemetry::GRID_HZ;
        assert!(
            (logged - expected).abs() <= 1.0,
            "{logged} ticks in {flown_s} s"
        );
    }
}
