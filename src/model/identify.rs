//! The nominal model, identified from recorded flight before anything is trained: thrust
//! per unit of the thrust command, linear and quadratic drag per body axis, and a
//! first-order response of each body rate to its setpoint. These are what a physics prior
//! needs besides the mass and inertia, which come from the configuration.
//!
//! The equations, in body FRD with still air (state velocity `v`, rates `w`, thrust
//! command `T`, gravity in the body `g_b = R^T g e_z`):
//! - translation: `m (dv/dt + w x v - g_b) = -k T e_z - d1 . v - d2 . v|v|`, per axis;
//! - rates: `dw_i/dt = (K_i w_sp,i - w_i) / tau_i`, fitted step to step on the grid, the
//!   setpoint a mix of the period's and the one before (`K_i` split between them: the
//!   loop lags its setpoint by its motors and filters, a second order the first-order
//!   response alone would push into its gain). `K_i` is 1: the loop tracks.
//!
//! A real log is not a chirp flight: the estimate lags, the thrust barely moves, a
//! least-squares fit happily finds negative drag (energy from nowhere, and a rollout that
//! runs away). So every parameter is fitted inside the range physics allows it and pulled
//! towards a prior built from the configured mass ([`prior`]), and every group is judged on
//! a fifth of the flight it did not see: the prior flies where it predicts better.

mod fit;
mod groups;
pub mod prior;
mod rows;

use nalgebra::{DVector, Vector3};

use crate::dynamics::{RigidBody, STANDARD_GRAVITY_M_S2};
use crate::replay::Transition;
use fit::Parameter;
use prior::Prior;
use rows::Rows;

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
    /// Each group as identified, or the prior it fell back to and why. Empty in a
    /// checkpoint from before groups were judged.
    #[serde(default)]
    pub groups: Vec<Group>,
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
            groups: Vec::new(),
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

/// Where a group of the nominal model came from.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(tag = "source", rename_all = "lowercase")]
pub enum Source {
    /// Fitted: it predicted the held-out flight no worse than the prior.
    Fit,
    /// The prior, and why.
    Prior { why: String },
}

impl Source {
    pub(super) fn prior(why: &str) -> Self {
        Self::Prior {
            why: why.to_owned(),
        }
    }

    /// The fit where its held-out `error` is no worse than the prior's.
    fn judged(error: f64, prior_error: f64) -> Self {
        if error <= prior_error {
            Self::Fit
        } else if error.is_finite() {
            Self::Prior {
                why: format!(
                    "the fit predicts the held-out flight worse than the prior \
                     ({error:.3e} against {prior_error:.3e})"
                ),
            }
        } else {
            Self::prior("nothing held out to judge the fit on")
        }
    }
}

/// One group of the nominal model (the thrust, the drag of an axis, a rate axis, the
/// observer): what it is, how sure, and whether the fit or the prior flies.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Group {
    pub name: String,
    /// Its parameters, in the order [`Nominal`]'s display names them.
    pub value: Vec<f64>,
    /// One standard deviation of each, where one is known.
    pub std: Vec<Option<f64>>,
    /// Which ended on a bound physics sets (a fit that wanted, say, negative drag).
    pub at_bound: Vec<bool>,
    /// The mean squared error of the fit on the held-out flight (none where nothing was
    /// fitted), and of the prior.
    pub held_out_error: Option<f64>,
    pub prior_error: f64,
    #[serde(flatten)]
    pub source: Source,
}

#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum IdentifyError {
    #[error(
        "{found} usable transitions (three in a row of one segment each); the nominal model \
         needs {needed}: record more flight"
    )]
    TooFew { found: usize, needed: usize },
}

/// Fewest transitions the fits are asked to work from.
pub const MIN_SAMPLES: usize = 200;

