use super::*;
use std::path::Path;

fn env(pairs: &[(&str, &str)]) -> Vec<(String, String)> {
    pairs
        .iter()
        .map(|(k, v)| ((*k).to_owned(), (*v).to_owned()))
        .collect()
}

#[test]
fn the_shipped_config_file_is_the_defaults() {
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("deploy/config.toml");
    let shipped = Config::load(Some(&path), env(&[])).unwrap();
    let defaults = Config {
        connect: "serial:/dev/ttyAMA0:921600".to_owned(),
        data_dir: PathBuf::from("/var/lib/falcon-companion"),
        ..Config::default()
    };
    assert_eq!(
        shipped, defaults,
        "deploy/config.toml must show every default"
    );
    Config::default().validate().unwrap();
}

/// Each tunable's comment in deploy/config.toml states the range the code enforces.
#[test]
fn the_shipped_config_file_documents_every_range_the_code_enforces() {
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("deploy/config.toml");
    let text = std::fs::read_to_string(path).unwrap();
    let lines: Vec<&str> = text.lines().collect();
    for tunable in &tunables::TUNABLES {
        let (section, key) = tunable.key.split_once('.').unwrap();
        let start = lines
            .iter()
            .position(|l| *l == format!("[{section}]"))
            .unwrap_or_else(|| panic!("no [{section}] in deploy/config.toml"));
        let at = start
            + lines[start..]
                .iter()
                .position(|l| l.starts_with(&format!("{key} = ")))
                .unwrap_or_else(|| panic!("no {} in deploy/config.toml", tunable.key));
        let comment: String = lines[..at]
            .iter()
            .rev()
            .take_while(|l| l.starts_with('#'))
            .copied()
            .collect::<Vec<_>>()
            .join(" ");
        let range = format!("({}", tunable.range);
        assert!(
            comment.contains(&range),
            "deploy/config.toml: the comment on {} should state {range}), it says: {comment}",
            tunable.key
        );
    }
}

#[test]
fn a_system_id_of_zero_is_refused_and_foreign_falcon_variables_are_ignored() {
    let error = Config::load(None, env(&[("FALCON_LINK_SYSTEM_ID", "0")])).unwrap_err();
    assert!(error.to_string().contains("link.system_id = 0"), "{error}");
    let config = Config::load(None, env(&[("FALCON_HOME", "/opt/falcon")])).unwrap();
    assert_eq!(config, Config::default());
}

#[test]
fn the_environment_overrides_the_file_and_names_a_bad_variable() {
    let config = Config::load(
        None,
        env(&[
            ("FALCON_ENVELOPE_MAX_TILT_DEG", "30"),
            ("FALCON_CONNECT", "udp:0.0.0.0:14540"),
            ("FALCON_RUN_MODELS", "[\"rnn\"]"),
            ("FALCON_LOG", "debug"),
        ]),
    )
    .unwrap();
    assert_eq!(config.envelope.max_tilt_deg, 30.0);
    assert_eq!(config.connect, "udp:0.0.0.0:14540");
    assert_eq!(config.run.models, vec![ModelKind::Rnn]);
    assert!((config.limits().max_tilt_rad - 30f64.to_radians()).abs() < 1e-12);

    let error = Config::load(None, env(&[("FALCON_ENVELOPE_MAX_TILT", "30")])).unwrap_err();
    let text = error.to_string();
    assert!(
        text.contains("FALCON_ENVELOPE_MAX_TILT") && text.contains("max_tilt"),
        "{text}"
    );
}

#[test]
fn unknown_keys_and_values_out_of_range_are_named() {
    let scratch = crate::scratch::Scratch::new("falcon-config-");
    let dir = scratch.path();
    let path = dir.join("bad.toml");
    std::fs::write(&path, "[envelope]\nmax_tilt = 30\n").unwrap();
    let text = Config::load(Some(&path), env(&[])).unwrap_err().to_string();
    assert!(
        text.contains("max_tilt") && text.contains("bad.toml"),
        "{text}"
    );
    std::fs::write(&path, "[envelope]\nmax_tilt_deg = 95\n").unwrap();
    let text = Config::load(Some(&path), env(&[])).unwrap_err().to_string();
    assert!(
        text.contains("envelope.max_tilt_deg = 95") && text.contains("5..=80"),
        "{text}"
    );
    std::fs::write(&path, "connect = \"udp:localhost\"\n").unwrap();
    let text = Config::load(Some(&path), env(&[])).unwrap_err().to_string();
    assert!(text.contains("connect"), "{text}");
}

#[cfg(unix)]
#[test]
fn a_signing_key_readable_by_others_is_refused() {
    use std::os::unix::fs::PermissionsExt;
    let scratch = crate::scratch::Scratch::new("falcon-key-");
    let dir = scratch.path();
    let key = dir.join("signing.key");
    std::fs::write(&key, "ab".repeat(32)).unwrap();
    std::fs::set_permissions(&key, std::fs::Permissions::from_mode(0o644)).unwrap();
    let mut config = Config::default();
    config.link.signing_key_file = key.clone();
    let text = config.validate().unwrap_err().to_string();
    assert!(text.contains("chmod 600") && text.contains("644"), "{text}");
    std::fs::set_permissions(&key, std::fs::Permissions::from_mode(0o600)).unwrap();
    assert_eq!(config.signing_key().unwrap(), Some([0xab; 32]));
    std::fs::write(&key, "short").unwrap();
    assert!(
        config
            .signing_key()
            .unwrap_err()
            .to_string()
            .contains("32 bytes")
    );
    config.link.signing_key_file = dir.join("missing.key");
    assert!(
        config
            .validate()
            .unwrap_err()
            .to_string()
            .contains("cannot read")
    );
}
