//! PX4 ULog import: the attitude, angular velocity, local position and rate/thrust
//! setpoint topics, old and new schemas, resampled onto the model grid like telemetry.
//!
//! ULog: a 16-byte header ("ULog" magic, version, start time), then messages of
//! `u16 size, u8 type, payload`. `F` defines a topic's fields, `A` subscribes a topic
//! instance to an id, `D` carries one sample (a u16 id, then the fields packed in
//! definition order, trailing padding dropped). Everything else is skipped.

use std::collections::HashMap;
use std::path::Path;

use nalgebra::{Quaternion, UnitQuaternion, Vector3};

use super::{Builder, ImportError, ImportReport};
use crate::replay::Transition;
use crate::telemetry::{Action, GridPoint, Intake, Observation, Rank};

const MAGIC: [u8; 7] = [0x55, 0x4c, 0x6f, 0x67, 0x01, 0x12, 0x35];

#[derive(Debug, Clone)]
struct Field {
    kind: String,
    name: String,
    count: usize,
}

/// A topic's layout: field name -> (byte offset, element type).
#[derive(Debug, Clone, Default)]
struct Layout {
    fields: HashMap<String, (usize, String)>,
}

fn primitive_size(kind: &str) -> Option<usize> {
    Some(match kind {
        "int8_t" | "uint8_t" | "bool" | "char" => 1,
        "int16_t" | "uint16_t" => 2,
        "int32_t" | "uint32_t" | "float" => 4,
        "int64_t" | "uint64_t" | "double" => 8,
        _ => return None,
    })
}

fn parse_format(text: &str) -> Option<(String, Vec<Field>)> {
    let (name, rest) = text.split_once(':')?;
    let fields = rest
        .split(';')
        .filter(|f| !f.trim().is_empty())
        .filter_map(|f| {
            let (kind, name) = f.trim().split_once(' ')?;
            let (kind, count) = match kind.split_once('[') {
                Some((k, n)) => (k.to_owned(), n.trim_end_matches(']').parse().ok()?),
                None => (kind.to_owned(), 1),
            };
            Some(Field {
                kind,
                name: name.to_owned(),
                count,
            })
        })
        .collect();
    Some((name.to_owned(), fields))
}

/// Size of a type, nested formats included (None for an unknown type).
fn type_size(kind: &str, formats: &HashMap<String, Vec<Field>>, depth: usize) -> Option<usize> {
    if let Some(size) = primitive_size(kind) {
        return Some(size);
    }
    if depth > 8 {
        return None;
    }
    formats
        .get(kind)?
        .iter()
        .map(|f| type_size(&f.kind, formats, depth + 1).map(|s| s * f.count))
        .sum()
}

fn layout(fields: &[Field], formats: &HashMap<String, Vec<Field>>) -> Option<Layout> {
    let mut out = Layout::default();
    let mut offset = 0;
    for f in fields {
        let size = type_size(&f.kind, formats, 0)?;
        if f.count == 1 {
            out.fields.insert(f.name.clone(), (offset, f.kind.clone()));
        } else {
            for i in 0..f.count {
                out.fields.insert(
                    format!("{}[{i}]", f.name),
                    (offset + i * size, f.kind.clone()),
                );
            }
        }
        offset += size * f.count;
    }
    Some(out)
}

impl Layout {
    fn read(&self, payload: &[u8], name: &str) -> Option<f64> {
        let (offset, kind) = self.fields.get(name)?;
        let bytes = payload.get(*offset..*offset + primitive_size(kind)?)?;
        Some(match kind.as_str() {
            "float" => f64::from(f32::from_le_bytes(bytes.try_into().ok()?)),
            "double" => f64::from_le_bytes(bytes.try_into().ok()?),
            "uint64_t" => u64::from_le_bytes(bytes.try_into().ok()?) as f64,
            "int64_t" => i64::from_le_bytes(bytes.try_into().ok()?) as f64,
            "uint32_t" => f64::from(u32::from_le_bytes(bytes.try_into().ok()?)),
            "int32_t" => f64::from(i32::from_le_bytes(bytes.try_into().ok()?)),
            "uint16_t" => f64::from(u16::from_le_bytes(bytes.try_into().ok()?)),
            "int16_t" => f64::from(i16::from_le_bytes(bytes.try_into().ok()?)),
            "uint8_t" | "bool" | "char" => f64::from(bytes[0]),
            "int8_t" => f64::from(bytes[0] as i8),
            _ => return None,
        })
    }
}

/// One sample of a topic: its timestamp \[us] and a reader of its fields.
struct Row<'a> {
    topic: &'a str,
    layout: &'a Layout,
    payload: &'a [u8],
}

