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
    /// Band [Hz], 0 < min < max. Default 0.5..5.
    pub frequency_min_hz: f64,
    pub frequency_max_hz: f64,
    /// Whole length [s]. Default 2.5 (the paper's).
    pub duration_s: f64,
    /// Raised-cosine fade at each end [s]. Default 0.25.
    pub fade_s: f64,
    /// Time held at the start frequency before the sweep [s]. Default 0.25.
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

    /// Instantaneous frequency of the sweep at `t_s` [Hz] (the band's centre for a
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
