use super::*;

#[test]
fn ranges_read_as_people_write_them() {
    assert_eq!(Range::closed(5.0, 80.0).to_string(), "5..=80");
    assert_eq!(Range::above(0.0, 1.0).to_string(), "above 0, at most 1");
    assert_eq!(Range::whole(1.0, f64::INFINITY).to_string(), "at least 1");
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
