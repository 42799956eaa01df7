//! Resampling onto the model grid.

use std::collections::VecDeque;

use nalgebra::{UnitQuaternion, Vector3};

use super::measured::Measured;
use super::observe::{Action, Observation, Rank};
use super::stats::StreamStats;
use crate::dynamics::{EulerState, RigidBodyState, YawUnwrapper};

mod history;
use history::{
    Interpolate, Kind, Lookup, Timed, bracket, hold, insert, mean_held, measured_near, prune,
};

/// The three streams a grid point needs.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Stream {
    /// Attitude and body rates: ATTITUDE_QUATERNION, ATTITUDE or ODOMETRY.
    Attitude,
    /// Position and velocity: LOCAL_POSITION_NED or ODOMETRY.
    Position,
    /// The rates and thrust the autopilot applied: ATTITUDE_TARGET.
    Action,
}

/// One point of the model grid.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Sample {
    /// Vehicle time \[s].
    pub time_s: f64,
    pub state: EulerState,
    /// The action in force at `time_s`.
    pub action: Action,
    /// The mean of the action in force over the grid period that ends at `time_s`: what
    /// the vehicle flew from the grid point before to this one, and so the action of the
    /// transition that ends here (see [`crate::replay::Transition::between`]).
    ///
    /// Setpoints change faster than the grid (PX4's attitude loop at hundreds of hertz,
    /// this daemon's chirps at every tick), so the action in force at the grid point
    /// before is a stale sample of what was flown: a setpoint sent just after a grid
    /// point flies nearly the whole period under it. The mean is what the rates answer.
    pub period_action: Action,
    /// What of `state` was measured near `time_s` rather than interpolated.
    pub measured: Measured,
}

impl Sample {
    /// A sample whose action was in force over the whole period before it, and whose
    /// state was measured at its instant.
    pub fn held(time_s: f64, state: EulerState, action: Action) -> Self {
        Self {
            time_s,
            state,
            action,
            period_action: action,
            measured: Measured::ALL,
        }
    }
}

#[derive(Debug, Clone, Copy, PartialEq)]
pub enum GridPoint {
    Sample(Sample),
    /// No sample at `time_s`: `missing` had nothing close enough on both sides.
    Gap {
        time_s: f64,
        missing: Stream,
    },
    /// The vehicle's clock jumped back (the autopilot rebooted); the grid restarts.
    ClockReset {
        time_s: f64,
    },
}

#[derive(Debug, Clone, Copy)]
struct Position {
    position: Vector3<f64>,
    velocity_ned: Vector3<f64>,
}

/// A clock that goes back more than this is a reboot, not reordering \[s].
const REBOOT_JUMP_S: f64 = 1.0;

/// Turns messages into grid points at `rate_hz` on the vehicle's clock.
#[derive(Debug, Clone)]
pub struct Resampler {
    period_s: f64,
    max_gap_s: f64,
    /// Attitude and body rates apart: logs carry them at their own rates.
    orientation: VecDeque<Timed<UnitQuaternion<f64>>>,
    rates: VecDeque<Timed<Vector3<f64>>>,
    position: VecDeque<Timed<Position>>,
    action: VecDeque<Timed<Action>>,
    /// The last ATTITUDE_TARGET's own stamp, before [`Resampler::action_time`] re-timed it.
    action_stamp_s: Option<f64>,
    /// The last SYSTEM_TIME's time since boot.
    clock_stamp_s: Option<f64>,
    next_s: Option<f64>,
    unwrapper: YawUnwrapper,
    stats: [StreamStats; 3],
    rates_stats: StreamStats,
    /// The best message seen so far for each source.
    ranks: [Rank; 3],
    gaps: u64,
    resets: u64,
}

impl Resampler {
    /// A grid at `rate_hz` (> 0). Samples further apart than three grid periods (at least
    /// 0.2 s) are not interpolated across: the grid gets a gap there.
    pub fn new(rate_hz: f64) -> Self {
        let period_s = 1.0 / rate_hz;
        Self {
            period_s,
            max_gap_s: (3.0 * period_s).max(0.2),
            orientation: VecDeque::new(),
            rates: VecDeque::new(),
            position: VecDeque::new(),
            action: VecDeque::new(),
            action_stamp_s: None,
            clock_stamp_s: None,
            next_s: None,
            unwrapper: YawUnwrapper::default(),
            stats: [StreamStats::default(); 3],
            rates_stats: StreamStats::default(),
            ranks: [Rank::Fallback; 3],
            gaps: 0,
            resets: 0,
        }
    }

    pub fn stats(&self, stream: Stream) -> StreamStats {
        self.stats[stream as usize]
    }

