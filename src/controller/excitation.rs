//! Excitation signals for system identification on the body-rate axes.
//!
//! The exponential sweep is the one ArduPilot's SystemID mode flies (its `chirp.cpp`): a
//! dwell at the start frequency, then `w(t) = w_min e^{B (t - T_c) / (T - T_c)}` with
//! `B = ln(w_max / w_min)`, inside a raised-cosine fade in and out so the vehicle is never
//! kicked. A linear sweep and a Schroeder-phased multisine are there for comparison.

use std::f64::consts::{PI, TAU};

/// How the frequency moves through the band.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Shape {
    /// ArduPilot SystemID's exponential sweep (the default).
    #[default]
    Exponential,
    /// Frequency rising linearly in time.
    Linear,
    /// A sum of sines spread log-uniformly over the band, with Schroeder phases for a low
    /// crest factor.
    Multisine,
}

/// One excitation: amplitude per body axis, a frequency band, and its timing.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct Chirp {
    pub shape: Shape,
    /// Peak rate added on roll, pitch, yaw [rad/s], >= 0; 0 leaves an axis alone.
    /// Default (0.6, 0.6, 0.3).
    pub amplitude_rad_s: [f64; 3],
    /// Band \[Hz], 0 < min < max. Default 0.5..5.
    pub frequency_min_hz: f64,
    pub frequency_max_hz: f64,
    /// Whole length \[s]. Default 2.5 (the paper's).
    pub duration_s: f64,
    /// Raised-cosine fade at each end \[s]. Default 0.25.
    pub fade_s: f64,
    /// Time held at the start frequency before the sweep \[s]. Default 0.25.
    pub dwell_s: f64,
}

impl Default for Chirp {
    fn default() -> Self {
        Self {
            shape: Shape::Exponential,
            amplitude_rad_s: [0.6, 0.6, 0.3],
            frequency_min_hz: 0.5,
            frequency_max_hz: 5.0,
            duration_s: 2.5,
            fade_s: 0.25,
            dwell_s: 0.25,
        }
    }
}

/// Why a chirp was refused.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ChirpError {
    #[error("chirp {name} must be a finite number {rule}, got {value}")]
    Parameter {
        name: &'static str,
        rule: &'static str,
        value: f64,
    },
    #[error("chirp band must have 0 < frequency_min_hz < frequency_max_hz, got {min}..{max}")]
    Band { min: f64, max: f64 },
    #[error("chirp fades and dwell ({fades_s} s) must fit inside its duration ({duration_s} s)")]
    Timing { fades_s: f64, duration_s: f64 },
}

/// Sines in a multisine.
const MULTISINE_TONES: usize = 8;

/// Which rate axes a chirp excites.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Axes {
    /// One axis (0 roll, 1 pitch, 2 yaw), with the chirp's own shape.
    One(usize),
    /// All three at once, each a multisine on its own tones: the harmonics of the chirp's
    /// length inside the band, dealt out to the axes in turn, so that over a chirp the
    /// three inputs are orthogonal and each response can be told apart (Morelli's
    /// orthogonal multisines). The same sweep on every axis, in phase, could not be.
    All,
}

impl Axes {
    /// The axes of chirp number `index`: roll, pitch, yaw alone, then all three at once.
    pub fn of_chirp(index: u32) -> Self {
        match index % 4 {
            3 => Self::All,
            axis => Self::One(axis as usize),
        }
    }
}

