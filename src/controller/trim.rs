//! The velocity trim that a chirp rides on: a randomised operating point (seeded, uniform
//! over a box), and a small rate-and-thrust controller that holds it, so the recorded data
//! spans several operating points instead of one hover.

use nalgebra::Vector3;
use rand::RngExt;
use rand_chacha::ChaCha8Rng;

use std::f64::consts::TAU;

use super::excitation::{Axes, Chirp};
use crate::dynamics::{EulerState, STANDARD_GRAVITY_M_S2, wrap_pi};
use crate::safety::RateCommand;

/// The box trims are drawn from: each component uniform in ±limit [m/s], NED. The
/// default reaches 4.9 m/s horizontally, most of the envelope's 6 m/s (the paper's
/// collection stayed near hover, where its models then failed in forward flight).
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct TrimBox {
    /// Default 3.5.
    pub north_m_s: f64,
    /// Default 3.5.
    pub east_m_s: f64,
    /// Default 0.8.
    pub down_m_s: f64,
}

impl Default for TrimBox {
    fn default() -> Self {
        Self {
            north_m_s: 3.5,
            east_m_s: 3.5,
            down_m_s: 0.8,
        }
    }
}

impl TrimBox {
    /// One trim velocity, NED [m/s].
    pub fn draw(&self, rng: &mut ChaCha8Rng) -> Vector3<f64> {
        let mut uniform = |limit: f64| {
            if limit > 0.0 {
                rng.random_range(-limit..=limit)
            } else {
                0.0
            }
        };
        Vector3::new(
            uniform(self.north_m_s),
            uniform(self.east_m_s),
            uniform(self.down_m_s),
        )
    }
}

/// Gains of the trim controller.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TrimGains {
    /// Acceleration per unit velocity error [1/s]. Default 1.5.
    pub velocity_p: f64,
    /// Rate per radian of attitude error [1/s]. Default 4.0 (roll/pitch), 2.0 (yaw).
    pub attitude_p: f64,
    pub yaw_p: f64,
    /// Largest tilt asked for \[rad]. Default 25 deg.
    pub max_tilt_rad: f64,
    /// Largest rate asked for [rad/s]. Default 1.5.
    pub max_rate_rad_s: f64,
    /// Collective that balances the weight level. Default 0.5 (MPC_THR_HOVER).
    pub hover_thrust: f64,
}

impl Default for TrimGains {
    fn default() -> Self {
        Self {
            velocity_p: 1.5,
            attitude_p: 4.0,
            yaw_p: 2.0,
            max_tilt_rad: 25f64.to_radians(),
            max_rate_rad_s: 1.5,
            hover_thrust: 0.5,
        }
    }
}

/// Body rates and thrust that hold `velocity_ned_m_s` at heading `yaw_rad` from `state`.
pub fn hold_velocity(
    gains: &TrimGains,
    state: &EulerState,
    velocity_ned_m_s: &Vector3<f64>,
    yaw_rad: f64,
) -> RateCommand {
    hold(gains, state, velocity_ned_m_s, yaw_rad).0
}

/// [`hold_velocity`], and the roll and pitch it steers to \[rad].
fn hold(
    gains: &TrimGains,
    state: &EulerState,
    velocity_ned_m_s: &Vector3<f64>,
    yaw_rad: f64,
) -> (RateCommand, [f64; 2]) {
    let [roll, pitch, yaw] = [state.euler_rad.x, state.euler_rad.y, state.euler_rad.z];
    let attitude = nalgebra::UnitQuaternion::from_euler_angles(roll, pitch, yaw);
    let velocity = attitude * state.velocity_body_m_s;
    let accel = (velocity_ned_m_s - velocity) * gains.velocity_p;
    let (sin_yaw, cos_yaw) = yaw.sin_cos();
    let forward = accel.x * cos_yaw + accel.y * sin_yaw;
    let right = -accel.x * sin_yaw + accel.y * cos_yaw;
    let tilt = gains.max_tilt_rad;
    let pitch_sp = (-forward / STANDARD_GRAVITY_M_S2).atan().clamp(-tilt, tilt);
    let roll_sp = (right / STANDARD_GRAVITY_M_S2).atan().clamp(-tilt, tilt);
    let limit = gains.max_rate_rad_s;
    let rates = Vector3::new(
        gains.attitude_p * (roll_sp - roll),
        gains.attitude_p * (pitch_sp - pitch),
        gains.yaw_p * wrap_pi(yaw_rad - yaw),
    )
    .map(|r| r.clamp(-limit, limit));
    let level = (roll.cos() * pitch.cos()).max(0.5);
    let thrust =
        gains.hover_thrust * (STANDARD_GRAVITY_M_S2 - accel.z) / STANDARD_GRAVITY_M_S2 / level;
    (
        RateCommand {
            rates_rad_s: rates,
            thrust: thrust.clamp(0.0, 1.0),
        },
        [roll_sp, pitch_sp],
    )
}

