//! The paper's collection schedule: chirps over randomised trims, and between them the
//! autopilot's position controller bringing the vehicle back to its origin.

use nalgebra::Vector3;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

use super::excitation::Chirp;
use super::trim::TrimBox;

/// Settings of a collection.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct Schedule {
    pub chirp: Chirp,
    pub trims: TrimBox,
    /// Back at the origin means within this distance [m] and below this speed [m/s].
    pub home_radius_m: f64,
    pub home_speed_m_s: f64,
    /// Time settled at the origin before the next chirp [s]. Default 1.
    pub settle_s: f64,
    /// Longest a return may take before the next chirp starts anyway [s]. Default 10.
    pub max_return_s: f64,
    pub seed: u64,
}

impl Default for Schedule {
    fn default() -> Self {
        Self {
            chirp: Chirp::default(),
            trims: TrimBox::default(),
            home_radius_m: 1.0,
            home_speed_m_s: 0.5,
            settle_s: 1.0,
            max_return_s: 10.0,
            seed: 0,
        }
    }
}

/// Where the schedule is.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Phase {
    /// Flying back to the origin (since, settled since).
    Return {
        since_s: f64,
        settled_since_s: Option<f64>,
    },
    /// Chirp number `index` on `trim`, started at `start_s`.
    Chirp {
        index: u32,
        trim_ned_m_s: Vector3<f64>,
        start_s: f64,
    },
}

/// The schedule's state: its phase and the seeded trim draws.
#[derive(Debug, Clone)]
pub struct Scheduler {
    schedule: Schedule,
    phase: Phase,
    chirps: u32,
    rng: ChaCha8Rng,
}

impl Scheduler {
    pub fn new(schedule: Schedule, now_s: f64) -> Self {
        Self {
            schedule,
            phase: Phase::Return {
                since_s: now_s,
                settled_since_s: None,
            },
            chirps: 0,
            rng: ChaCha8Rng::seed_from_u64(schedule.seed),
        }
    }

    pub fn phase(&self) -> Phase {
        self.phase
    }

    pub fn chirps_started(&self) -> u32 {
        self.chirps
    }

    pub fn schedule(&self) -> &Schedule {
        &self.schedule
    }

    /// Starts over with a return (after a fallback).
    pub fn restart(&mut self, now_s: f64) {
        self.phase = Phase::Return {
            since_s: now_s,
            settled_since_s: None,
        };
    }

    /// Advances to `now_s` given the distance from the origin and the speed; returns the
    /// phase to fly.
    pub fn update(&mut self, now_s: f64, distance_m: f64, speed_m_s: f64) -> Phase {
        let s = self.schedule;
        self.phase = match self.phase {
            Phase::Chirp { start_s, .. } if now_s - start_s >= s.chirp.duration_s => {
                Phase::Return {
                    since_s: now_s,
                    settled_since_s: None,
                }
            }
            Phase::Return {
                since_s,
                settled_since_s,
            } => {
                let home = distance_m <= s.home_radius_m && speed_m_s <= s.home_speed_m_s;
                let settled = if home {
                    Some(settled_since_s.unwrap_or(now_s))
                } else {
                    None
                };
                let ready = settled.is_some_and(|t| now_s - t >= s.settle_s)
                    || now_s - since_s >= s.max_return_s;
                if ready {
                    self.chirps += 1;
                    Phase::Chirp {
                        index: self.chirps - 1,
                        trim_ned_m_s: s.trims.draw(&mut self.rng),
                        start_s: now_s,
                    }
                } else {
                    Phase::Return {
                        since_s,
                        settled_since_s: settled,
                    }
                }
            }
            chirp => chirp,
        };
        self.phase
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn alternates_returns_and_chirps_with_fresh_trims() {
        let mut scheduler = Scheduler::new(Schedule::default(), 0.0);
        let mut trims = Vec::new();
        let mut t = 0.0;
        while t < 30.0 {
            if let Phase::Chirp {
                trim_ned_m_s,
                start_s,
                ..
            } = scheduler.update(t, 0.2, 0.1)
                && (t - start_s).abs() < 1e-9
            {
                trims.push(trim_ned_m_s);
            }
            t += 0.05;
        }
        // Each cycle: 1 s settled at home, 2.5 s of chirp.
        assert!(
            (8..=9).contains(&trims.len()),
            "{} chirps in 30 s",
            trims.len()
        );
        assert!(
            trims.windows(2).all(|w| w[0] != w[1]),
            "every chirp gets its own trim"
        );
    }

    #[test]
    fn a_return_that_never_settles_still_moves_on_after_its_limit() {
        let mut scheduler = Scheduler::new(Schedule::default(), 0.0);
        assert!(matches!(
            scheduler.update(5.0, 10.0, 2.0),
            Phase::Return { .. }
        ));
        assert!(matches!(
            scheduler.update(10.0, 10.0, 2.0),
            Phase::Chirp { .. }
        ));
    }
}