impl Row<'_> {
    fn get(&self, name: &str) -> Option<f64> {
        self.layout.read(self.payload, name)
    }
}

const TOPICS: [&str; 9] = [
    "vehicle_attitude",
    "vehicle_angular_velocity",
    "vehicle_local_position",
    "vehicle_rates_setpoint",
    "vehicle_thrust_setpoint",
    "vehicle_status",
    "actuator_armed",
    "vehicle_land_detected",
    "actuator_motors",
];

/// A motor command at or above this is at its limit (PX4's actuator_motors: 0..1).
const MOTOR_LIMIT: f64 = 0.99;

/// State carried between rows while converting to telemetry messages.
#[derive(Default)]
struct Converter {
    has_angular_velocity: bool,
    thrust_from_topic: Option<f64>,
    /// Whether a motor was at its limit, by the last actuator_motors row (taken by the
    /// importer for the transitions).
    motors_saturated: Option<bool>,
    armed: Option<bool>,
    /// The land detector's verdict: armed on the ground is not flight.
    landed: Option<bool>,
}

impl Converter {
    /// The observations a row stands for.
    fn observations(&mut self, row: &Row, time_s: f64) -> Vec<Observation> {
        let f = |name: &str| row.get(name);
        match row.topic {
            "vehicle_attitude" => {
                let Some(q) = (|| Some([f("q[0]")?, f("q[1]")?, f("q[2]")?, f("q[3]")?]))() else {
                    return Vec::new();
                };
                let attitude =
                    UnitQuaternion::from_quaternion(Quaternion::new(q[0], q[1], q[2], q[3]));
                // The old schema carries the rates too; the new one has its own topic, at
                // its own rate.
                match (f("rollspeed"), f("pitchspeed"), f("yawspeed")) {
                    (Some(p), Some(q), Some(r)) if !self.has_angular_velocity => {
                        vec![Observation::Attitude {
                            time_s,
                            attitude,
                            rates_rad_s: Vector3::new(p, q, r),
                            rank: Rank::Best,
                        }]
                    }
                    _ => vec![Observation::Orientation {
                        time_s,
                        attitude,
                        rank: Rank::Best,
                    }],
                }
            }
            "vehicle_angular_velocity" => {
                self.has_angular_velocity = true;
                match (f("xyz[0]"), f("xyz[1]"), f("xyz[2]")) {
                    (Some(p), Some(q), Some(r)) => vec![Observation::Rates {
                        time_s,
                        rates_rad_s: Vector3::new(p, q, r),
                        rank: Rank::Best,
                    }],
                    _ => Vec::new(),
                }
            }
            "actuator_motors" => {
                // Unused outputs are NaN.
                let commands = (0..12).filter_map(|i| f(&format!("control[{i}]")));
                self.motors_saturated =
                    Some(commands.filter(|c| c.is_finite()).any(|c| c >= MOTOR_LIMIT));
                Vec::new()
            }
            "vehicle_local_position" => match (f("x"), f("y"), f("z"), f("vx"), f("vy"), f("vz")) {
                (Some(x), Some(y), Some(z), Some(vx), Some(vy), Some(vz)) => {
                    vec![Observation::Position {
                        time_s,
                        position_ned_m: Vector3::new(x, y, z),
                        velocity_ned_m_s: Vector3::new(vx, vy, vz),
                        rank: Rank::Best,
                    }]
                }
                _ => Vec::new(),
            },
            "vehicle_thrust_setpoint" => {
                // FRD thrust: negative z is up.
                self.thrust_from_topic = f("xyz[2]").map(|z| -z);
                Vec::new()
            }
            "vehicle_rates_setpoint" => {
                // Old schema: `thrust` (0..1). Newer: `thrust_body` (FRD, negative z up), or
                // the separate vehicle_thrust_setpoint topic.
                let thrust = f("thrust")
                    .or_else(|| f("thrust_body[2]").map(|z| -z))
                    .or(self.thrust_from_topic);
                match (f("roll"), f("pitch"), f("yaw"), thrust) {
                    (Some(p), Some(q), Some(r), Some(thrust)) => vec![Observation::Applied {
                        time_s,
                        action: Action {
                            rates_rad_s: Vector3::new(p, q, r),
                            thrust,
                        },
                    }],
                    _ => Vec::new(),
                }
            }
            "vehicle_status" => {
                // arming_state 2 is ARMED in every PX4 release that logs it.
                if let Some(state) = row.get("arming_state") {
                    self.armed = Some(state as u8 == 2);
                }
                Vec::new()
            }
            "actuator_armed" => {
                if let Some(armed) = row.get("armed") {
                    self.armed = Some(armed != 0.0);
                }
                Vec::new()
            }
            "vehicle_land_detected" => {
                if let Some(landed) = row.get("landed") {
                    self.landed = Some(landed != 0.0);
                }
                Vec::new()
            }
            _ => Vec::new(),
        }
    }
}