/// Share of the envelope's tilt that the trim's tilt and a chirp's swing may use together.
const TILT_BUDGET: f64 = 0.75;

/// A chirp flown on a trim.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Leg<'a> {
    pub chirp: &'a Chirp,
    pub axes: Axes,
    pub trim_ned_m_s: Vector3<f64>,
    pub yaw_rad: f64,
    /// The envelope's tilt limit \[rad].
    pub max_tilt_rad: f64,
}

/// The excitation command `t_s` seconds into `leg`: the trim hold plus the chirp on the
/// rate axes. Roll and pitch get at most the amplitude whose swing (`a / (2 pi f)` at the
/// lowest frequency in play) fits in what the trim's tilt leaves of `TILT_BUDGET` of
/// the envelope's: a chirp's slow start on a steep trim was what tripped the tilt limit
/// (an hour of collection: 79 interrupts, every one of them tilt).
pub fn excite(gains: &TrimGains, leg: &Leg<'_>, state: &EulerState, t_s: f64) -> RateCommand {
    let (hold, tilt_sp) = hold(gains, state, &leg.trim_ned_m_s, leg.yaw_rad);
    let budget = TILT_BUDGET * leg.max_tilt_rad;
    let limit: [f64; 3] = std::array::from_fn(|axis| match axis {
        2 => f64::INFINITY,
        _ => {
            let swing = (budget - tilt_sp[axis].abs()).max(0.0);
            TAU * leg.chirp.lowest_hz(leg.axes, axis, t_s) * swing
        }
    });
    RateCommand {
        rates_rad_s: hold.rates_rad_s + Vector3::from(leg.chirp.rates_on(leg.axes, t_s, limit)),
        thrust: hold.thrust,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::dynamics::YawUnwrapper;
    use crate::sim::control::Setpoint;
    use crate::sim::{Sim, SimConfig, Start};
    use rand::SeedableRng;

    /// Flies `seconds` of rate commands from `command(state, t)` at 50 Hz.
    fn fly(
        sim: &mut Sim,
        seconds: f64,
        mut command: impl FnMut(&EulerState, f64) -> RateCommand,
    ) -> Vec<EulerState> {
        let mut unwrapper = YawUnwrapper::default();
        let mut states = Vec::new();
        let start = sim.time_s();
        while sim.time_s() - start < seconds {
            let state = EulerState::from_rigid_body(sim.truth(), &mut unwrapper);
            let c = command(&state, sim.time_s() - start);
            sim.set_setpoint(Setpoint::Rates {
                rates_rad_s: c.rates_rad_s,
                thrust: c.thrust,
            })
            .unwrap();
            sim.run_for(0.02).unwrap();
            states.push(state);
        }
        states
    }

    #[test]
    fn holds_a_trim_velocity_through_rate_commands() {
        let mut sim = Sim::new(SimConfig {
            start: Start::Hovering { altitude_m: 20.0 },
            seed: 2,
            ..Default::default()
        })
        .unwrap();
        let trim = Vector3::new(1.5, -1.0, 0.0);
        let states = fly(&mut sim, 8.0, |s, _| {
            hold_velocity(&TrimGains::default(), s, &trim, 0.0)
        });
        let last = states.last().unwrap();
        let q = nalgebra::UnitQuaternion::from_euler_angles(
            last.euler_rad.x,
            last.euler_rad.y,
            last.euler_rad.z,
        );
        let velocity = q * last.velocity_body_m_s;
        assert!(
            (velocity - trim).norm() < 0.25,
            "velocity {velocity} against trim {trim}"
        );
        assert!(last.euler_rad.z.abs() < 0.05, "heading held");
    }

    #[test]
    fn a_chirp_on_the_trim_excites_the_rates_and_the_vehicle_stays_up() {
        let mut sim = Sim::new(SimConfig {
            start: Start::Hovering { altitude_m: 20.0 },
            seed: 3,
            ..Default::default()
        })
        .unwrap();
        let chirp = Chirp::default();
        let leg = Leg {
            chirp: &chirp,
            axes: Axes::One(0),
            trim_ned_m_s: Vector3::new(1.0, 0.0, 0.0),
            yaw_rad: 0.0,
            max_tilt_rad: 35f64.to_radians(),
        };
        let states = fly(&mut sim, chirp.duration_s, |s, t| {
            excite(&TrimGains::default(), &leg, s, t)
        });
        let roll_rate_peak = states
            .iter()
            .fold(0.0f64, |m, s| m.max(s.rates_body_rad_s.x.abs()));
        assert!(
            roll_rate_peak > 0.3,
            "the chirp shows in the roll rate: {roll_rate_peak}"
        );
        let altitude_change =
            (states.last().unwrap().position_ned_m.z - states[0].position_ned_m.z).abs();
        assert!(altitude_change < 1.0, "altitude moved {altitude_change} m");
    }

    #[test]
    fn a_steep_trim_leaves_the_chirp_only_the_swing_the_tilt_budget_allows() {
        let chirp = Chirp::default();
        let level = EulerState {
            position_ned_m: Vector3::new(0.0, 0.0, -5.0),
            velocity_body_m_s: Vector3::zeros(),
            euler_rad: Vector3::zeros(),
            rates_body_rad_s: Vector3::zeros(),
        };
        let leg = |trim: Vector3<f64>| Leg {
            chirp: &chirp,
            axes: Axes::One(0),
            trim_ned_m_s: trim,
            yaw_rad: 0.0,
            max_tilt_rad: 35f64.to_radians(),
        };
        let gains = TrimGains::default();
        // Peak roll rate added over the slow start (0.5 Hz) of the sweep.
        let peak = |trim: Vector3<f64>| {
            let hold = hold_velocity(&gains, &level, &trim, 0.0);
            (0..100)
                .map(|k| {
                    let t = 0.3 + 0.005 * f64::from(k);
                    (excite(&gains, &leg(trim), &level, t).rates_rad_s.x - hold.rates_rad_s.x).abs()
                })
                .fold(0.0, f64::max)
        };
        // At hover the whole 0.6 rad/s; steering 25 deg of roll to reach 8 m/s east, the
        // 26 deg budget leaves 1.25 deg of swing: by 0.8 s the sweep is at 0.88 Hz, so
        // 2 pi 0.88 Hz x 0.022 rad = 0.12 rad/s at most.
        let level_peak = peak(Vector3::zeros());
        assert!(level_peak > 0.5, "at hover: {level_peak}");
        let steep = peak(Vector3::new(0.0, 8.0, 0.0));
        assert!(steep < 0.13, "on the steep trim: {steep}");
    }

    #[test]
    fn trims_are_seeded_and_stay_inside_the_box() {
        let trims = |seed| {
            let mut rng = ChaCha8Rng::seed_from_u64(seed);
            (0..50)
                .map(|_| TrimBox::default().draw(&mut rng))
                .collect::<Vec<_>>()
        };
        let a = trims(1);
        assert_eq!(a, trims(1));
        assert_ne!(a, trims(2));
        assert!(
            a.iter()
                .all(|v| v.x.abs() <= 3.5 && v.y.abs() <= 3.5 && v.z.abs() <= 0.8)
        );
        assert!(
            a.iter().any(|v| v.x > 1.75) && a.iter().any(|v| v.x < -1.75),
            "spans the box"
        );
    }
}
