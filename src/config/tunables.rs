//! One table of every tunable number: its key in the configuration file, the ground-station
//! parameter that retunes it in flight (if any), its unit, its range and what it does.
//! Config validation, the daemon's PARAM_SET handling and the check that
//! `deploy/config.toml` documents each range all read this table, so the three cannot
//! disagree.

use std::fmt;

use super::Config;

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

/// Accessors for a numeric field (`field!(envelope.max_tilt_deg)`), or an element of an
/// array field (`field!(chirp.amplitude_deg_s[0])`); integers convert losslessly in range.
macro_rules! field {
    ($section:ident . $key:ident [$i:literal]) => {
        (
            |c: &Config| c.$section.$key[$i],
            |c: &mut Config, v: f64| c.$section.$key[$i] = v,
        )
    };
    ($section:ident . $key:ident as $ty:ty) => {
        (
            |c: &Config| c.$section.$key as f64,
            |c: &mut Config, v: f64| c.$section.$key = v as $ty,
        )
    };
    ($section:ident . $key:ident) => {
        (
            |c: &Config| c.$section.$key,
            |c: &mut Config, v: f64| c.$section.$key = v,
        )
    };
}

macro_rules! tunable {
    ($key:literal $([$i:literal])?, $param:expr, $unit:literal, $range:expr, $doc:literal, $field:expr) => {
        Tunable {
            key: $key,
            element: tunable!(@element $($i)?),
            param: $param,
            unit: $unit,
            range: $range,
            doc: $doc,
            get: $field.0,
            set: $field.1,
        }
    };
    (@element) => { None };
    (@element $i:literal) => { Some($i) };
}

const EVERY: f64 = f64::INFINITY;

