//! Following the policy's command schedule ([`crate::policy::targets`]): flown by the
//! learned policy (body rates and thrust from its actor), or by the autopilot's own velocity
//! controller (velocity setpoints), the baseline the policy is compared with. Each tick is
//! logged (commanded and flown velocity, commanded rates) for the report.
//!
//! The policy flies inside an integral loop ([`OffsetHold`]): what it is asked to fly is the
//! schedule's command plus its own integrated steady error, so a bias of the world model it
//! learnt in does not become a steady offset on the vehicle.

use std::sync::Arc;

use nalgebra::Vector3;

use super::Demand;
use super::trim::{TrimGains, hold_velocity};
use crate::dynamics::wrap_pi;
use crate::model::ACTION;
use crate::policy::nets::ActorSnapshot;
use crate::policy::report::Tick;
use crate::policy::targets::Schedule;
use crate::policy::task::{Command, observe, velocity_ned};
use crate::safety::RateCommand;
use crate::telemetry::Sample;

/// Past this (before the tanh, `tanh(3.8) = 0.999`) an output presses its bound.
const SATURATED_RAW: f64 = 3.8;
/// An actor pressing a bound this long \[s] is taken off the vehicle: it asks for more
/// than the envelope gives, and what it flies is no longer what it learnt.
const SATURATION_S: f64 = 0.5;

/// Past this rate of change [m/s^2] the command is slewing (a step, the transition's ramp:
/// 2.5 m/s^2) and the offset hold stops integrating: the lag behind a ramp is not an offset,
/// and integrated it overshoots the ramp's end, past the envelope's speed.
/// Below the ramp's rate, above what the hover's pull toward the origin changes by.
const SLEWING_M_S2: f64 = 2.0;

/// Integral action around the policy: the steady velocity error, integrated at
/// `gain_per_s` while the command holds still, bounded by `max_m_s`, is added to what the
/// actor is asked to fly.
#[derive(Debug, Clone, PartialEq)]
pub struct OffsetHold {
    gain_per_s: f64,
    max_m_s: f64,
    /// What is added to the command [m/s, NED].
    offset: Vector3<f64>,
    /// The last tick's time and command.
    last: Option<(f64, Vector3<f64>)>,
}

impl OffsetHold {
    pub fn new(gain_per_s: f64, max_m_s: f64) -> Self {
        Self {
            gain_per_s,
            max_m_s,
            offset: Vector3::zeros(),
            last: None,
        }
    }

    /// What to ask the actor to fly at `now_s` for `commanded` while it flies `flown`.
    pub fn command(
        &mut self,
        now_s: f64,
        commanded: &Vector3<f64>,
        flown: &Vector3<f64>,
    ) -> Vector3<f64> {
        if let Some((then, last)) = self.last {
            // A gap (a stalled loop) integrates no more than a tick's worth.
            let dt = (now_s - then).clamp(0.0, 0.1);
            let slewing = (commanded - last).norm() > SLEWING_M_S2 * dt;
            if dt > 0.0 && !slewing {
                self.offset += (commanded - flown) * (self.gain_per_s * dt);
                self.offset *= self.max_m_s / self.offset.norm().max(self.max_m_s);
            }
        }
        self.last = Some((now_s, *commanded));
        commanded + self.offset
    }

    /// Forgets the offset (after a hand-back, the schedule starts over).
    pub fn reset(&mut self) {
        self.offset = Vector3::zeros();
        self.last = None;
    }
}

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
    offset: OffsetHold,
    log: Vec<Tick>,
    /// When the next tick is logged (one per grid period).
    next_log_s: f64,
}

impl Track {
    pub fn new(schedule: Schedule, pilot: Pilot) -> Self {
        let targets = schedule.targets();
        let offset = OffsetHold::new(targets.offset_gain_per_s, targets.offset_max_m_s);
        Self {
            offset,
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
        self.offset.reset();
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
                heading_error_rad: wrap_pi(state.euler_rad.z - command.yaw_rad),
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
                let asked = Command {
                    velocity_ned_m_s: self.offset.command(
                        now_s,
                        &command.velocity_ned_m_s,
                        &velocity_ned(state),
                    ),
                    ..command
                };
                let act = actor.act(&observe(state, &asked, &self.previous));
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

    /// Flies `hold` for `seconds` at 50 Hz on a vehicle that lags what it is asked (a first
    /// order, 0.3 s) and falls `bias` short of it, the command `commanded(t)`: the last
    /// velocity flown and the offset added then.
    fn fly_biased(
        hold: &mut OffsetHold,
        bias: Vector3<f64>,
        seconds: f64,
        commanded: impl Fn(f64) -> Vector3<f64>,
    ) -> (Vector3<f64>, Vector3<f64>) {
        let mut flown = Vector3::zeros();
        let mut offset = Vector3::zeros();
        for k in 0..(seconds * 50.0) as usize {
            let t = k as f64 * 0.02;
            let wanted = commanded(t);
            let asked = hold.command(t, &wanted, &flown);
            offset = asked - wanted;
            flown += (asked - bias - flown) * (0.02 / 0.3);
        }
        (flown, offset)
    }

    #[test]
    fn the_offset_hold_takes_out_a_steady_offset_within_its_bound() {
        let bias = Vector3::new(0.0, 0.5, -0.3);
        let still = |_| Vector3::new(1.0, 0.0, 0.0);
        let (flown, offset) = fly_biased(&mut OffsetHold::new(0.5, 1.0), bias, 20.0, still);
        assert!((flown - still(0.0)).norm() < 0.02, "flew {flown:?}");
        assert!((offset - bias).norm() < 0.02, "added {offset:?}");
        // Off, the bias stays.
        let (flown, _) = fly_biased(&mut OffsetHold::new(0.0, 1.0), bias, 20.0, still);
        assert!((flown - still(0.0) + bias).norm() < 1e-6, "flew {flown:?}");
        // A bias past the bound is taken out as far as the bound.
        let (_, offset) = fly_biased(&mut OffsetHold::new(0.5, 0.4), bias, 20.0, still);
        assert!((offset.norm() - 0.4).abs() < 1e-9, "added {offset:?}");
    }

    #[test]
    fn the_offset_hold_does_not_integrate_the_lag_behind_a_ramp() {
        // The transition's ramp, 2.5 m/s^2 to 5 m/s: the vehicle lags it by 0.75 m/s, which
        // an integrator would carry past the ramp's end.
        let ramp = |t: f64| Vector3::new((2.5 * t).min(5.0), 0.0, 0.0);
        let mut hold = OffsetHold::new(0.5, 1.0);
        let (_, offset) = fly_biased(&mut hold, Vector3::zeros(), 1.9, ramp);
        assert_eq!(offset, Vector3::zeros());
        hold.reset();
        assert_eq!(hold.command(0.0, &ramp(0.0), &Vector3::zeros()), ramp(0.0));
    }

    #[test]
    fn a_50_hz_loop_logs_on_the_grid_s_cadence() {
        let targets = crate::policy::PolicyConfig::default().targets();
        let origin = Vector3::new(0.0, 0.0, -5.0);
        let mut track = Track::new(Schedule::new(targets, origin, 0.0, 0.0), Pilot::Autopilot);
        let mut state = [0.0; crate::model::STATE];
        state[2] = -5.0;
        let flown_s = 10.0;
        for k in 0..(flown_s * 50.0) as usize {
            let sample = Sample::held(
                k as f64 * 0.02,
                EulerState::from_array(&state),
                Action {
                    rates_rad_s: Vector3::zeros(),
                    thrust: 0.5,
                },
            );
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
