//! The nominal model re-estimated in flight at every grid step, and a change of the
//! vehicle detected from it.
//!
//! Each group of the nominal model is tracked by recursive least squares on the same
//! regressors the batch identification fits ([`super::identify`]'s rows): the thrust per
//! unit command (with the identified drag along D held), linear and quadratic drag on F
//! and R, and each body rate's response to its setpoint. Each forgets at its own memory:
//! the thrust in a second (a payload or a failing motor changes it at once), the rates in
//! two, drag in ten (it needs speed to be seen). Estimates stay in the range physics
//! allows (the identification's bounds). With the configured mass held, what a payload
//! changes is the thrust per command: the acceleration a command gives is what is
//! identifiable.
//!
//! Change detection is a two-sided CUSUM on each watched parameter's departure from its
//! reference (the thrust's relative, the rate offsets' in rad/s): the estimate once it
//! has warmed up, and again once it has settled after each change it reports.

mod detect;
mod motors;
mod refit;
mod rls;

pub use detect::{Change, SETTLE_S, Watched};
pub use motors::MOTOR_MEMORY_S;
pub use refit::refit;

use super::identify::prior::{HOVER_THRUST, Prior, RATE_GAIN, RATE_TIME_CONSTANT_S};
use super::identify::rows::Row;
use super::nominal::Nominal;
use crate::dynamics::STANDARD_GRAVITY_M_S2;
use crate::replay::Transition;
use detect::Phase;
use rls::Rls;

/// How long each group remembers \[s].
pub const THRUST_MEMORY_S: f64 = 0.5;
pub const RATE_MEMORY_S: f64 = 2.0;
pub const DRAG_MEMORY_S: f64 = 10.0;
/// The steady force on F and R forgets in a second: a change of the wind is felt at once.
pub const OFFSET_MEMORY_S: f64 = 1.0;
/// One standard deviation of a row's force noise per kg \[N/kg]: the central difference
/// of a 0.02 m/s velocity noise over 0.1 s.
const FORCE_NOISE_PER_KG: f64 = 0.3;
/// The steady force's prior width and its bound, per kg \[N/kg]: the bound is the
/// force a tilt of 17 degrees holds against.
const OFFSET_WIDTH_PER_KG: f64 = 1.0;
const OFFSET_BOUND_PER_KG: f64 = 3.0;
/// The bound of a rate's offset from its setpoint \[rad/s].
const RATE_OFFSET_BOUND_RAD_S: f64 = 1.0;
/// One standard deviation of a row's rate step noise \[rad/s].
const RATE_NOISE_RAD_S: f64 = 0.02;

/// What the online identification estimates now.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Estimate {
    /// Body-up force per unit of thrust command at the configured mass \[N].
    pub thrust_n: f64,
    /// Linear and quadratic drag on F and R (D's is the checkpoint's).
    pub drag_linear_n_s_m: [f64; 2],
    pub drag_quadratic_n_s2_m2: [f64; 2],
    /// The steady force on F and R that the drag of the ground velocity leaves out \[N]:
    /// the air's own motion, mostly.
    pub force_offset_n: [f64; 2],
    /// The rate each loop settles at beside its setpoint \[rad/s].
    pub rate_offset_rad_s: [f64; 3],
    /// Each body rate's first-order time constant \[s], gain, and the share of it that
    /// acts through the setpoint a period before.
    pub rate_time_constant_s: [f64; 3],
    pub rate_gain: [f64; 3],
    pub rate_lag_share: [f64; 3],
    /// Each motor's output over the four's mean (NaN where the vehicle sends none).
    pub motor_share: [f64; 4],
}

/// The vehicle after a change, as estimated once the estimate has settled
/// ([`SETTLE_S`] after the alarm): what the trainers adopt.
#[derive(Debug, Clone, PartialEq)]
pub struct NewVehicle {
    /// Vehicle time of the change \[s]: what was recorded from here on is the new
    /// vehicle's.
    pub since_s: f64,
    /// [`OnlineIdentifier::vehicle`] then.
    pub nominal: Nominal,
}