    pub fn gaps(&self) -> u64 {
        self.gaps
    }

    pub fn clock_resets(&self) -> u64 {
        self.resets
    }

    /// Takes one observation; returns the grid points it completed.
    pub fn push(&mut self, observation: Observation) -> Vec<GridPoint> {
        let mut out = Vec::new();
        match observation {
            Observation::Attitude {
                time_s,
                attitude,
                rates_rad_s,
                rank,
            } => {
                self.insert_orientation(time_s, attitude, rank, &mut out);
                self.insert_rates(time_s, rates_rad_s, rank, &mut out);
            }
            Observation::Orientation {
                time_s,
                attitude,
                rank,
            } => self.insert_orientation(time_s, attitude, rank, &mut out),
            Observation::Rates {
                time_s,
                rates_rad_s,
                rank,
            } => self.insert_rates(time_s, rates_rad_s, rank, &mut out),
            Observation::Position {
                time_s,
                position_ned_m,
                velocity_ned_m_s,
                rank,
            } => self.insert_position(
                time_s,
                Position {
                    position: position_ned_m,
                    velocity_ned: velocity_ned_m_s,
                },
                rank,
                &mut out,
            ),
            Observation::Motors { .. } => {}
            Observation::Clock { time_s } => {
                self.check_clock(time_s, self.clock_stamp_s, &mut out);
                self.clock_stamp_s = Some(time_s);
            }
            Observation::Applied { time_s, action } => {
                self.check_clock(time_s, self.action_stamp_s, &mut out);
                self.action_stamp_s = Some(time_s);
                if let Some(t) = self.action_time(time_s) {
                    insert(
                        &mut self.action,
                        &mut self.stats[Stream::Action as usize],
                        t,
                        action,
                    );
                }
            }
        }
        self.emit(&mut out);
        out
    }

    /// When an applied action took effect. PX4 stamps ATTITUDE_TARGET with its *attitude*
    /// setpoint's time, which stands still while rates-only Offboard flies, though the
    /// rates and thrust in it are fresh: a message that does not advance the action clock is
    /// re-timed at the vehicle clock it arrived with (the newest attitude or position), so
    /// the chirps flown that way are not lost. `None` when that clock has not moved on
    /// either (a duplicate).
    fn action_time(&self, t: f64) -> Option<f64> {
        let Some(last) = self.action.back().map(|s| s.t) else {
            return Some(t);
        };
        if t > last {
            return Some(t);
        }
        let arrived = [
            self.orientation.back().map(|s| s.t),
            self.rates.back().map(|s| s.t),
            self.position.back().map(|s| s.t),
        ]
        .into_iter()
        .flatten()
        .fold(f64::NEG_INFINITY, f64::max);
        (arrived > last).then_some(arrived)
    }

    /// The attitude stream's statistics are those of its attitude messages; the rates
    /// (which a log may carry faster) keep their own, unreported.
    fn insert_orientation(
        &mut self,
        t: f64,
        value: UnitQuaternion<f64>,
        rank: Rank,
        out: &mut Vec<GridPoint>,
    ) {
        self.check_clock(t, self.orientation.back().map(|s| s.t), out);
        if rank < self.ranks[Stream::Attitude as usize] {
            return;
        }
        self.ranks[Stream::Attitude as usize] = rank;
        insert(
            &mut self.orientation,
            &mut self.stats[Stream::Attitude as usize],
            t,
            value,
        );
    }

    fn insert_rates(&mut self, t: f64, value: Vector3<f64>, rank: Rank, out: &mut Vec<GridPoint>) {
        self.check_clock(t, self.rates.back().map(|s| s.t), out);
        if rank < self.ranks[Stream::Attitude as usize] {
            return;
        }
        insert(&mut self.rates, &mut self.rates_stats, t, value);
    }

    fn insert_position(&mut self, t: f64, value: Position, rank: Rank, out: &mut Vec<GridPoint>) {
        self.check_clock(t, self.position.back().map(|s| s.t), out);
        if rank < self.ranks[Stream::Position as usize] {
            return;
        }
        self.ranks[Stream::Position as usize] = rank;
        insert(
            &mut self.position,
            &mut self.stats[Stream::Position as usize],
            t,
            value,
        );
    }

    /// A reboot restarts the vehicle clock: drop the history and start a new grid. Judged
    /// by each stream against its own previous stamp (`latest`), which a reboot sends back:
    /// one stream whose stamp stands still behind the others (PX4's ATTITUDE_TARGET in
    /// rates-only Offboard) is not a reboot.
    fn check_clock(&mut self, t: f64, latest: Option<f64>, out: &mut Vec<GridPoint>) {
        if latest.is_some_and(|latest| t < latest - REBOOT_JUMP_S) {
            self.orientation.clear();
            self.rates.clear();
            self.position.clear();
            self.action.clear();
            self.action_stamp_s = None;
            self.clock_stamp_s = None;
            self.next_s = None;
            self.unwrapper = YawUnwrapper::default();
            self.resets += 1;
            self.ranks = [Rank::Fallback; 3];
            out.push(GridPoint::ClockReset { time_s: t });
        }
    }

