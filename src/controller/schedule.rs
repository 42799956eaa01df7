//! The collection schedule: sorties of chirps over randomised trims, and between them the
//! autopilot's position controller bringing the vehicle back to its origin.
//!
//! The paper flies one chirp per trim from a hover at the origin, so its data holds the
//! trims and the accelerations into them, and little else; it names the missing
//! transitions between operating points as the likely reason its models fail on a new
//! trajectory. Here a sortie chains `legs` chirps, each on a trim of its own, so the
//! accelerations, decelerations and turns between trims are flown under excitation too;
//! each trim is the least-flown speed among a few seeded draws that keep the vehicle
//! within reach of the origin (coverage-guided rather than uniform).

use nalgebra::{Vector2, Vector3};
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
    /// Back at the origin means within this distance \[m] and below this speed [m/s].
    pub home_radius_m: f64,
    pub home_speed_m_s: f64,
    /// Time settled at the origin before the next chirp \[s]. Default 1.
    pub settle_s: f64,
    /// Longest a return may take before the next chirp starts anyway \[s]. Default 10.
    pub max_return_s: f64,
    /// Chirps in a sortie, each on its own trim (1: the paper's one per trim). Default 3.
    pub legs: u32,
    /// The envelope's tilt limit \[rad]: the chirp's roll and pitch amplitudes shrink so
    /// that the trim's tilt plus the chirp's swing stays well inside it.
    pub max_tilt_rad: f64,
    /// The envelope's distance limit \[m]: a trim is drawn so that its leg ends within
    /// half of it.
    pub max_distance_m: f64,
    /// The envelope's height band \[m]: a trim is drawn so that its leg ends
    /// [`HEIGHT_MARGIN_M`] inside it.
    pub min_height_m: f64,
    pub max_height_m: f64,
    /// Seconds already flown in each speed bin ([`crate::replay::SPEED_BINS_M_S`]): the
    /// replay's, so that a collection goes where the earlier ones did not.
    pub flown_s: [f64; crate::replay::SPEED_BINS_M_S.len()],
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
            legs: 3,
            max_tilt_rad: 35f64.to_radians(),
            max_distance_m: 25.0,
            min_height_m: 1.5,
            max_height_m: 30.0,
            flown_s: [0.0; crate::replay::SPEED_BINS_M_S.len()],
            seed: 0,
        }
    }
}

/// Where the schedule is.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Phase {
    /// After a sortie's last leg, our velocity hold brings the vehicle to a stop (since):
    /// a deceleration flown gently, recorded, and no step for the autopilot's position
    /// controller, which braked hard enough from a trim to trip the tilt limit itself.
    Brake { since_s: f64 },
    /// Flying back to the origin (since, settled since).
    Return {
        since_s: f64,
        settled_since_s: Option<f64>,
    },
    /// Chirp number `index` on `trim`, started at `start_s`: leg `leg` of its sortie.
    Chirp {
        index: u32,
        leg: u32,
        trim_ned_m_s: Vector3<f64>,
        start_s: f64,
    },
}

/// How far inside the height band a leg must end \[m] (the supervisor's re-engage band is
/// 1 m inside it at the default hysteresis: a leg that ends nearer the floor than that
/// would leave a vehicle that cannot be taken again).
pub const HEIGHT_MARGIN_M: f64 = 2.5;

/// Longest a brake may take \[s].
const BRAKE_S: f64 = 4.0;

/// Candidate trims drawn for each leg; the least-flown speed among those in reach wins.
const CANDIDATES: usize = 8;

/// Seconds flown in each speed bin ([`crate::replay::SPEED_BINS_M_S`]).
#[derive(Debug, Clone, Default)]
struct SpeedTime {
    seconds: [f64; crate::replay::SPEED_BINS_M_S.len()],
    last_s: Option<f64>,
}

impl SpeedTime {
    fn bin(speed_m_s: f64) -> usize {
        crate::replay::SPEED_BINS_M_S
            .iter()
            .rposition(|edge| speed_m_s >= *edge)
            .unwrap_or(0)
    }