/// The online identification and its change detector, fed one transition at a time.
#[derive(Debug, Clone)]
pub struct OnlineIdentifier {
    mass_kg: f64,
    /// Along D, the drag the thrust's regression holds (the checkpoint's).
    drag_d: [f64; 2],
    thrust: Rls<1>,
    drag: [Rls<2>; 2],
    /// The steady force on F and R: what the drag leaves of the force, remembered for
    /// [`OFFSET_MEMORY_S`] (the drag learns from what the offset leaves, over
    /// [`DRAG_MEMORY_S`], so a steady cruise is shared between them, and its prediction
    /// is right either way).
    offset: [Rls<1>; 2],
    /// Per axis `w' - w = a sp + b sp_before - s w + c`.
    rates: [Rls<4>; 3],
    motors: motors::MotorShares,
    /// The motor outputs of the next transition's period, until it comes.
    outputs: Option<[f64; 4]>,
    /// The newest three transitions, oldest first: a row needs a neighbour each side.
    recent: Vec<Transition>,
    phase: Option<Phase>,
    rows: u64,
    /// The nominal model it started from: what it does not estimate comes from there.
    start: Nominal,
}

/// The share of the way to its setpoint a rate goes in `period_s`.
fn settle(time_constant_s: f64, period_s: f64) -> f64 {
    1.0 - (-period_s / time_constant_s).exp()
}

impl OnlineIdentifier {
    /// Starting from the checkpoint's `nominal`, for a vehicle of `mass_kg` flown on a
    /// grid of `period_s`.
    pub fn new(nominal: &Nominal, mass_kg: f64, period_s: f64) -> Self {
        let prior = Prior::new(mass_kg, nominal.hover_thrust);
        let force_noise = FORCE_NOISE_PER_KG * mass_kg;
        let thrust = prior.thrust();
        let (linear, quadratic) = (prior.drag_linear(), prior.drag_quadratic());
        let drag = std::array::from_fn(|axis| {
            Rls::new(
                [
                    nominal.drag_linear_n_s_m[axis],
                    nominal.drag_quadratic_n_s2_m2[axis],
                ],
                [linear.width, quadratic.width],
                force_noise,
            )
        });
        let rates = std::array::from_fn(|axis| {
            let tau = nominal.rate_time_constant_s[axis];
            let (tau, gain, lag) = if tau.is_finite() && nominal.rate_gain[axis] > 0.0 {
                let gain = nominal.rate_gain[axis];
                (tau, gain, nominal.rate_lag_gain[axis] / gain)
            } else {
                (
                    prior.rate_time_constant_s(axis),
                    1.0,
                    prior.rate_lag_share(),
                )
            };
            let s = settle(tau, period_s);
            Rls::new(
                [s * gain * (1.0 - lag), s * gain * lag, s, 0.0],
                [0.3, 0.3, 0.3, 0.05],
                RATE_NOISE_RAD_S,
            )
        });
        Self {
            mass_kg,
            drag_d: [
                nominal.drag_linear_n_s_m[2],
                nominal.drag_quadratic_n_s2_m2[2],
            ],
            thrust: Rls::new([nominal.thrust_n], [thrust.width], force_noise),
            drag,
            offset: [Rls::new([0.0], [OFFSET_WIDTH_PER_KG * mass_kg], force_noise); 2],
            rates,
            motors: motors::MotorShares::default(),
            outputs: None,
            recent: Vec::with_capacity(3),
            phase: None,
            rows: 0,
            start: nominal.clone(),
        }
    }