impl Chirp {
    /// # Errors
    /// [`ChirpError`] naming the setting out of range.
    pub fn validate(&self) -> Result<(), ChirpError> {
        let check = |name, value: f64, ok: bool, rule| {
            if value.is_finite() && ok {
                Ok(())
            } else {
                Err(ChirpError::Parameter { name, rule, value })
            }
        };
        for (i, a) in self.amplitude_rad_s.iter().enumerate() {
            check(
                [
                    "amplitude_rad_s[0]",
                    "amplitude_rad_s[1]",
                    "amplitude_rad_s[2]",
                ][i],
                *a,
                *a >= 0.0,
                "at or above zero",
            )?;
        }
        check(
            "duration_s",
            self.duration_s,
            self.duration_s > 0.0,
            "above zero",
        )?;
        check(
            "fade_s",
            self.fade_s,
            self.fade_s >= 0.0,
            "at or above zero",
        )?;
        check(
            "dwell_s",
            self.dwell_s,
            self.dwell_s >= 0.0,
            "at or above zero",
        )?;
        let (min, max) = (self.frequency_min_hz, self.frequency_max_hz);
        if !(min.is_finite() && max.is_finite() && min > 0.0 && max > min) {
            return Err(ChirpError::Band { min, max });
        }
        let fades_s = 2.0 * self.fade_s + self.dwell_s;
        if fades_s >= self.duration_s {
            return Err(ChirpError::Timing {
                fades_s,
                duration_s: self.duration_s,
            });
        }
        Ok(())
    }

    /// The raised-cosine window at `t_s` (0 outside the chirp).
    fn window(&self, t_s: f64) -> f64 {
        let (t, end, fade) = (t_s, self.duration_s, self.fade_s);
        if !(0.0..=end).contains(&t) {
            0.0
        } else if fade > 0.0 && t < fade {
            0.5 - 0.5 * (PI * t / fade).cos()
        } else if fade > 0.0 && t > end - fade {
            0.5 - 0.5 * (PI * (end - t) / fade).cos()
        } else {
            1.0
        }
    }

    /// The unit waveform (peak 1) at `t_s` seconds into the chirp, before the window.
    fn waveform(&self, t_s: f64) -> f64 {
        let w_min = TAU * self.frequency_min_hz;
        let w_max = TAU * self.frequency_max_hz;
        let t = t_s;
        match self.shape {
            Shape::Exponential => {
                let (tc, total) = (self.dwell_s, self.duration_s);
                if t <= tc {
                    (w_min * (t - tc)).sin()
                } else {
                    let b = (w_max / w_min).ln();
                    let span = total - tc;
                    (w_min * span / b * ((b * (t - tc) / span).exp() - 1.0)).sin()
                }
            }
            Shape::Linear => (w_min * t + 0.5 * (w_max - w_min) * t * t / self.duration_s).sin(),
            Shape::Multisine => {
                let ratio = (w_max / w_min).powf(1.0 / (MULTISINE_TONES - 1) as f64);
                let sum: f64 = (0..MULTISINE_TONES)
                    .map(|k| {
                        let w = w_min * ratio.powi(k as i32);
                        let schroeder = -PI * (k * (k + 1)) as f64 / MULTISINE_TONES as f64;
                        (w * t + schroeder).sin()
                    })
                    .sum();
                // Schroeder phases keep the crest factor near sqrt(2): this bounds the peak.
                (sum / (MULTISINE_TONES as f64).sqrt() / std::f64::consts::SQRT_2).clamp(-1.0, 1.0)
            }
        }
    }

    /// Instantaneous frequency of the sweep at `t_s` \[Hz] (the band's centre for a
    /// multisine, which has all its tones at once).
    pub fn frequency_hz(&self, t_s: f64) -> f64 {
        let (f_min, f_max) = (self.frequency_min_hz, self.frequency_max_hz);
        let t = t_s.clamp(0.0, self.duration_s);
        match self.shape {
            Shape::Exponential if t <= self.dwell_s => f_min,
            Shape::Exponential => {
                f_min
                    * ((f_max / f_min).ln() * (t - self.dwell_s) / (self.duration_s - self.dwell_s))
                        .exp()
            }
            Shape::Linear => f_min + (f_max - f_min) * t / self.duration_s,
            Shape::Multisine => (f_min * f_max).sqrt(),
        }
    }

