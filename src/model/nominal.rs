//! The nominal model: the constants a physics prior needs besides the configured mass and
//! inertia (thrust per unit command, drag per body axis, each body rate's response to its
//! setpoint, the start observer's gains) and where each group came from; the model's
//! physics (`physics::rows`) flies them. [`super::identify`] fits them from recorded
//! flight.

use crate::dynamics::STANDARD_GRAVITY_M_S2;

/// The start observer's gains that leave a rollout's start as recorded.
pub const RECORDED_START: [f64; 3] = [1.0; 3];
/// What was identified.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Nominal {
    /// Body-up force per unit of the thrust command \[N].
    pub thrust_n: f64,
    /// The thrust command that holds the vehicle's weight (`m g / k`).
    pub hover_thrust: f64,
    /// Linear drag per body axis (F, R, D) [N/(m/s)].
    pub drag_linear_n_s_m: [f64; 3],
    /// Quadratic drag per body axis [N/(m/s)^2].
    pub drag_quadratic_n_s2_m2: [f64; 3],
    /// First-order time constant of each body rate's response to its setpoint \[s].
    pub rate_time_constant_s: [f64; 3],
    /// Steady-state gain of each body rate on its setpoint: 1 for a loop that tracks, less
    /// for one the airframe's damping holds back (see [`identify`](super::identify)), 0
    /// where nothing could be identified.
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
    /// A steady disturbance per body axis as the online identification
    /// ([`super::online`]) estimates it in flight: a force \[N] (mostly the drag of the
    /// air's own motion, which the drag of the vehicle's ground velocity leaves out), and
    /// the rate each loop settles at beside its setpoint \[rad/s] (a weak motor, until the
    /// integrator takes it up). Zero from the batch identification and in a checkpoint:
    /// one flight's wind is not the vehicle's.
    #[serde(default)]
    pub force_offset_n: [f64; 3],
    #[serde(default)]
    pub rate_offset_rad_s: [f64; 3],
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
    RECORDED_START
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
            start_gain: RECORDED_START,
            force_offset_n: [0.0; 3],
            rate_offset_rad_s: [0.0; 3],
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
    pub(crate) fn judged(error: f64, prior_error: f64) -> Self {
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