    /// Starting from the prior of a vehicle of `mass_kg` that hovers near `hover_thrust`
    /// (identification's: PX4's default drag, tuned rate loops), where no checkpoint has
    /// a nominal model yet.
    pub fn from_prior(mass_kg: f64, hover_thrust: f64, period_s: f64) -> Self {
        let prior = Prior::new(mass_kg, hover_thrust);
        let lag = prior.rate_lag_share();
        let nominal = Nominal {
            thrust_n: prior.thrust().prior,
            hover_thrust: prior.hover_thrust,
            drag_linear_n_s_m: [prior.drag_linear().prior; 3],
            drag_quadratic_n_s2_m2: [prior.drag_quadratic().prior; 3],
            rate_time_constant_s: std::array::from_fn(|axis| prior.rate_time_constant_s(axis)),
            rate_gain: [1.0; 3],
            rate_lag_gain: [lag; 3],
            start_gain: super::nominal::RECORDED_START,
            force_offset_n: [0.0; 3],
            rate_offset_rad_s: [0.0; 3],
            fit_r2: [0.0; 6],
            samples: 0,
            groups: Vec::new(),
        };
        Self::new(&nominal, mass_kg, period_s)
    }

    /// Whether the estimates have warmed up (their start is forgotten): from then on they
    /// may stand in for the checkpoint's.
    pub fn warm(&self) -> bool {
        matches!(
            self.phase,
            Some(Phase::Watching { .. } | Phase::Settling { .. })
        )
    }

    /// Takes the motor outputs of the grid period of the next [`Self::step`] (each 0..1;
    /// SERVO_OUTPUT_RAW's on a live link).
    pub fn motors(&mut self, outputs: [f64; 4]) {
        self.outputs = Some(outputs);
    }

    /// Takes the newest transition in (with the motor outputs given since the last);
    /// returns the change it revealed, if any.
    pub fn step(&mut self, transition: &Transition) -> Option<Change> {
        if let Some(outputs) = self.outputs.take() {
            let [_, _, _, u, v, ..] = transition.state;
            use crate::replay::Source;
            let steady = matches!(transition.source, Source::Autopilot | Source::Pilot)
                && transition.action[..3]
                    .iter()
                    .all(|rate| rate.abs() < motors::STEADY_RATE_RAD_S);
            self.motors
                .step(outputs, transition.dt_s, steady.then(|| u.hypot(v)));
        }
        if self.recent.len() == 3 {
            self.recent.remove(0);
        }
        self.recent.push(*transition);
        let row = Row::at(&self.recent, 1, self.mass_kg)?;
        let at_s = self.recent[1].time_s;
        self.learn(&row);
        self.rows += 1;
        self.detect(at_s)
    }

    fn learn(&mut self, row: &Row) {
        let fade = |memory_s: f64| (-row.period_s / memory_s).exp();
        let [low, high] = self.thrust_range();
        let v = row.velocity;
        let drag_d = self.drag_d[0] * v[2] + self.drag_d[1] * v[2] * v[2].abs();
        self.thrust
            .update([-row.thrust], row.force[2] + drag_d, fade(THRUST_MEMORY_S));
        self.thrust.clamp([low], [high]);
        let bound = OFFSET_BOUND_PER_KG * self.mass_kg;
        for ((drag, offset), (v, force)) in self
            .drag
            .iter_mut()
            .zip(&mut self.offset)
            .zip(v.iter().zip(&row.force))
        {
            let phi = [-v, -v * v.abs()];
            let [linear, quadratic] = drag.theta();
            offset.update(
                [1.0],
                force - linear * phi[0] - quadratic * phi[1],
                fade(OFFSET_MEMORY_S),
            );
            offset.clamp([-bound], [bound]);
            drag.update(phi, force - offset.theta()[0], fade(DRAG_MEMORY_S));
            drag.clamp([0.0; 2], [2.0 * self.mass_kg, 0.5 * self.mass_kg]);
        }
        let s_range = [
            settle(RATE_TIME_CONSTANT_S[1], row.period_s),
            settle(RATE_TIME_CONSTANT_S[0], row.period_s),
        ];
        for (axis, rls) in self.rates.iter_mut().enumerate() {
            let (w, sp, before) = (
                row.rate[axis],
                row.setpoint[axis],
                row.previous_setpoint[axis],
            );
            rls.update(
                [sp, before, -w, 1.0],
                row.rate_next[axis] - w,
                fade(RATE_MEMORY_S),
            );
            rls.clamp([-1.0, -1.0, s_range[0], -1.0], [1.0, 1.0, s_range[1], 1.0]);
        }
    }

