//! The nominal model, identified by least squares from recorded flight before anything is
//! trained: thrust per unit of the thrust command, linear and quadratic drag per body
//! axis, and a first-order response of each body rate to its setpoint. These are what a
//! physics prior needs besides the mass and inertia, which come from the configuration.
//!
//! The equations, in body FRD with still air (state velocity `v`, rates `w`, thrust
//! command `T`, gravity in the body `g_b = R^T g e_z`):
//! - translation: `m (dv/dt + w x v - g_b) = -k T e_z - d1 . v - d2 . v|v|`, per axis;
//! - rates: `dw_i/dt = (K_i w_sp,i - w_i) / tau_i`, fitted step to step on the grid, the
//!   setpoint a mix of the period's and the one before (`K_i` split between them: the
//!   loop lags its setpoint by its motors and filters, a second order the first-order
//!   response alone would push into its gain). `K_i` is 1: the loop tracks.
//!
//! Derivatives are central differences inside a segment, so a gap or an interrupt never
//! makes a derivative of two flights; the action they are regressed on is the mean of the
//! two held over that span.

use nalgebra::{DMatrix, DVector, Vector3};

use crate::dynamics::{RigidBody, STANDARD_GRAVITY_M_S2};
use crate::replay::Transition;

/// What was identified.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Nominal {
    /// Body-up force per unit of the thrust command [N].
    pub thrust_n: f64,
    /// The thrust command that holds the vehicle's weight (`m g / k`).
    pub hover_thrust: f64,
    /// Linear drag per body axis (F, R, D) [N/(m/s)].
    pub drag_linear_n_s_m: [f64; 3],
    /// Quadratic drag per body axis [N/(m/s)^2].
    pub drag_quadratic_n_s2_m2: [f64; 3],
    /// First-order time constant of each body rate's response to its setpoint [s].
    pub rate_time_constant_s: [f64; 3],
    /// Steady-state gain of each body rate on its setpoint: 1 as identified (a loop
    /// that tracks, see [`identify`]), 0 where nothing could be.
    pub rate_gain: [f64; 3],
    /// The part of [`Nominal::rate_gain`] that acts through the setpoint one grid period
    /// before; the period's own setpoint carries the rest. Zero in a checkpoint from
    /// before it was identified (the whole gain on the period's setpoint, as then).
    #[serde(default)]
    pub rate_lag_gain: [f64; 3],
    /// The gains of the observer that estimates where a rollout starts (position,
    /// velocity, attitude: [`super::start`]). 1 in a checkpoint from before it was
    /// identified (the start as recorded, as then).
    #[serde(default = "recorded_start")]
    pub start_gain: [f64; 3],
    /// Share of the variance each fit explains (R^2): translation F, R, D; rates p, q, r.
    pub fit_r2: [f64; 6],
    /// Transitions the fits used.
    pub samples: usize,
}

fn recorded_start() -> [f64; 3] {
    super::start::RECORDED
}

impl Nominal {
    /// The prior when nothing could be identified: thrust that holds the weight at the
    /// data's mean thrust command, and nothing else (no drag, no rate response).
    pub fn hover_only(mass_kg: f64, scaling: &super::Scaling) -> Self {
        let mean_thrust = f64::from(scaling.mean[super::STATE + 3]).max(0.05);
        let thrust_n = mass_kg * STANDARD_GRAVITY_M_S2 / mean_thrust;
        Self {
            thrust_n,
            hover_thrust: mean_thrust,
            drag_linear_n_s_m: [0.0; 3],
            drag_quadratic_n_s2_m2: [0.0; 3],
            rate_time_constant_s: [f64::INFINITY; 3],
            rate_gain: [0.0; 3],
            rate_lag_gain: [0.0; 3],
            start_gain: super::start::RECORDED,
            fit_r2: [0.0; 6],
            samples: 0,
        }
    }

    /// The gain of each rate on the period's own setpoint (the rest of
    /// [`Nominal::rate_gain`] acts through the one before).
    pub fn rate_gain_now(&self) -> [f64; 3] {
        std::array::from_fn(|i| self.rate_gain[i] - self.rate_lag_gain[i])
    }

    /// The nominal force and moment at Euler state `x` under `action` held over `dt`,
    /// `before` the action of the period before, for a body of `inertia` (what the
    /// physics model's tensors compute for a batch).
    pub fn wrench(
        &self,
        inertia: &nalgebra::Matrix3<f64>,
        x: &[f64; super::STATE],
        action: &[f64; super::ACTION],
        before: &[f64; super::ACTION],
        dt: f64,
    ) -> crate::dynamics::Wrench {
        let mut force = Vector3::zeros();
        let mut acceleration = Vector3::zeros();
        let now = self.rate_gain_now();
        for i in 0..3 {
            let v = x[3 + i];
            force[i] =
                -self.drag_linear_n_s_m[i] * v - self.drag_quadratic_n_s2_m2[i] * v * v.abs();
            let settled = (1.0 - (-dt / self.rate_time_constant_s[i]).exp()) / dt;
            let setpoint = now[i] * action[i] + self.rate_lag_gain[i] * before[i];
            acceleration[i] = (setpoint - x[9 + i]) * settled;
        }
        force.z -= self.thrust_n * action[3];
        crate::dynamics::Wrench {
            force_body_n: force,
            moment_body_nm: inertia * acceleration,
        }
    }
}