/// Identifies the nominal model of `body` from `transitions` (in recorded order): each
/// group fitted under the bounds physics sets and pulled towards the prior of
/// [`prior::Prior`], on four fifths of the flight; judged on the fifth held out, where the
/// prior flies instead if it predicts better; then the observer's gains ([`super::start`]),
/// judged the same way.
///
/// # Errors
/// [`IdentifyError::TooFew`] when there is too little flight.
pub fn identify(transitions: &[Transition], body: &RigidBody) -> Result<Nominal, IdentifyError> {
    let mass_kg = body.mass_kg();
    let all = Rows::new(transitions, mass_kg);
    if all.n < MIN_SAMPLES {
        return Err(IdentifyError::TooFew {
            found: all.n,
            needed: MIN_SAMPLES,
        });
    }
    let (seen_flight, held_out_flight) = rows::split(transitions);
    let (seen, held_out) = (
        Rows::new(&seen_flight, mass_kg),
        Rows::new(&held_out_flight, mass_kg),
    );
    let parts = groups::Parts {
        seen: &seen,
        held_out: &held_out,
        all: &all,
    };
    let prior = Prior::new(mass_kg, all.thrust.mean());
    let mut report = Vec::new();
    let mut drag_linear = [0.0; 3];
    let mut drag_quadratic = [0.0; 3];
    let drag = [prior.drag_linear(), prior.drag_quadratic()];
    for axis in 0..2 {
        let (b, group) = groups::linear(
            &format!("drag {}", ["F", "R"][axis]),
            &parts,
            |rows| rows.translation(axis),
            |rows| rows.force[axis].clone(),
            &drag,
        );
        [drag_linear[axis], drag_quadratic[axis]] = [b[0], b[1]];
        report.push(group);
    }
    // Along D the thrust first, the drag at its prior; then the drag beside that thrust.
    let vertical = |rows: &Rows| rows.translation(2);
    let force = |rows: &Rows| rows.force[2].clone();
    let fixed = |p: Parameter| Parameter::fixed(p.prior);
    let (b, thrust) = groups::linear(
        "thrust",
        &parts,
        vertical,
        force,
        &[prior.thrust(), fixed(drag[0]), fixed(drag[1])],
    );
    let thrust_n = b[0];
    report.push(thrust);
    let (b, group) = groups::linear(
        "drag D",
        &parts,
        vertical,
        force,
        &[Parameter::fixed(thrust_n), drag[0], drag[1]],
    );
    [drag_linear[2], drag_quadratic[2]] = [b[1], b[2]];
    report.push(group);
    let mut rate_time_constant_s = [0.0; 3];
    let mut rate_lag_gain = [0.0; 3];
    for axis in 0..3 {
        let (rate, group) = groups::rate(&parts, axis, &prior);
        rate_time_constant_s[axis] = rate.time_constant_s;
        rate_lag_gain[axis] = rate.lag_share;
        report.push(group);
    }
    let mut nominal = Nominal {
        thrust_n,
        hover_thrust: mass_kg * STANDARD_GRAVITY_M_S2 / thrust_n,
        drag_linear_n_s_m: drag_linear,
        drag_quadratic_n_s2_m2: drag_quadratic,
        rate_time_constant_s,
        rate_gain: [1.0; 3],
        rate_lag_gain,
        start_gain: super::start::RECORDED,
        fit_r2: [0.0; 6],
        samples: all.n,
        groups: Vec::new(),
    };
    nominal.fit_r2 = explained(&nominal, &all);
    let (gain, observer) =
        super::start::judged_gain(&nominal, body, &seen_flight, &held_out_flight);
    nominal.start_gain = gain;
    report.push(observer);
    nominal.groups = report;
    Ok(nominal)
}

/// The share of the variance of each fit's target that `nominal` explains on `rows` (R^2):
/// the body force per axis, then the next rates.
fn explained(nominal: &Nominal, rows: &Rows) -> [f64; 6] {
    let r2 = |residual: f64, target: &DVector<f64>| {
        let total = rows::spread(target);
        if total > 0.0 {
            1.0 - residual / total
        } else {
            0.0
        }
    };
    let mut out = [0.0; 6];
    for axis in 0..3 {
        let mut b = vec![
            nominal.drag_linear_n_s_m[axis],
            nominal.drag_quadratic_n_s2_m2[axis],
        ];
        if axis == 2 {
            b.insert(0, nominal.thrust_n);
        }
        let residual =
            fit::mean_squared_error(&rows.translation(axis), &rows.force[axis], &b) * rows.n as f64;
        out[axis] = r2(residual, &rows.force[axis]);
        let rate = groups::Rate {
            time_constant_s: nominal.rate_time_constant_s[axis],
            lag_share: nominal.rate_lag_gain[axis],
        };
        out[3 + axis] = r2(
            rate.error(rows, axis) * rows.n as f64,
            &rows.rate_next[axis],
        );
    }
    out
}

impl std::fmt::Display for Nominal {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let axes = |v: [f64; 3], digits: usize| v.map(|x| format!("{x:.digits$}")).join(" / ");
        // A flight shows the acceleration per unit command; the newtons are that times the
        // configured mass, which no flight can check.
        writeln!(
            f,
            "thrust {:.2} N per unit command for the configured mass ({:.2} m/s^2 per unit, \
             hover at {:.3}); R^2 F/R/D {}",
            self.thrust_n,
            STANDARD_GRAVITY_M_S2 / self.hover_thrust,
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
        )?;
        for group in &self.groups {
            write!(f, "\n  {group}")?;
        }
        Ok(())
    }
}

impl std::fmt::Display for Group {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let values: Vec<String> = self
            .value
            .iter()
            .zip(&self.std)
            .zip(&self.at_bound)
            .map(|((v, s), bound)| {
                let mut text = format!("{v:.4}");
                if let Some(s) = s {
                    text.push_str(&format!(" +- {s:.4}"));
                }
                if *bound {
                    text.push_str(" (at its bound)");
                }
                text
            })
            .collect();
        write!(f, "{:<9} {}: ", self.name, values.join(", "))?;
        match &self.source {
            Source::Fit => write!(
                f,
                "identified (held-out error {:.3e}, the prior's {:.3e})",
                self.held_out_error.unwrap_or(f64::NAN),
                self.prior_error
            ),
            Source::Prior { why } => write!(f, "the prior: {why}"),
        }
    }
}

#[cfg(test)]
mod tests;
