//! The command schedule the policy flies, and the autopilot's velocity controller beside it
//! for comparison: hover at the origin, the hover -> forward transition, then random
//! velocity steps that keep the vehicle inside the envelope. Pure: (time, position) in,
//! command out, the steps drawn from a seed.

use nalgebra::{Vector2, Vector3};
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;

use super::task::Command;

/// Gain of the pull toward the origin [1/s] that the hover and the steps' vertical command
/// carry (a position loop outside the velocity task, as an autopilot's position P is).
const HOME_GAIN_PER_S: f64 = 1.0;
/// Fastest the hover's pull commands [m/s].
const HOVER_MAX_M_S: f64 = 1.0;
/// How fast the commanded velocity may change [m/s^2] (about 14 degrees of tilt), as an
/// autopilot's setpoint smoothing limits it: a step to 5 m/s had the autopilot's own
/// velocity controller tilt past the envelope's 35 degrees (measured on the SITL: three
/// tilt hand-backs in 0.75 s), and a step from 5 m/s forward to 3 m/s back pitched it past
/// the envelope's body rate.
const COMMAND_ACCEL_M_S2: f64 = 2.5;
/// How much of a step's velocity points home: the further out, the more.
const STEP_HOME_GAIN_PER_S: f64 = 0.25;

/// The schedule's parts, which the report keeps apart.
#[derive(
    Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, serde::Serialize, serde::Deserialize,
)]
#[serde(rename_all = "lowercase")]
pub enum Part {
    Hover,
    Transition,
    Steps,
}

impl Part {
    pub const ALL: [Self; 3] = [Self::Hover, Self::Transition, Self::Steps];

    pub fn name(self) -> &'static str {
        match self {
            Self::Hover => "hover",
            Self::Transition => "transition",
            Self::Steps => "steps",
        }
    }
}

/// The schedule's shape (`[policy]`'s `hover_s` .. `step_speed_m_s`).
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Targets {
    pub hover_s: f64,
    pub forward_speed_m_s: f64,
    pub forward_s: f64,
    pub steps: u32,
    pub step_s: f64,
    pub step_speed_m_s: f64,
    pub seed: u64,
    /// How the policy's pilot takes out its steady velocity offset
    /// ([`crate::controller::track`]'s offset hold): gain [1/s] and bound [m/s].
    pub offset_gain_per_s: f64,
    pub offset_max_m_s: f64,
}

impl Targets {
    /// One pass of the schedule \[s].
    pub fn duration_s(&self) -> f64 {
        self.hover_s + self.forward_s + f64::from(self.steps) * self.step_s
    }

    /// The part at `t` seconds into a pass.
    pub fn part_at(&self, t: f64) -> Part {
        if t < self.hover_s {
            Part::Hover
        } else if t < self.hover_s + self.forward_s {
            Part::Transition
        } else {
            Part::Steps
        }
    }
}

/// The schedule flown from a start time around an origin and a heading; passes repeat.
#[derive(Debug, Clone)]
pub struct Schedule {
    targets: Targets,
    origin_ned_m: Vector3<f64>,
    yaw_rad: f64,
    start_s: f64,
    /// The step being flown: (pass, index) and its horizontal velocity.
    step: Option<((u64, u32), Vector2<f64>)>,
    /// The last command and when it was given: the next moves from it at most
    /// [`COMMAND_ACCEL_M_S2`].
    last: Option<(f64, Vector3<f64>)>,
}

impl Schedule {
    pub fn new(targets: Targets, origin_ned_m: Vector3<f64>, yaw_rad: f64, start_s: f64) -> Self {
        Self {
            targets,
            origin_ned_m,
            yaw_rad,
            start_s,
            step: None,
            last: None,
        }
    }

    pub fn targets(&self) -> &Targets {
        &self.targets
    }

    /// Where the hover holds.
    pub fn origin_ned_m(&self) -> Vector3<f64> {
        self.origin_ned_m
    }

    /// Starts the schedule over at `now_s` (after a hand-back and recovery).
    pub fn restart(&mut self, now_s: f64) {
        self.start_s = now_s;
        self.step = None;
        self.last = None;
    }