#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum IdentifyError {
    #[error(
        "{found} usable transitions (three in a row of one segment each); the nominal model \
         needs {needed}: record more flight"
    )]
    TooFew { found: usize, needed: usize },
    #[error(
        "the recorded flight does not excite {what}, so it cannot be identified; record \
         chirps (`falcon-companion collect`)"
    )]
    NotExcited { what: &'static str },
}

/// Fewest transitions the fits are asked to work from.
pub const MIN_SAMPLES: usize = 200;

/// Identifies the nominal model of `body` from `transitions` (in recorded order): the
/// least-squares fits, then the gains of the observer a rollout's start is estimated by
/// ([`super::start::fit_gain`]).
///
/// # Errors
/// [`IdentifyError`] when there is too little flight, or a fit has nothing to fit.
pub fn identify(transitions: &[Transition], body: &RigidBody) -> Result<Nominal, IdentifyError> {
    let mut nominal = least_squares_fits(transitions, body.mass_kg())?;
    nominal.start_gain = super::start::fit_gain(&nominal, body, transitions);
    Ok(nominal)
}

/// The least-squares part of [`identify`] for a vehicle of `mass_kg`.
fn least_squares_fits(transitions: &[Transition], mass_kg: f64) -> Result<Nominal, IdentifyError> {
    let windows: Vec<&[Transition]> = transitions
        .windows(3)
        .filter(|w| {
            w[0].segment == w[1].segment
                && w[1].segment == w[2].segment
                && w[0].dt_s > 0.0
                && w[1].dt_s > 0.0
        })
        .collect();
    if windows.len() < MIN_SAMPLES {
        return Err(IdentifyError::TooFew {
            found: windows.len(),
            needed: MIN_SAMPLES,
        });
    }
    let n = windows.len();
    let period_s = windows.iter().map(|w| w[1].dt_s).sum::<f64>() / n as f64;
    // Translation: one regression per axis; z also carries the thrust.
    let mut force = [DVector::zeros(n), DVector::zeros(n), DVector::zeros(n)];
    let mut thrust = DVector::zeros(n);
    let mut velocity = [DVector::zeros(n), DVector::zeros(n), DVector::zeros(n)];
    let mut rate_next = [DVector::zeros(n), DVector::zeros(n), DVector::zeros(n)];
    let mut rate = [DVector::zeros(n), DVector::zeros(n), DVector::zeros(n)];
    let mut setpoint = [DVector::zeros(n), DVector::zeros(n), DVector::zeros(n)];
    let mut previous_setpoint = [DVector::zeros(n), DVector::zeros(n), DVector::zeros(n)];
    for (row, w) in windows.iter().enumerate() {
        let (before, here, after) = (&w[0], &w[1], &w[2]);
        let span = before.dt_s + here.dt_s;
        let v = Vector3::new(here.state[3], here.state[4], here.state[5]);
        let rates = Vector3::new(here.state[9], here.state[10], here.state[11]);
        let (roll, pitch) = (here.state[6], here.state[7]);
        let gravity_body = STANDARD_GRAVITY_M_S2
            * Vector3::new(
                -pitch.sin(),
                roll.sin() * pitch.cos(),
                roll.cos() * pitch.cos(),
            );
        let coriolis = rates.cross(&v);
        // An action holds from its sample to the next, so the central difference spans
        // the one before and this one.
        let applied = |i: usize| 0.5 * (before.action[i] + here.action[i]);
        for axis in 0..3 {
            let dv = (after.state[3 + axis] - before.state[3 + axis]) / span;
            force[axis][row] = mass_kg * (dv + coriolis[axis] - gravity_body[axis]);
            velocity[axis][row] = v[axis];
            rate_next[axis][row] = after.state[9 + axis];
            rate[axis][row] = rates[axis];
            setpoint[axis][row] = here.action[axis];
            previous_setpoint[axis][row] = before.action[axis];
        }
        thrust[row] = applied(3);
    }
    let mut drag_linear = [0.0; 3];
    let mut drag_quadratic = [0.0; 3];
    let mut fit_r2 = [0.0; 6];
    let mut thrust_n = 0.0;
    for axis in 0..3 {
        let v = &velocity[axis];
        let mut columns = vec![-v.clone(), -v.component_mul(&v.abs())];
        if axis == 2 {
            columns.insert(0, -thrust.clone());
        }
        let (fit, r2) = least_squares(&columns, &force[axis], "the velocities")?;
        let drag = if axis == 2 {
            thrust_n = fit[0];
            &fit[1..]
        } else {
            &fit[..]
        };
        drag_linear[axis] = drag[0];
        drag_quadratic[axis] = drag[1];
        fit_r2[axis] = r2;
    }
    if thrust_n <= 0.0 {
        return Err(IdentifyError::NotExcited { what: "the thrust" });
    }
    let mut rate_time_constant_s = [0.0; 3];
    let mut rate_lag_gain = [0.0; 3];
    for axis in 0..3 {
        // A discrete first-order fit, step to step: exact for a held setpoint however
        // short the loop's time constant is beside the grid period, where a derivative
        // would not be. The setpoint before enters too: the loop's lag (motors, the
        // autopilot's filters) would otherwise be pushed into the gain, and the model
        // would answer a step in the setpoint at once with what the loop takes two
        // periods to reach.
        //
        // The gain is held at 1: an autopilot's rate loop (PX4's, ArduPilot's) has an
        // integrator, so a held setpoint is met. Left free, the fit reads the loop's
        // overshoot at the chirps' frequencies as gain (1.06 roll and pitch, 1.23 yaw on
        // the SITL), which a sustained manoeuvre then pays for: on the main job the
        // hover -> forward position/velocity RMSE was 0.143/0.177 free, 0.052/0.095 held.
        // So `w' - w = b0 (w_sp - w) + b1 (w_sp,before - w) + c`, and alpha = 1 - b0 - b1.
        let step = &rate_next[axis] - &rate[axis];
        let columns = [
            &setpoint[axis] - &rate[axis],
            &previous_setpoint[axis] - &rate[axis],
            DVector::from_element(n, 1.0),
        ];
        let (fit, r2) = least_squares(&columns, &step, "the body rates")?;
        let alpha = 1.0 - fit[0] - fit[1];
        if !(alpha > 0.0 && alpha < 1.0) {
            return Err(IdentifyError::NotExcited {
                what: "the body rates",
            });
        }
        rate_time_constant_s[axis] = -period_s / alpha.ln();
        rate_lag_gain[axis] = fit[1] / (1.0 - alpha);
        // The share of the next rate's variance explained, as for the other fits (the
        // residual is the step's).
        fit_r2[3 + axis] =
            1.0 - (1.0 - r2) * spread(&step) / spread(&rate_next[axis]).max(f64::MIN_POSITIVE);
    }
    Ok(Nominal {
        thrust_n,
        hover_thrust: mass_kg * STANDARD_GRAVITY_M_S2 / thrust_n,
        drag_linear_n_s_m: drag_linear,
        drag_quadratic_n_s2_m2: drag_quadratic,
        rate_time_constant_s,
        rate_gain: [1.0; 3],
        rate_lag_gain,
        start_gain: super::start::RECORDED,
        fit_r2,
        samples: n,
    })
}