    /// What a sample at `t` measured: each stream with a message within half a period.
    fn measured_at(&self, t: f64) -> Measured {
        let near = self.period_s / 2.0;
        let mut measured = Measured::ALL;
        let position = measured_near(&self.position, t, near);
        measured.set(Measured::POSITION, position);
        measured.set(Measured::VELOCITY, position);
        measured.set(
            Measured::ATTITUDE,
            measured_near(&self.orientation, t, near),
        );
        measured.set(Measured::RATES, measured_near(&self.rates, t, near));
        measured
    }

    fn latest(&self) -> [Option<f64>; 4] {
        [
            self.orientation.back().map(|s| s.t),
            self.rates.back().map(|s| s.t),
            self.position.back().map(|s| s.t),
            self.action.back().map(|s| s.t),
        ]
    }

    fn emit(&mut self, out: &mut Vec<GridPoint>) {
        let latest = self.latest();
        let Some(clock) = latest.iter().flatten().copied().reduce(f64::max) else {
            return;
        };
        let next = match self.next_s {
            Some(next) => next,
            None => {
                // Start once every source has spoken, on a multiple of the period.
                let Some(start) = latest
                    .iter()
                    .copied()
                    .collect::<Option<Vec<f64>>>()
                    .and_then(|t| t.into_iter().reduce(f64::max))
                else {
                    return;
                };
                (start / self.period_s).ceil() * self.period_s
            }
        };
        let mut t = next;
        loop {
            let orientation = bracket(&self.orientation, t, self.max_gap_s);
            let rates = bracket(&self.rates, t, self.max_gap_s);
            let position = bracket(&self.position, t, self.max_gap_s);
            let action = hold(&self.action, t, self.max_gap_s);
            let sources = [
                Stream::Attitude,
                Stream::Attitude,
                Stream::Position,
                Stream::Action,
            ];
            match (orientation, rates, position, action) {
                (
                    Lookup::Found(q),
                    Lookup::Found(rates),
                    Lookup::Found(position),
                    Lookup::Found(action),
                ) => {
                    let rigid = RigidBodyState {
                        position_ned_m: position.position,
                        velocity_body_m_s: q.inverse_transform_vector(&position.velocity_ned),
                        attitude: *q.quaternion(),
                        rates_body_rad_s: rates,
                    };
                    let state = EulerState::from_rigid_body(&rigid, &mut self.unwrapper);
                    out.push(GridPoint::Sample(Sample {
                        time_s: t,
                        state,
                        action,
                        period_action: mean_held(&self.action, t - self.period_s, t)
                            .unwrap_or(action),
                        measured: self.measured_at(t),
                    }));
                }
                (q, r, p, u) => {
                    let kinds = [q.kind(), r.kind(), p.kind(), u.kind()];
                    // A source that has a hole around t, or one that has gone quiet while the
                    // others carried the clock on, makes a gap; otherwise wait for more data.
                    let missing = kinds.iter().position(|k| *k == Kind::Missing).or_else(|| {
                        (clock - t > self.max_gap_s)
                            .then(|| kinds.iter().position(|k| *k == Kind::NotYet))
                            .flatten()
                    });
                    let Some(index) = missing else { break };
                    out.push(GridPoint::Gap {
                        time_s: t,
                        missing: sources[index],
                    });
                    self.gaps += 1;
                }
            }
            t += self.period_s;
        }
        self.next_s = Some(t);
        let keep_from = t - 2.0 * self.max_gap_s;
        prune(&mut self.orientation, keep_from);
        prune(&mut self.rates, keep_from);
        prune(&mut self.position, keep_from);
        prune(&mut self.action, keep_from);
    }
}

impl Interpolate for UnitQuaternion<f64> {
    fn lerp(&self, other: &Self, s: f64) -> Self {
        self.slerp(other, s)
    }
}

impl Interpolate for Vector3<f64> {
    fn lerp(&self, other: &Self, s: f64) -> Self {
        Vector3::lerp(self, other, s)
    }
}

impl Interpolate for Position {
    fn lerp(&self, other: &Self, s: f64) -> Self {
        Self {
            position: self.position.lerp(&other.position, s),
            velocity_ned: self.velocity_ned.lerp(&other.velocity_ned, s),
        }
    }
}