    /// The rates to add [rad/s] at `t_s` seconds into the chirp; zero outside it.
    pub fn rates_rad_s(&self, t_s: f64) -> [f64; 3] {
        let value = self.window(t_s) * self.waveform(t_s);
        self.amplitude_rad_s.map(|a| a * value)
    }

    /// The tones of `axis` [rad/s]: harmonics `k / duration` inside the band with
    /// `k` = the band's first harmonic + `axis`, then every third (at least one per axis).
    fn axis_tones(&self, axis: usize) -> Vec<f64> {
        let t = self.duration_s;
        let first = (self.frequency_min_hz * t).ceil().max(1.0) as usize;
        let last = ((self.frequency_max_hz * t).floor() as usize).max(first + 2);
        (first + axis..=last)
            .step_by(3)
            .map(|k| TAU * k as f64 / t)
            .collect()
    }

    /// The unit multisine of `axis` (peak 1) on its tones, Schroeder-phased.
    fn axis_multisine(&self, axis: usize, t_s: f64) -> f64 {
        let tones = self.axis_tones(axis);
        let n = tones.len();
        let sum: f64 = tones
            .iter()
            .enumerate()
            .map(|(j, w)| {
                let schroeder = -PI * (j * (j + 1)) as f64 / n as f64;
                (w * t_s + schroeder).sin()
            })
            .sum();
        (sum / (n as f64).sqrt() / std::f64::consts::SQRT_2).clamp(-1.0, 1.0)
    }

    /// The rates to add [rad/s] at `t_s` on `axes`, each axis's amplitude at most
    /// `limit_rad_s` (where an axis must swing less than the chirp asks); zero outside it.
    pub fn rates_on(&self, axes: Axes, t_s: f64, limit_rad_s: [f64; 3]) -> [f64; 3] {
        let window = self.window(t_s);
        std::array::from_fn(|axis| {
            let amplitude = self.amplitude_rad_s[axis].min(limit_rad_s[axis].max(0.0));
            let unit = match axes {
                Axes::One(one) if one == axis => self.waveform(t_s),
                Axes::One(_) => 0.0,
                Axes::All => self.axis_multisine(axis, t_s),
            };
            amplitude * window * unit
        })
    }