/// The sum of squares of `y` about its mean.
fn spread(y: &DVector<f64>) -> f64 {
    let mean = y.mean();
    y.iter().map(|v| (v - mean).powi(2)).sum()
}

/// `y ~ X beta` for the columns of X, with the share of y's variance it explains.
fn least_squares(
    columns: &[DVector<f64>],
    y: &DVector<f64>,
    what: &'static str,
) -> Result<(Vec<f64>, f64), IdentifyError> {
    let x = DMatrix::from_columns(columns);
    let beta = x
        .clone()
        .svd(true, true)
        .solve(y, 1e-12)
        .map_err(|_| IdentifyError::NotExcited { what })?;
    let residual = y - &x * &beta;
    let total = spread(y);
    let r2 = if total > 0.0 {
        1.0 - residual.norm_squared() / total
    } else {
        0.0
    };
    Ok((beta.iter().copied().collect(), r2))
}

impl std::fmt::Display for Nominal {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let axes = |v: [f64; 3], digits: usize| v.map(|x| format!("{x:.digits$}")).join(" / ");
        writeln!(
            f,
            "thrust {:.2} N per unit command (hover at {:.3}); R^2 F/R/D {}",
            self.thrust_n,
            self.hover_thrust,
            axes([self.fit_r2[0], self.fit_r2[1], self.fit_r2[2]], 2)
        )?;
        writeln!(
            f,
            "drag F/R/D linear {} N/(m/s), quadratic {} N/(m/s)^2",
            axes(self.drag_linear_n_s_m, 3),
            axes(self.drag_quadratic_n_s2_m2, 4)
        )?;
        writeln!(
            f,
            "rate loop p/q/r time constant {} s, gain {} ({} of it a period late); R^2 {} \
             ({} transitions)",
            axes(self.rate_time_constant_s, 3),
            axes(self.rate_gain, 2),
            axes(self.rate_lag_gain, 2),
            axes([self.fit_r2[3], self.fit_r2[4], self.fit_r2[5]], 2),
            self.samples
        )?;
        write!(
            f,
            "rollout start observer gain position/velocity/attitude {}",
            axes(self.start_gain, 3)
        )
    }
}

#[cfg(test)]
mod tests;
