//! Loading: the built-in defaults, then the file, then the `FALCON_*` variables, each
//! layer checked for unknown keys as it is laid on, so an error names where the key came
//! from.

use std::path::Path;

use super::{Config, ConfigError};

/// The file's sections, as `FALCON_<SECTION>_<KEY>` names them.
const SECTIONS: [&str; 10] = [
    "link", "replay", "chirp", "schedule", "envelope", "run", "serve", "flight", "vehicle",
    "policy",
];

/// Variables that are the process's, not configuration keys (the last is a debug
/// build's fault injection for the watchdog's test).
const NOT_KEYS: [&str; 4] = [
    "FALCON_LOG",
    "FALCON_CONFIG",
    "FALCON_BIN",
    "FALCON_DEBUG_STALL_TRAINER",
];

impl Config {
    /// Defaults, then `file` (when given), then the `FALCON_*` variables of `env`; validated.
    ///
    /// # Errors
    /// [`ConfigError`] naming the file, variable or key at fault.
    pub fn load(
        file: Option<&Path>,
        env: impl IntoIterator<Item = (String, String)>,
    ) -> Result<Self, ConfigError> {
        let mut table = match file {
            Some(path) => {
                let text = std::fs::read_to_string(path).map_err(|source| ConfigError::Read {
                    path: path.to_owned(),
                    source,
                })?;
                text.parse::<toml::Table>()
                    .map_err(|e| ConfigError::Parse {
                        origin: path.display().to_string(),
                        message: e.to_string(),
                    })?
            }
            None => toml::Table::new(),
        };
        let origin = file.map_or_else(|| "the defaults".to_owned(), |p| p.display().to_string());
        // Unknown keys in the file are named with the file.
        Self::from_table(table.clone(), &origin)?;
        let mut env: Vec<(String, String)> = env
            .into_iter()
            .filter(|(k, _)| k.starts_with("FALCON_") && !NOT_KEYS.contains(&k.as_str()))
            .collect();
        env.sort();
        for (name, value) in env {
            let Some((section, key)) = Self::key_of(&name) else {
                // FALCON_HOME and the like belong to someone else: a misspelt key of a
                // known section still stops start-up (below), this only gets a warning.
                tracing::warn!(
                    variable = %name,
                    "ignored: FALCON_ variables name a config section ({}) or connect/data_dir",
                    SECTIONS.join(", ")
                );
                continue;
            };
            // A value is read as TOML (numbers, booleans, arrays), else as a plain string.
            let parsed = format!("v = {value}")
                .parse::<toml::Table>()
                .ok()
                .and_then(|mut t| t.remove("v"))
                .unwrap_or(toml::Value::String(value.clone()));
            match section {
                Some(section) => {
                    let entry = table
                        .entry(section)
                        .or_insert_with(|| toml::Value::Table(toml::Table::new()));
                    if let toml::Value::Table(t) = entry {
                        t.insert(key, parsed);
                    }
                }
                None => {
                    table.insert(key, parsed);
                }
            }
            Self::from_table(table.clone(), &format!("environment variable {name}"))?;
        }
        let config = Self::from_table(table, &origin)?;
        config.validate()?;
        Ok(config)
    }

    fn from_table(table: toml::Table, origin: &str) -> Result<Self, ConfigError> {
        let mut unknown = None;
        let config: Self = serde_ignored::deserialize(toml::Value::Table(table), |path| {
            unknown.get_or_insert_with(|| path.to_string());
        })
        .map_err(|e| ConfigError::Parse {
            origin: origin.to_owned(),
            message: e.to_string().trim().to_owned(),
        })?;
        match unknown {
            Some(key) => Err(ConfigError::UnknownKey {
                origin: origin.to_owned(),
                key,
            }),
            None => Ok(config),
        }
    }

    /// `FALCON_ENVELOPE_MAX_TILT_DEG` -> (Some("envelope"), "max_tilt_deg").
    fn key_of(name: &str) -> Option<(Option<String>, String)> {
        let rest = name.strip_prefix("FALCON_")?.to_lowercase();
        for section in SECTIONS {
            if let Some(key) = rest.strip_prefix(&format!("{section}_")) {
                return Some((Some(section.to_owned()), key.to_owned()));
            }
        }
        let top_level = ["connect", "data_dir"].contains(&rest.as_str());
        top_level.then_some((None, rest))
    }
}