    /// The lowest frequency in play on `axis` at `t_s` \[Hz]: what sets how far an axis's
    /// attitude swings (a rate sine of amplitude `a` at `f` swings it `a / (2 pi f)`).
    pub fn lowest_hz(&self, axes: Axes, axis: usize, t_s: f64) -> f64 {
        match axes {
            Axes::All => self.axis_tones(axis)[0] / TAU,
            Axes::One(_) if self.shape == Shape::Multisine => self.frequency_min_hz,
            Axes::One(_) => self.frequency_hz(t_s),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sample(chirp: &Chirp, dt: f64) -> Vec<f64> {
        (0..=(chirp.duration_s / dt) as usize)
            .map(|i| chirp.rates_rad_s(i as f64 * dt)[0])
            .collect()
    }

    #[test]
    fn every_shape_starts_and_ends_at_rest_and_never_exceeds_its_amplitude() {
        for shape in [Shape::Exponential, Shape::Linear, Shape::Multisine] {
            let chirp = Chirp {
                shape,
                ..Default::default()
            };
            chirp.validate().unwrap();
            let values = sample(&chirp, 1e-3);
            assert!(
                values[0].abs() < 1e-12 && values.last().unwrap().abs() < 1e-6,
                "{shape:?}"
            );
            let peak = values.iter().fold(0.0f64, |m, v| m.max(v.abs()));
            assert!(peak <= 0.6 + 1e-12 && peak > 0.3, "{shape:?} peak {peak}");
            assert_eq!(chirp.rates_rad_s(-0.1), [0.0; 3]);
            assert_eq!(chirp.rates_rad_s(chirp.duration_s + 0.1), [0.0; 3]);
        }
    }

    #[test]
    fn one_axis_at_a_time_then_all_three_on_tones_of_their_own() {
        let chirp = Chirp::default();
        let free = [f64::INFINITY; 3];
        let series = |axes: Axes| -> Vec<[f64; 3]> {
            (0..2500)
                .map(|k| chirp.rates_on(axes, 1e-3 * f64::from(k), free))
                .collect()
        };
        for axis in 0..3 {
            let one = series(Axes::One(axis));
            assert!(one.iter().all(|r| (0..3).all(|i| i == axis || r[i] == 0.0)));
            let peak = one.iter().fold(0.0f64, |m, r| m.max(r[axis].abs()));
            assert!(
                peak > 0.5 * chirp.amplitude_rad_s[axis],
                "axis {axis}: {peak}"
            );
        }
        let all = series(Axes::All);
        let correlation = |a: usize, b: usize| {
            let dot = |i: usize, j: usize| all.iter().map(|r| r[i] * r[j]).sum::<f64>();
            dot(a, b) / (dot(a, a) * dot(b, b)).sqrt()
        };
        for (a, b) in [(0, 1), (0, 2), (1, 2)] {
            let r = correlation(a, b);
            assert!(r.abs() < 0.2, "axes {a} and {b} correlate {r:.2}");
        }
        for (axis, amplitude) in chirp.amplitude_rad_s.iter().enumerate() {
            assert!(all.iter().all(|r| r[axis].abs() <= amplitude + 1e-12));
        }
        assert_eq!(
            (0..4).map(Axes::of_chirp).collect::<Vec<_>>(),
            [Axes::One(0), Axes::One(1), Axes::One(2), Axes::All]
        );
        // A limit caps the amplitude.
        let capped = chirp.rates_on(Axes::One(0), 1.0, [0.1, 0.0, 0.0]);
        assert!(capped[0].abs() <= 0.1);
    }

    #[test]
    fn the_exponential_sweep_dwells_then_rises_from_min_to_max() {
        let chirp = Chirp::default();
        assert_eq!(chirp.frequency_hz(0.1), 0.5);
        assert!((chirp.frequency_hz(chirp.duration_s) - 5.0).abs() < 1e-9);
        // Log-linear: the geometric midpoint of the band is reached halfway through the sweep.
        let mid = chirp.dwell_s + 0.5 * (chirp.duration_s - chirp.dwell_s);
        assert!((chirp.frequency_hz(mid) - (0.5f64 * 5.0).sqrt()).abs() < 1e-9);
    }

    #[test]
    fn zero_crossings_speed_up_as_the_frequency_rises() {
        let chirp = Chirp {
            fade_s: 0.0,
            dwell_s: 0.0,
            duration_s: 10.0,
            frequency_min_hz: 0.2,
            frequency_max_hz: 2.0,
            ..Default::default()
        };
        let values = sample(&chirp, 1e-3);
        let crossings = |range: std::ops::Range<usize>| {
            values[range]
                .windows(2)
                .filter(|w| w[0].signum() != w[1].signum())
                .count()
        };
        assert!(crossings(8000..10000) > 3 * crossings(0..2000));
    }

    #[test]
    fn refuses_bands_and_timings_that_make_no_sense() {
        assert!(matches!(
            Chirp {
                frequency_min_hz: 5.0,
                frequency_max_hz: 1.0,
                ..Default::default()
            }
            .validate(),
            Err(ChirpError::Band { .. })
        ));
        assert!(matches!(
            Chirp {
                fade_s: 1.5,
                ..Default::default()
            }
            .validate(),
            Err(ChirpError::Timing { .. })
        ));
        assert!(matches!(
            Chirp {
                amplitude_rad_s: [f64::NAN, 0.0, 0.0],
                ..Default::default()
            }
            .validate(),
            Err(ChirpError::Parameter { .. })
        ));
    }
}