/// Every tunable number. The ground station's parameter indices follow this order.
pub static TUNABLES: [Tunable; 27] = [
    tunable!(
        "link.system_id",
        None,
        "",
        Range::whole(1.0, 255.0),
        "Our MAVLink system id: a companion computer shares its autopilot's",
        field!(link.system_id as u8)
    ),
    tunable!(
        "link.component_id",
        None,
        "",
        Range::whole(1.0, 255.0),
        "Our MAVLink component id (191: MAV_COMP_ID_ONBOARD_COMPUTER)",
        field!(link.component_id as u8)
    ),
    tunable!(
        "link.tlog_max_mb",
        None,
        "MiB",
        Range::whole(1.0, EVERY),
        "The link's tlog rotates past this size",
        field!(link.tlog_max_mb as u64)
    ),
    tunable!(
        "chirp.amplitude_deg_s"[0],
        Some("FC_CHIRP_P"),
        "deg/s",
        Range::closed(0.0, 180.0),
        "Peak roll-rate excitation (0 leaves the axis alone)",
        field!(chirp.amplitude_deg_s[0])
    ),
    tunable!(
        "chirp.amplitude_deg_s"[1],
        Some("FC_CHIRP_Q"),
        "deg/s",
        Range::closed(0.0, 180.0),
        "Peak pitch-rate excitation",
        field!(chirp.amplitude_deg_s[1])
    ),
    tunable!(
        "chirp.amplitude_deg_s"[2],
        Some("FC_CHIRP_R"),
        "deg/s",
        Range::closed(0.0, 180.0),
        "Peak yaw-rate excitation",
        field!(chirp.amplitude_deg_s[2])
    ),
    tunable!(
        "chirp.frequency_min_hz",
        None,
        "Hz",
        Range::above(0.0, 20.0).below("chirp.frequency_max_hz"),
        "Where the sweep starts",
        field!(chirp.frequency_min_hz)
    ),
    tunable!(
        "chirp.frequency_max_hz",
        None,
        "Hz",
        Range::above(0.0, 20.0),
        "Where the sweep ends (at most 20 Hz: the telemetry's reach)",
        field!(chirp.frequency_max_hz)
    ),
    tunable!(
        "chirp.duration_s",
        None,
        "s",
        Range::closed(0.5, 60.0),
        "One chirp; the paper's is 2.5 s",
        field!(chirp.duration_s)
    ),
    tunable!(
        "schedule.trim_m_s"[0],
        None,
        "m/s",
        Range::closed(0.0, 10.0),
        "Largest random velocity trim north a chirp rides on",
        field!(schedule.trim_m_s[0])
    ),
    tunable!(
        "schedule.trim_m_s"[1],
        None,
        "m/s",
        Range::closed(0.0, 10.0),
        "Largest trim east",
        field!(schedule.trim_m_s[1])
    ),
    tunable!(
        "schedule.trim_m_s"[2],
        None,
        "m/s",
        Range::closed(0.0, 10.0),
        "Largest trim down",
        field!(schedule.trim_m_s[2])
    ),
    tunable!(
        "schedule.settle_s",
        None,
        "s",
        Range::closed(0.0, 60.0),
        "Time settled at the origin before the next chirp",
        field!(schedule.settle_s)
    ),
    tunable!(
        "schedule.max_return_s",
        None,
        "s",
        Range::closed(1.0, 120.0),
        "Longest a return to the origin may take before the next chirp starts anyway",
        field!(schedule.max_return_s)
    ),
    tunable!(
        "envelope.max_tilt_deg",
        Some("FC_MAX_TILT"),
        "deg",
        Range::closed(5.0, 80.0),
        "Largest roll or pitch",
        field!(envelope.max_tilt_deg)
    ),
    tunable!(
        "envelope.max_rate_command_deg_s",
        Some("FC_MAX_RATE"),
        "deg/s",
        Range::closed(10.0, 720.0),
        "Largest body rate falcon-companion will command",
        field!(envelope.max_rate_command_deg_s)
    ),
    tunable!(
        "envelope.max_rate_deg_s",
        None,
        "deg/s",
        Range::closed(10.0, 1000.0),
        "Largest body rate measured",
        field!(envelope.max_rate_deg_s)
    ),
    tunable!(
        "envelope.min_height_m",
        Some("FC_MIN_HGT"),
        "m",
        Range::closed(0.5, 120.0).below("envelope.max_height_m"),
        "Lowest height above the origin",
        field!(envelope.min_height_m)
    ),
    tunable!(
        "envelope.max_height_m",
        Some("FC_MAX_HGT"),
        "m",
        Range::closed(1.0, 120.0),
        "Highest height above the origin (120 m: the usual legal ceiling)",
        field!(envelope.max_height_m)
    ),
    tunable!(
        "envelope.max_distance_m",
        Some("FC_MAX_DIST"),
        "m",
        Range::closed(1.0, 500.0),
        "Largest horizontal distance from the origin",
        field!(envelope.max_distance_m)
    ),
    tunable!(
        "envelope.max_speed_m_s",
        Some("FC_MAX_SPEED"),
        "m/s",
        Range::closed(0.5, 30.0),
        "Largest speed",
        field!(envelope.max_speed_m_s)
    ),
    tunable!(
        "envelope.max_telemetry_age_s",
        None,
        "s",
        Range::closed(0.05, 2.0),
        "Telemetry older than this (vehicle time) is stale",
        field!(envelope.max_telemetry_age_s)
    ),
    tunable!(
        "envelope.recover_after_s",
        None,
        "s",
        Range::closed(0.0, 60.0),
        "Re-engage only after this long calm inside the tighter envelope",
        field!(envelope.recover_after_s)
    ),
    tunable!(
        "envelope.hysteresis",
        None,
        "",
        Range::above(0.0, 1.0),
        "The tighter envelope for re-engaging, as a share of each limit",
        field!(envelope.hysteresis)
    ),
    tunable!(
        "run.fill_s",
        None,
        "s",
        Range::above(0.0, EVERY),
        "Seconds of chirps that fill the replay before training starts",
        field!(run.fill_s)
    ),
    tunable!(
        "run.updates",
        None,
        "",
        Range::whole(1.0, EVERY),
        "Gradient updates per world model",
        field!(run.updates as u64)
    ),
    tunable!(
        "run.checkpoint_every",
        None,
        "",
        Range::whole(0.0, EVERY),
        "Save a checkpoint every this many updates (0: only at the end)",
        field!(run.checkpoint_every as u64)
    ),
];

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ranges_read_as_people_write_them() {
        assert_eq!(Range::closed(5.0, 80.0).to_string(), "5..=80");
        assert_eq!(Range::above(0.0, 1.0).to_string(), "above 0, at most 1");
        assert_eq!(Range::whole(1.0, EVERY).to_string(), "at least 1");
        assert!(!Range::whole(1.0, 255.0).contains(1.5));
        assert!(!Range::above(0.0, 1.0).contains(0.0));
        assert!(!Range::closed(0.0, 1.0).contains(f64::NAN));
    }

    #[test]
    fn the_defaults_are_in_range_and_every_accessor_round_trips() {
        let mut config = Config::default();
        check(&config).unwrap();
        for tunable in &TUNABLES {
            let value = tunable.range.min.max(1.0).min(tunable.range.max);
            tunable.set(&mut config, value);
            assert_eq!(tunable.get(&config), value, "{}", tunable.name());
        }
    }

    #[test]
    fn relations_are_checked_both_ways() {
        let mut config = Config::default();
        config.envelope.min_height_m = 40.0;
        let error = check(&config).unwrap_err();
        assert!(
            error.to_string().contains("below envelope.max_height_m"),
            "{error}"
        );
        let mut config = Config::default();
        config.envelope.max_height_m = 1.2;
        assert!(check(&config).is_err(), "max below the default min");
    }

    #[test]
    fn parameter_names_fit_mavlink_and_are_unique() {
        let names: Vec<&str> = params().filter_map(|t| t.param).collect();
        assert!(names.iter().all(|n| n.len() <= 16));
        let mut unique = names.clone();
        unique.sort_unstable();
        unique.dedup();
        assert_eq!(unique.len(), names.len());
    }
}
