//! One table of every tunable number: its key in the configuration file, the ground-station
//! parameter that retunes it in flight (if any), its unit, its range and what it does.
//! Config validation, the daemon's PARAM_SET handling and the check that
//! `deploy/config.toml` documents each range all read this table, so the three cannot
//! disagree.

mod table;

use std::fmt;

use super::Config;
pub use table::TUNABLES;

/// Where a value may lie.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Range {
    pub min: f64,
    /// `min` itself is outside (the value must be above it).
    pub above_min: bool,
    /// `f64::INFINITY` for no upper bound.
    pub max: f64,
    /// Whole numbers only.
    pub integer: bool,
    /// The value must be below the value of this key.
    pub below: Option<&'static str>,
}

impl Range {
    const fn closed(min: f64, max: f64) -> Self {
        Self {
            min,
            above_min: false,
            max,
            integer: false,
            below: None,
        }
    }

    const fn above(min: f64, max: f64) -> Self {
        Self {
            above_min: true,
            ..Self::closed(min, max)
        }
    }

    const fn whole(min: f64, max: f64) -> Self {
        Self {
            integer: true,
            ..Self::closed(min, max)
        }
    }

    const fn below(self, key: &'static str) -> Self {
        Self {
            below: Some(key),
            ..self
        }
    }

    /// Whether `value` lies in the range on its own (the `below` relation aside).
    pub fn contains(&self, value: f64) -> bool {
        let low = if self.above_min {
            value > self.min
        } else {
            value >= self.min
        };
        value.is_finite() && low && value <= self.max && (!self.integer || value.fract() == 0.0)
    }
}

/// "5..=80", "above 0, at most 1", "at least 1", "0.5..=120, below envelope.max_height_m".
impl fmt::Display for Range {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match (self.above_min, self.max.is_finite()) {
            (false, true) => write!(f, "{}..={}", self.min, self.max)?,
            (true, true) => write!(f, "above {}, at most {}", self.min, self.max)?,
            (false, false) => write!(f, "at least {}", self.min)?,
            (true, false) => write!(f, "above {}", self.min)?,
        }
        if let Some(key) = self.below {
            write!(f, ", below {key}")?;
        }
        Ok(())
    }
}

/// One tunable number.
#[derive(Debug, Clone, Copy)]
pub struct Tunable {
    /// `section.key` in the file.
    pub key: &'static str,
    /// The element of an array-valued key (`chirp.amplitude_deg_s[1]`).
    pub element: Option<usize>,
    /// The daemon's own parameter that sets it in flight (PARAM_SET), if any.
    pub param: Option<&'static str>,
    pub unit: &'static str,
    pub range: Range,
    pub doc: &'static str,
    get: fn(&Config) -> f64,
    set: fn(&mut Config, f64),
}

impl Tunable {
    /// The value in `config`.
    pub fn get(&self, config: &Config) -> f64 {
        (self.get)(config)
    }

    /// Sets the value in `config` (checked against [`Tunable::range`] by the caller).
    pub fn set(&self, config: &mut Config, value: f64) {
        (self.set)(config, value);
    }

    /// `key` or `key[element]`.
    pub fn name(&self) -> String {
        match self.element {
            Some(i) => format!("{}[{i}]", self.key),
            None => self.key.to_owned(),
        }
    }
}

/// A value out of its range.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("{name} = {value} is out of range: {range}")]
pub struct OutOfRange {
    pub name: String,
    pub value: f64,
    pub range: String,
}

/// Checks every tunable of `config` against its range and its relation to another key.
///
/// # Errors
/// [`OutOfRange`] for the first value that is not in its range.
pub fn check(config: &Config) -> Result<(), OutOfRange> {
    for tunable in &TUNABLES {
        let value = tunable.get(config);
        let related = tunable.range.below.map(|key| {
            let other = by_key(key).expect("a relation names a tunable");
            other.get(config)
        });
        if !tunable.range.contains(value) || related.is_some_and(|other| value >= other) {
            return Err(OutOfRange {
                name: tunable.name(),
                value,
                range: tunable.range.to_string(),
            });
        }
    }
    Ok(())
}

/// The tunable a ground-station parameter sets.
pub fn by_param(param: &str) -> Option<&'static Tunable> {
    TUNABLES.iter().find(|t| t.param == Some(param))
}

fn by_key(key: &str) -> Option<&'static Tunable> {
    TUNABLES.iter().find(|t| t.key == key)
}

/// The tunables a ground station may set, in parameter-index order.
pub fn params() -> impl Iterator<Item = &'static Tunable> {
    TUNABLES.iter().filter(|t| t.param.is_some())
}

#[cfg(test)]
mod tests;