    /// What to fly at `now_s` from `position_ned_m`, and which part of the schedule it is.
    pub fn command(&mut self, now_s: f64, position_ned_m: &Vector3<f64>) -> (Part, Command) {
        let pass_s = self.targets.duration_s().max(1e-3);
        let since = (now_s - self.start_s).max(0.0);
        let pass = (since / pass_s).floor();
        let t = since - pass * pass_s;
        let home = self.origin_ned_m - position_ned_m;
        let climb = (HOME_GAIN_PER_S * home.z).clamp(-HOVER_MAX_M_S, HOVER_MAX_M_S);
        let part = self.targets.part_at(t);
        let horizontal = match part {
            Part::Hover => {
                let pull = home.xy() * HOME_GAIN_PER_S;
                pull * (HOVER_MAX_M_S / pull.norm().max(HOVER_MAX_M_S))
            }
            Part::Transition => {
                Vector2::new(self.yaw_rad.cos(), self.yaw_rad.sin())
                    * self.targets.forward_speed_m_s
            }
            Part::Steps => {
                let index = ((t - self.targets.hover_s - self.targets.forward_s)
                    / self.targets.step_s.max(1e-3))
                .floor() as u32;
                let key = (pass as u64, index);
                match self.step {
                    Some((at, v)) if at == key => v,
                    _ => {
                        let v = self.draw_step(key, &home.xy());
                        self.step = Some((key, v));
                        v
                    }
                }
            }
        };
        let wanted = Vector3::new(horizontal.x, horizontal.y, climb);
        let velocity = match self.last {
            Some((then, last)) => {
                let change = wanted - last;
                let most = COMMAND_ACCEL_M_S2 * (now_s - then).max(0.0);
                last + change * (most / change.norm().max(most).max(1e-12))
            }
            None => wanted,
        };
        self.last = Some((now_s, velocity));
        (
            part,
            Command {
                velocity_ned_m_s: velocity,
                yaw_rad: self.yaw_rad,
            },
        )
    }

    /// A step's velocity: a random direction and speed, bent toward the origin the further
    /// out the vehicle is, never faster than `step_speed_m_s`.
    fn draw_step(&self, (pass, index): (u64, u32), home: &Vector2<f64>) -> Vector2<f64> {
        let mut rng = ChaCha8Rng::seed_from_u64(self.targets.seed);
        rng.set_stream(pass << 32 | u64::from(index));
        let angle = rng.random_range(0.0..std::f64::consts::TAU);
        let speed = self.targets.step_speed_m_s * rng.random_range(0.3..1.0);
        let v = Vector2::new(angle.cos(), angle.sin()) * speed
            + home * (STEP_HOME_GAIN_PER_S * home.norm().max(1.0));
        v * (self.targets.step_speed_m_s / v.norm().max(self.targets.step_speed_m_s))
    }
}

