//! `replay export --csv`: the transitions as CSV, one row per transition, with the columns
//! and values of the Parquet export.

use std::io::Write;

use super::{FLAG_COLUMNS, Transition, VALUE_COLUMNS};

/// Writes a header and one row per transition to `out`.
///
/// # Errors
/// [`csv::Error`] if `out` cannot be written.
pub fn write(out: impl Write, transitions: &[Transition]) -> Result<(), csv::Error> {
    let mut writer = csv::Writer::from_writer(out);
    let header = VALUE_COLUMNS.iter().chain(&["source", "segment"]);
    writer.write_record(header.chain(&FLAG_COLUMNS))?;
    for t in transitions {
        let mut row: Vec<String> = t.values().iter().map(f64::to_string).collect();
        row.push(t.source.name().to_owned());
        row.push(t.segment.to_string());
        row.extend(t.flags().iter().map(bool::to_string));
        writer.write_record(&row)?;
    }
    writer.flush()?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::replay::Source;
    use crate::telemetry::Measured;

    #[test]
    fn rows_carry_the_parquet_values_and_the_source_by_name() {
        let t = Transition {
            time_s: 1.5,
            state: [0.25; 12],
            action: [0.1, 0.0, 0.0, 0.5],
            dt_s: 0.05,
            source: Source::Chirp,
            segment: 3,
            measured: {
                let mut measured = Measured::ALL;
                measured.set(Measured::HORIZONTAL, false);
                measured
            },
            saturated: true,
        };
        let mut out = Vec::new();
        write(&mut out, &[t]).unwrap();
        let text = String::from_utf8(out).unwrap();
        let mut lines = text.lines();
        assert!(
            lines
                .next()
                .unwrap()
                .ends_with("thrust,dt_s,source,segment,position_measured,velocity_measured,attitude_measured,rates_measured,saturated")
        );
        let row: Vec<&str> = lines.next().unwrap().split(',').collect();
        assert_eq!(row.len(), 25);
        assert_eq!(
            (row[0], row[17], row[18], row[19]),
            ("1.5", "0.05", "chirp", "3")
        );
        assert_eq!(row[20..], ["false", "true", "true", "true", "true"]);
    }
}
