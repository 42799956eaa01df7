//! `replay export --parquet`: the transitions as a Parquet file, one row per transition,
//! the same columns as the CSV export, for pandas and polars.

use std::fs::File;
use std::path::Path;
use std::sync::Arc;

use parquet::data_type::{BoolType, ByteArray, ByteArrayType, DoubleType, Int32Type};
use parquet::file::properties::WriterProperties;
use parquet::file::writer::SerializedFileWriter;
use parquet::schema::parser::parse_message_type;

use super::{FLAG_COLUMNS, Transition, VALUE_COLUMNS};

#[derive(Debug, thiserror::Error)]
#[error("cannot write the Parquet file {path}: {reason}")]
pub struct ParquetError {
    pub path: String,
    pub reason: String,
}

/// Writes `transitions` to `path` as one row group.
///
/// # Errors
/// [`ParquetError`] for I/O or encoding failures.
pub fn write(path: &Path, transitions: &[Transition]) -> Result<(), ParquetError> {
    let fail = |reason: String| ParquetError {
        path: path.display().to_string(),
        reason,
    };
    let mut schema = String::from("message transition {\n");
    for name in VALUE_COLUMNS {
        schema.push_str(&format!("  REQUIRED DOUBLE {name};\n"));
    }
    schema.push_str("  REQUIRED BYTE_ARRAY source (UTF8);\n  REQUIRED INT32 segment;\n");
    for name in FLAG_COLUMNS {
        schema.push_str(&format!("  REQUIRED BOOLEAN {name};\n"));
    }
    schema.push_str("}\n");
    let schema = Arc::new(parse_message_type(&schema).map_err(|e| fail(e.to_string()))?);
    let file = File::create(path).map_err(|e| fail(e.to_string()))?;
    let mut writer =
        SerializedFileWriter::new(file, schema, Arc::new(WriterProperties::builder().build()))
            .map_err(|e| fail(e.to_string()))?;
    let mut group = writer.next_row_group().map_err(|e| fail(e.to_string()))?;
    let mut index = 0;
    while let Some(mut column) = group.next_column().map_err(|e| fail(e.to_string()))? {
        let written = if index < VALUE_COLUMNS.len() {
            let values: Vec<f64> = transitions.iter().map(|t| t.values()[index]).collect();
            column
                .typed::<DoubleType>()
                .write_batch(&values, None, None)
        } else if index == VALUE_COLUMNS.len() {
            let values: Vec<ByteArray> = transitions
                .iter()
                .map(|t| ByteArray::from(t.source.name()))
                .collect();
            column
                .typed::<ByteArrayType>()
                .write_batch(&values, None, None)
        } else if index == VALUE_COLUMNS.len() + 1 {
            let values: Vec<i32> = transitions.iter().map(|t| t.segment as i32).collect();
            column.typed::<Int32Type>().write_batch(&values, None, None)
        } else {
            let flag = index - VALUE_COLUMNS.len() - 2;
            let values: Vec<bool> = transitions.iter().map(|t| t.flags()[flag]).collect();
            column.typed::<BoolType>().write_batch(&values, None, None)
        };
        written.map_err(|e| fail(e.to_string()))?;
        column.close().map_err(|e| fail(e.to_string()))?;
        index += 1;
    }
    group.close().map_err(|e| fail(e.to_string()))?;
    writer.close().map_err(|e| fail(e.to_string()))?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::replay::Source;
    use parquet::file::reader::{FileReader, SerializedFileReader};

    #[test]
    fn writes_every_transition_with_its_columns() {
        let path =
            std::env::temp_dir().join(format!("falcon-parquet-{}.parquet", std::process::id()));
        let transitions: Vec<Transition> = (0..100)
            .map(|i| Transition {
                time_s: f64::from(i) * 0.05,
                state: [f64::from(i); 12],
                action: [0.1, 0.2, 0.3, 0.5],
                dt_s: 0.05,
                source: Source::Chirp,
                segment: (i / 50) as u32,
                measured: crate::telemetry::Measured::ALL,
                saturated: i % 2 == 1,
            })
            .collect();
        write(&path, &transitions).unwrap();
        let reader = SerializedFileReader::new(File::open(&path).unwrap()).unwrap();
        let meta = reader.metadata();
        assert_eq!(meta.file_metadata().num_rows(), 100);
        assert_eq!(meta.file_metadata().schema_descr().num_columns(), 25);
        std::fs::remove_file(&path).unwrap();
    }
}