/// A command for an imagined rollout from a state at heading `yaw_rad`: what the schedule
/// asks for, drawn at random (a hover's slow pull a quarter of the time, the forward
/// transition's speed a quarter, a step the rest), at any heading, held over the rollout.
pub fn imagined_command(targets: &Targets, yaw_rad: f64, rng: &mut ChaCha8Rng) -> Command {
    let kind = rng.random_range(0.0..1.0);
    let direction = rng.random_range(0.0..std::f64::consts::TAU);
    // Any heading, not only the schedule's (it never turns): the critic values only what
    // imagination visits, and the actor's gradient runs through it. With headings within
    // 0.2 rad of the start's, the critic valued a vehicle turned 150 degrees off above a
    // level hover, and the actor learnt to yaw there at 2.8 rad/s (measured on the main
    // job's replay: flown, it turned about the moment it took over and held the heading
    // 150 degrees off for the whole schedule; the hover's RMS rate command was 1 rad/s).
    let yaw_rad = yaw_rad + rng.random_range(-std::f64::consts::PI..std::f64::consts::PI);
    let speed = if kind < 0.25 {
        rng.random_range(0.0..HOVER_MAX_M_S)
    } else if kind < 0.5 {
        targets.forward_speed_m_s * rng.random_range(0.5..1.0)
    } else {
        targets.step_speed_m_s * rng.random_range(0.0..1.0)
    };
    let direction = if (0.25..0.5).contains(&kind) {
        yaw_rad + rng.random_range(-0.3..0.3)
    } else {
        direction
    };
    Command {
        velocity_ned_m_s: Vector3::new(
            speed * direction.cos(),
            speed * direction.sin(),
            rng.random_range(-HOVER_MAX_M_S..HOVER_MAX_M_S) * 0.5,
        ),
        yaw_rad,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn targets() -> Targets {
        crate::policy::PolicyConfig::default().targets()
    }

    #[test]
    fn the_schedule_hovers_then_flies_forward_then_steps() {
        let t = targets();
        let mut schedule = Schedule::new(t, Vector3::new(0.0, 0.0, -5.0), 0.5, 100.0);
        let (part, hover) = schedule.command(101.0, &Vector3::new(0.2, 0.0, -5.0));
        assert_eq!(part, Part::Hover);
        assert!(
            (hover.velocity_ned_m_s.x + 0.2).abs() < 1e-12,
            "pulled home"
        );
        // From a still hover the transition ramps at 2.5 m/s^2.
        let still = Vector3::new(0.0, 0.0, -5.0);
        schedule.command(100.0 + t.hover_s - 0.01, &still);
        let mut forward = None;
        for k in 0..=100 {
            forward = Some(schedule.command(100.0 + t.hover_s + 0.01 * f64::from(k), &still));
        }
        let (part, forward) = forward.unwrap();
        assert_eq!(part, Part::Transition);
        assert!(
            (forward.velocity_ned_m_s.norm() - 2.5).abs() < 0.03,
            "{forward:?}"
        );
        let (_, forward) = schedule.command(100.0 + t.hover_s + 3.0, &still);
        let v = forward.velocity_ned_m_s;
        assert!((v.xy().norm() - 5.0).abs() < 1e-12 && (v.y / v.x - 0.5f64.tan()).abs() < 1e-9);
        // A step, once the command has slewed to it: never faster than the steps' speed,
        // heading home from 15 m out, held within the step.
        let out = Vector3::new(15.0, 0.0, -5.0);
        let at = 100.0 + t.hover_s + t.forward_s + 0.5;
        let (part, _) = schedule.command(at, &out);
        assert_eq!(part, Part::Steps);
        let (_, step) = schedule.command(at + 3.0, &out);
        let v = step.velocity_ned_m_s.xy();
        assert!(v.norm() <= t.step_speed_m_s + 1e-9);
        assert!(v.x < 0.0, "15 m out, a step heads home: {v:?}");
        let held = schedule.command(at + 3.4, &out).1.velocity_ned_m_s.xy();
        assert!((held - v).norm() < 1e-9, "held within the step");
        // The same seed draws the same steps.
        let mut again = Schedule::new(t, Vector3::new(0.0, 0.0, -5.0), 0.5, 100.0);
        again.command(at, &out);
        let repeat = again.command(at + 3.0, &out).1.velocity_ned_m_s;
        assert!((repeat - step.velocity_ned_m_s).norm() < 1e-9);
    }

    #[test]
    fn imagined_commands_turn_anywhere() {
        let t = targets();
        let mut rng = ChaCha8Rng::seed_from_u64(7);
        let commands: Vec<Command> = (0..2000)
            .map(|_| imagined_command(&t, 1.0, &mut rng))
            .collect();
        // Headings from the whole circle around the start's: a critic trained only near
        // the schedule's heading is wrong elsewhere, and the actor follows its gradient.
        let mut quarters = [0usize; 4];
        for c in &commands {
            let off = (c.yaw_rad - 1.0).rem_euclid(std::f64::consts::TAU);
            quarters[(off / std::f64::consts::FRAC_PI_2) as usize % 4] += 1;
        }
        assert!(quarters.iter().all(|&n| n > 400), "{quarters:?}");
    }
}