    fn thrust_range(&self) -> [f64; 2] {
        let weight = self.mass_kg * STANDARD_GRAVITY_M_S2;
        [weight / HOVER_THRUST[1], weight / HOVER_THRUST[0]]
    }

    /// What the identification estimates now, in the range physics allows.
    pub fn estimate(&self) -> Estimate {
        let period_s = self.recent.get(1).map_or(0.05, |t| t.dt_s.max(1e-3));
        let mut estimate = Estimate {
            thrust_n: self.thrust.theta()[0],
            drag_linear_n_s_m: [self.drag[0].theta()[0], self.drag[1].theta()[0]],
            drag_quadratic_n_s2_m2: [self.drag[0].theta()[1], self.drag[1].theta()[1]],
            force_offset_n: self.offset.map(|rls| rls.theta()[0]),
            rate_offset_rad_s: [0.0; 3],
            rate_time_constant_s: [0.0; 3],
            rate_gain: [0.0; 3],
            rate_lag_share: [0.0; 3],
            motor_share: self.motors.shares(),
        };
        for (axis, rls) in self.rates.iter().enumerate() {
            let [a, b, s, c] = rls.theta();
            estimate.rate_time_constant_s[axis] = -period_s / (1.0 - s).ln();
            estimate.rate_offset_rad_s[axis] =
                (c / s).clamp(-RATE_OFFSET_BOUND_RAD_S, RATE_OFFSET_BOUND_RAD_S);
            estimate.rate_gain[axis] = ((a + b) / s).clamp(RATE_GAIN[0], RATE_GAIN[1]);
            estimate.rate_lag_share[axis] = if a + b > 0.0 {
                (b / (a + b)).clamp(0.0, 1.0)
            } else {
                0.0
            };
        }
        estimate
    }

    /// The checkpoint's `nominal` with what is estimated now in place of what it
    /// identified, for the model to fly.
    pub fn nominal(&self, nominal: &Nominal) -> Nominal {
        let estimate = self.estimate();
        let mut now = nominal.clone();
        now.thrust_n = estimate.thrust_n;
        now.hover_thrust = self.mass_kg * STANDARD_GRAVITY_M_S2 / estimate.thrust_n;
        for axis in 0..2 {
            now.drag_linear_n_s_m[axis] = estimate.drag_linear_n_s_m[axis];
            now.drag_quadratic_n_s2_m2[axis] = estimate.drag_quadratic_n_s2_m2[axis];
            now.force_offset_n[axis] = estimate.force_offset_n[axis];
        }
        now.rate_offset_rad_s = estimate.rate_offset_rad_s;
        now.rate_time_constant_s = estimate.rate_time_constant_s;
        now.rate_gain = estimate.rate_gain;
        now.rate_lag_gain =
            std::array::from_fn(|i| estimate.rate_gain[i] * estimate.rate_lag_share[i]);
        now
    }

    /// The vehicle as estimated now, over the nominal model it started from, without the
    /// steady disturbance: what a checkpoint may keep (one flight's wind is not the
    /// vehicle's).
    pub fn vehicle(&self) -> Nominal {
        let mut vehicle = self.nominal(&self.start);
        vehicle.force_offset_n = [0.0; 3];
        vehicle.rate_offset_rad_s = [0.0; 3];
        vehicle
    }

    /// Rows taken in so far.
    pub fn rows(&self) -> u64 {
        self.rows
    }
}

#[cfg(test)]
mod tests;