    fn add(&mut self, now_s: f64, speed_m_s: f64) {
        if let Some(last) = self.last_s {
            self.seconds[Self::bin(speed_m_s)] += (now_s - last).clamp(0.0, 1.0);
        }
        self.last_s = Some(now_s);
    }

    fn at(&self, speed_m_s: f64) -> f64 {
        self.seconds[Self::bin(speed_m_s)]
    }
}

/// The schedule's state: its phase and the seeded trim draws.
#[derive(Debug, Clone)]
pub struct Scheduler {
    schedule: Schedule,
    phase: Phase,
    chirps: u32,
    rng: ChaCha8Rng,
    flown: SpeedTime,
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
            flown: SpeedTime {
                seconds: schedule.flown_s,
                last_s: None,
            },
        }
    }

    /// The next leg's trim from `offset_ne_m` (where the vehicle is, from the origin): of
    /// [`CANDIDATES`] seeded draws, those whose leg would end within half the distance
    /// limit, and of those the one at the speed flown least so far; where none is in
    /// reach, the one that ends nearest the origin.
    fn next_trim(&mut self, offset_ne_m: Vector2<f64>, height_m: f64) -> Vector3<f64> {
        let s = self.schedule;
        let reach = 0.5 * s.max_distance_m;
        let candidates: Vec<Vector3<f64>> = (0..CANDIDATES)
            .map(|_| s.trims.draw(&mut self.rng))
            .collect();
        let t = s.chirp.duration_s;
        let end = |v: &Vector3<f64>| (offset_ne_m + v.xy() * t).norm();
        let band = (s.min_height_m + HEIGHT_MARGIN_M)..=(s.max_height_m - HEIGHT_MARGIN_M);
        let in_reach = candidates
            .iter()
            .filter(|v| end(v) <= reach && band.contains(&(height_m - v.z * t)));
        in_reach
            .min_by(|a, b| self.flown.at(a.norm()).total_cmp(&self.flown.at(b.norm())))
            .copied()
            .or_else(|| {
                // None in reach: the draw that ends nearest the origin, level.
                let nearest = candidates.iter().min_by(|a, b| end(a).total_cmp(&end(b)))?;
                Some(Vector3::new(nearest.x, nearest.y, 0.0))
            })
            .unwrap_or_else(Vector3::zeros)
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

    /// Advances to `now_s` given where the vehicle is from the origin (north, east), its
    /// height and its speed; returns the phase to fly.
    pub fn update(
        &mut self,
        now_s: f64,
        offset_ne_m: Vector2<f64>,
        height_m: f64,
        speed_m_s: f64,
    ) -> Phase {
        let s = self.schedule;
        let distance_m = offset_ne_m.norm();
        self.flown.add(now_s, speed_m_s);
        self.phase = match self.phase {
            Phase::Chirp {
                start_s,
                leg,
                index,
                ..
            } if now_s - start_s >= s.chirp.duration_s => {
                if leg + 1 < s.legs {
                    self.chirps += 1;
                    Phase::Chirp {
                        index: index + 1,
                        leg: leg + 1,
                        trim_ned_m_s: self.next_trim(offset_ne_m, height_m),
                        start_s: now_s,
                    }
                } else {
                    Phase::Brake { since_s: now_s }
                }
            }
            Phase::Brake { since_s }
                if speed_m_s <= s.home_speed_m_s || now_s - since_s >= BRAKE_S =>
            {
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
                        leg: 0,
                        trim_ned_m_s: self.next_trim(offset_ne_m, height_m),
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

    const NEAR: Vector2<f64> = Vector2::new(0.2, 0.0);

    /// The trims of every leg begun over `seconds` of a vehicle that stays near the origin
    /// at 5 m, with `speed` in each phase.
    fn legs(
        schedule: Schedule,
        seconds: f64,
        speed: impl Fn(&Phase) -> f64,
    ) -> Vec<(u32, Vector3<f64>)> {
        let mut scheduler = Scheduler::new(schedule, 0.0);
        let (mut out, mut t, mut phase) = (Vec::new(), 0.0, scheduler.phase());
        while t < seconds {
            phase = scheduler.update(t, NEAR, 5.0, speed(&phase));
            if let Phase::Chirp {
                leg,
                trim_ned_m_s,
                start_s,
                ..
            } = phase
                && (t - start_s).abs() < 1e-9
            {
                out.push((leg, trim_ned_m_s));
            }
            t += 0.05;
        }
        out
    }

    #[test]
    fn one_leg_sorties_alternate_returns_and_chirps_with_fresh_trims() {
        let one = Schedule {
            legs: 1,
            ..Schedule::default()
        };
        let trims = legs(one, 30.0, |_| 0.1);
        // Each cycle: 1 s settled at home, 2.5 s of chirp, a brake that is done at once.
        assert!(
            (8..=9).contains(&trims.len()),
            "{} chirps in 30 s",
            trims.len()
        );
        assert!(trims.iter().all(|(leg, _)| *leg == 0));
        assert!(
            trims.windows(2).all(|w| w[0].1 != w[1].1),
            "every chirp gets its own trim"
        );
    }

    #[test]
    fn a_sortie_chains_its_legs_then_brakes_before_the_return() {
        let mut scheduler = Scheduler::new(Schedule::default(), 0.0);
        let mut t = 0.0;
        let mut seen = Vec::new();
        while t < 12.0 {
            // Moving at 2 m/s until the brake has run 1 s.
            let speed = match scheduler.phase() {
                Phase::Brake { since_s } if t - since_s >= 1.0 => 0.1,
                Phase::Return { .. } => 0.1,
                _ => 2.0,
            };
            let phase = scheduler.update(t, NEAR, 5.0, speed);
            let name = match phase {
                Phase::Chirp { leg, .. } => format!("leg {leg}"),
                Phase::Brake { .. } => "brake".to_owned(),
                Phase::Return { .. } => "return".to_owned(),
            };
            if seen.last() != Some(&name) {
                seen.push(name);
            }
            t += 0.05;
        }
        assert_eq!(
            seen[..6],
            ["return", "leg 0", "leg 1", "leg 2", "brake", "return"]
        );
    }

    #[test]
    fn a_leg_ends_within_reach_of_the_origin_and_inside_the_height_band() {
        let s = Schedule::default();
        let mut scheduler = Scheduler::new(s, 0.0);
        // Far out east and near the floor: a leg on any trim that goes farther east or
        // lower would end out of reach.
        let at = Vector2::new(0.0, 9.0);
        for _ in 0..50 {
            let trim = scheduler.next_trim(at, 4.5);
            let end = at + trim.xy() * s.chirp.duration_s;
            assert!(end.norm() <= 0.5 * s.max_distance_m, "{trim} ends {end}");
            assert!(4.5 - trim.z * s.chirp.duration_s >= s.min_height_m + HEIGHT_MARGIN_M);
        }
    }

    #[test]
    fn each_leg_takes_the_least_flown_speed_among_its_draws() {
        // A replay that holds an hour at hover: a trim near hover speed is the last one
        // wanted.
        let mut flown_s = [0.0; crate::replay::SPEED_BINS_M_S.len()];
        flown_s[0] = 3600.0;
        let mut scheduler = Scheduler::new(
            Schedule {
                flown_s,
                ..Schedule::default()
            },
            0.0,
        );
        let slow = (0..40)
            .filter(|_| scheduler.next_trim(Vector2::zeros(), 10.0).norm() < 1.0)
            .count();
        assert_eq!(slow, 0, "{slow} of 40 trims flew the hour-long hover again");
    }

    #[test]
    fn a_return_that_never_settles_still_moves_on_after_its_limit() {
        let mut scheduler = Scheduler::new(Schedule::default(), 0.0);
        let far = Vector2::new(10.0, 0.0);
        assert!(matches!(
            scheduler.update(5.0, far, 5.0, 2.0),
            Phase::Return { .. }
        ));
        assert!(matches!(
            scheduler.update(10.0, far, 5.0, 2.0),
            Phase::Chirp { .. }
        ));
    }
}
