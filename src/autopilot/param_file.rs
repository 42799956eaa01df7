//! Parameter files as the ground stations save them: PX4's `.params` (QGroundControl:
//! `vehicle-id<TAB>component-id<TAB>NAME<TAB>value<TAB>type`) and ArduPilot's `.parm`
//! (Mission Planner and MAVProxy: `NAME,value` or `NAME value`). Lines starting with `#`
//! are comments; the comment just above a parameter is kept as its reason, so `check` can
//! say why a value matters.

use std::path::Path;

use super::Flavour;

/// MAV_PARAM_TYPE_INT32 in a `.params` file: PX4 sends these bit-cast in the float.
const PX4_INT32: u32 = 6;

#[derive(Debug, Clone, PartialEq)]
pub struct FileParam {
    pub name: String,
    pub value: f64,
    /// PX4 int32 (decoded from the float's bits on the wire).
    pub integer: bool,
    /// The comment above it in the file.
    pub why: String,
}

#[derive(Debug, Clone, PartialEq)]
pub struct ParamFile {
    pub flavour: Flavour,
    pub params: Vec<FileParam>,
}

#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ParamFileError {
    #[error("cannot read {0}: {1}")]
    Read(String, String),
    #[error("{file} line {line}: {why}")]
    Line {
        file: String,
        line: usize,
        why: String,
    },
    #[error(
        "{0}: not a parameter file (PX4 .params from QGroundControl, or ArduPilot .parm from Mission Planner)"
    )]
    Unknown(String),
}

/// Reads `path`; the extension says which autopilot (`.params` PX4, `.parm` ArduPilot).
///
/// # Errors
/// [`ParamFileError`] naming the file and line.
pub fn read(path: &Path) -> Result<ParamFile, ParamFileError> {
    let shown = path.display().to_string();
    let flavour = match path.extension().and_then(|e| e.to_str()) {
        Some("params") => Flavour::Px4,
        Some("parm" | "param") => Flavour::Ardupilot,
        _ => return Err(ParamFileError::Unknown(shown)),
    };
    let text = std::fs::read_to_string(path)
        .map_err(|e| ParamFileError::Read(shown.clone(), e.to_string()))?;
    parse(&text, flavour, &shown)
}

/// Parses the text of a parameter file.
///
/// # Errors
/// [`ParamFileError::Line`] for a malformed line.
pub fn parse(text: &str, flavour: Flavour, file: &str) -> Result<ParamFile, ParamFileError> {
    let mut params = Vec::new();
    let mut why = Vec::new();
    for (index, raw) in text.lines().enumerate() {
        let line = raw.trim();
        if line.is_empty() {
            why.clear();
            continue;
        }
        if let Some(comment) = line.strip_prefix('#') {
            why.push(comment.trim().to_owned());
            continue;
        }
        let bad = |why: &str| ParamFileError::Line {
            file: file.to_owned(),
            line: index + 1,
            why: why.to_owned(),
        };
        let (name, value, integer) = match flavour {
            Flavour::Px4 => {
                let fields: Vec<&str> = line.split('\t').map(str::trim).collect();
                if fields.len() != 5 {
                    return Err(bad(
                        "expected vehicle-id, component-id, name, value and type, tab-separated",
                    ));
                }
                let kind: u32 = fields[4]
                    .parse()
                    .map_err(|_| bad("the type is not a number"))?;
                (fields[2], fields[3], kind == PX4_INT32)
            }
            Flavour::Ardupilot => {
                let mut fields = line.split([',', ' ', '\t']).filter(|f| !f.is_empty());
                let (Some(name), Some(value)) = (fields.next(), fields.next()) else {
                    return Err(bad("expected NAME,value"));
                };
                (name, value, false)
            }
        };
        let value: f64 = value
            .parse()
            .map_err(|_| bad(&format!("{name}: the value {value:?} is not a number")))?;
        if name.is_empty() || name.len() > 16 {
            return Err(bad("a parameter name is 1 to 16 characters"));
        }
        params.push(FileParam {
            name: name.to_owned(),
            value,
            integer,
            why: why.join(" "),
        });
        why.clear();
    }
    Ok(ParamFile { flavour, params })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn both_shipped_files_parse_with_a_reason_for_every_parameter() {
        let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("firmware-params");
        for (file, flavour) in [
            ("px4-companion.params", Flavour::Px4),
            ("ardupilot-companion.parm", Flavour::Ardupilot),
        ] {
            let parsed = read(&root.join(file)).unwrap();
            assert_eq!(parsed.flavour, flavour);
            assert!(parsed.params.len() >= 5, "{file}");
            for p in &parsed.params {
                assert!(
                    !p.why.is_empty(),
                    "{file}: {} has no comment saying why",
                    p.name
                );
            }
        }
        let px4 = read(&root.join("px4-companion.params")).unwrap();
        let baud = px4
            .params
            .iter()
            .find(|p| p.name == "SER_TEL2_BAUD")
            .unwrap();
        assert_eq!(baud.value, 921_600.0);
        assert!(baud.integer);
    }

    #[test]
    fn a_malformed_line_is_named() {
        let error = parse(
            "# why\n1\t1\tCOM_OF_LOSS_T\tone\t9\n",
            Flavour::Px4,
            "x.params",
        )
        .unwrap_err()
        .to_string();
        assert!(
            error.contains("x.params line 2") && error.contains("one"),
            "{error}"
        );
        let parsed = parse(
            "GUID_OPTIONS,8\nGUID_TIMEOUT 1\n",
            Flavour::Ardupilot,
            "a.parm",
        )
        .unwrap();
        assert_eq!(parsed.params[1].value, 1.0);
    }
}