/// Reads a ULog into transitions.
///
/// # Errors
/// [`ImportError`] if the file cannot be read or is not a ULog.
pub fn import(
    path: &Path,
    first_segment: u32,
) -> Result<(Vec<Transition>, ImportReport), ImportError> {
    let (name, bytes) = super::read(path)?;
    if bytes.len() < 16 || bytes[..7] != MAGIC {
        return Err(ImportError::Format {
            path: name,
            reason: "not a ULog file (bad magic); PX4 logs start with \"ULog\"".to_owned(),
        });
    }
    let mut formats: HashMap<String, Vec<Field>> = HashMap::new();
    let mut layouts: HashMap<String, Layout> = HashMap::new();
    let mut subscriptions: HashMap<u16, String> = HashMap::new();
    let mut converter = Converter::default();
    let mut intake = Intake::new();
    let mut builder = Builder::new(first_segment);
    let mut rows_seen: HashMap<&'static str, usize> = HashMap::new();
    let mut truncated = false;
    // Timestamps count from the log's start (SITL logs use the Unix epoch, which does not
    // fit time_boot_ms).
    let start_us = u64::from_le_bytes(bytes[8..16].try_into().expect("8 bytes"));
    let mut at = 16;
    while at + 3 <= bytes.len() {
        let size = usize::from(u16::from_le_bytes([bytes[at], bytes[at + 1]]));
        let kind = bytes[at + 2];
        let Some(payload) = bytes.get(at + 3..at + 3 + size) else {
            truncated = true;
            break;
        };
        at += 3 + size;
        match kind {
            b'F' => {
                if let Some((topic, fields)) =
                    std::str::from_utf8(payload).ok().and_then(parse_format)
                {
                    formats.insert(topic, fields);
                }
            }
            b'A' if payload.len() > 3 => {
                let multi_id = payload[0];
                let id = u16::from_le_bytes([payload[1], payload[2]]);
                let topic = String::from_utf8_lossy(&payload[3..]).into_owned();
                if multi_id == 0
                    && TOPICS.contains(&topic.as_str())
                    && let Some(layout) = formats.get(&topic).and_then(|f| layout(f, &formats))
                {
                    layouts.insert(topic.clone(), layout);
                    subscriptions.insert(id, topic);
                }
            }
            b'D' if payload.len() > 2 => {
                let id = u16::from_le_bytes([payload[0], payload[1]]);
                let Some(topic) = subscriptions.get(&id) else {
                    continue;
                };
                let layout = &layouts[topic];
                let row = Row {
                    topic,
                    layout,
                    payload: &payload[2..],
                };
                let Some(timestamp_us) = row.get("timestamp") else {
                    continue;
                };
                let topic_name = TOPICS
                    .iter()
                    .find(|t| **t == topic.as_str())
                    .expect("subscribed topics are known");
                *rows_seen.entry(topic_name).or_insert(0) += 1;
                // Milliseconds, as the autopilot's own telemetry would carry them.
                let time_boot_ms = (timestamp_us as u64).saturating_sub(start_us) / 1000;
                let observations = converter.observations(&row, time_boot_ms as f64 * 1e-3);
                if let Some(saturated) = converter.motors_saturated.take() {
                    builder.actuators(time_boot_ms as f64 * 1e-3, saturated);
                }
                for observation in observations {
                    for point in intake.observation(observation) {
                        match point {
                            GridPoint::Sample(_) if converter.armed == Some(false) => {
                                builder.skip("disarmed")
                            }
                            GridPoint::Sample(_) if converter.landed == Some(true) => {
                                builder.skip("on the ground")
                            }
                            point => builder.point(point),
                        }
                    }
                }
            }
            _ => {}
        }
    }
    if truncated {
        builder.report.notes.push(format!(
            "the log ends in a cut-off message at byte {at}; everything before it was read"
        ));
    }
    for (topic, why) in [
        ("vehicle_attitude", "attitude"),
        ("vehicle_local_position", "position and velocity"),
        ("vehicle_rates_setpoint", "the applied rates"),
    ] {
        if !rows_seen.contains_key(topic) {
            builder.report.notes.push(format!(
                "no {topic} in the log: without {why} nothing could be imported"
            ));
        }
    }
    let (transitions, mut report) = builder.finish();
    report.notes.push(format!("topics read: {}", {
        let mut seen: Vec<String> = rows_seen
            .iter()
            .map(|(t, n)| format!("{t} ({n})"))
            .collect();
        seen.sort();
        seen.join(", ")
    }));
    Ok((transitions, report))
}
