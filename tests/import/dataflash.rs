//! Importing ArduPilot DataFlash logs: public ones against pymavlink's DFReader, and a
//! synthetic ArduCopter 4.x flight whose every number is known.

use super::common;

use std::path::{Path, PathBuf};

use falcon_companion::replay::import::import;

/// A public DataFlash log in `tests/data` (see its README for where each came from).
fn dataflash_log(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("tests/data")
        .join(name)
}

#[test]
fn public_dataflash_logs_read_every_message_pymavlink_reads() {
    // The counts pymavlink's DFReader gives for the same files (tests/pymavlink checks
    // them against DFReader itself).
    for (name, expected) in [
        (
            "pymavlink-test.BIN",
            &[
                ("FMT", 132),
                ("PARM", 809),
                ("IMU", 45),
                ("ATT", 24),
                ("NKF1", 24),
            ][..],
        ),
        (
            "copter-4.6-80k.bin",
            &[
                ("FMT", 184),
                ("FMTU", 214),
                ("RATE", 5),
                ("CTUN", 5),
                ("XKF1", 10),
            ][..],
        ),
    ] {
        let (_, report) = import(&dataflash_log(name), 0).unwrap();
        let counts = report.messages;
        for (message, n) in expected {
            assert_eq!(
                counts.get(*message),
                Some(n),
                "{name} {message}: {counts:?}"
            );
        }
    }
}

#[test]
fn a_dataflash_log_without_the_rate_controller_s_messages_says_what_to_log() {
    // pymavlink's test log is a plane's: no RATE, a CTUN of another layout.
    let (transitions, report) = import(&dataflash_log("pymavlink-test.BIN"), 0).unwrap();
    assert!(transitions.is_empty());
    assert!(
        report
            .notes
            .iter()
            .any(|n| n.contains("no RATE") && n.contains("LOG_BITMASK")),
        "{report:?}"
    );
    assert_eq!(report.messages.get("NKF1"), Some(&24), "{report:?}");
}

/// One DataFlash message.
fn df(kind: u8, payload: &[u8]) -> Vec<u8> {
    let mut out = vec![0xA3, 0x95, kind];
    out.extend_from_slice(payload);
    out
}

/// An FMT message describing `kind`.
fn df_format(kind: u8, name: &str, format: &str, columns: &str) -> Vec<u8> {
    let size = |c: u8| match c {
        b'B' | b'M' | b'b' => 1,
        b'c' | b'C' | b'h' | b'H' => 2,
        b'f' | b'e' | b'I' | b'i' => 4,
        b'Q' => 8,
        b'N' => 16,
        _ => unreachable!("not used here"),
    };
    let length = 3 + format.bytes().map(size).sum::<usize>();
    let mut payload = vec![kind, length as u8];
    for (text, width) in [(name, 4), (format, 16), (columns, 64)] {
        let mut bytes = text.as_bytes().to_vec();
        bytes.resize(width, 0);
        payload.extend(bytes);
    }
    df(128, &payload)
}

/// Little-endian fields of a payload.
#[derive(Default)]
struct Payload(Vec<u8>);

impl Payload {
    fn q(mut self, v: u64) -> Self {
        self.0.extend(v.to_le_bytes());
        self
    }
    fn b(mut self, v: u8) -> Self {
        self.0.push(v);
        self
    }
    fn f(mut self, v: f64) -> Self {
        self.0.extend((v as f32).to_le_bytes());
        self
    }
    /// Centi-units, signed (`c`) or not (`C`).
    fn c(mut self, v: f64) -> Self {
        self.0.extend(((v * 100.0).round() as i16).to_le_bytes());
        self
    }
    fn cu(mut self, v: f64) -> Self {
        self.0.extend(((v * 100.0).round() as u16).to_le_bytes());
        self
    }
    fn e(mut self, v: f64) -> Self {
        self.0.extend(((v * 100.0).round() as i32).to_le_bytes());
        self
    }
    fn h(mut self, v: u16) -> Self {
        self.0.extend(v.to_le_bytes());
        self
    }
    fn n(mut self, text: &str) -> Self {
        let mut bytes = text.as_bytes().to_vec();
        bytes.resize(16, 0);
        self.0.extend(bytes);
        self
    }
}

/// The stretch of [`copter_log`]'s flight (by index) in which motor 3's output is at its
/// full PWM.
const MOTOR_AT_FULL: std::ops::Range<usize> = 40..50;

/// A DataFlash log as ArduCopter 4.x writes it of `flown`: disarmed for a second, armed
/// on the ground for a second, the flight (motor 3 at full output over [`MOTOR_AT_FULL`]),
/// then landed and disarmed.
fn copter_log(flown: &[falcon_companion::sim::transition::Flown]) -> Vec<u8> {
    // A DataFlash log starts with FMT describing itself.
    let mut log = Vec::new();
    let mut fmt = vec![128u8, 89];
    for (text, width) in [
        ("FMT", 4),
        ("BBnNZ", 16),
        ("Type,Length,Name,Format,Columns", 64),
    ] {
        let mut bytes = text.as_bytes().to_vec();
        bytes.resize(width, 0);
        fmt.extend(bytes);
    }
    log.extend(df(128, &fmt));
    log.extend(df_format(
        129,
        "ATT",
        "QccccCCCCB",
        "TimeUS,DesRoll,Roll,DesPitch,Pitch,DesYaw,Yaw,ErrRP,ErrYaw,AEKF",
    ));
    log.extend(df_format(
        130,
        "RATE",
        "Qfffffffffffff",
        "TimeUS,RDes,R,ROut,PDes,P,POut,YDes,Y,YOut,ADes,A,AOut,AOutSlew",
    ));
    log.extend(df_format(
        131,
        "CTUN",
        "Qffffffefffhh",
        "TimeUS,ThI,ABst,ThO,ThH,DAlt,Alt,BAlt,DSAlt,SAlt,TAlt,DCRt,CRt",
    ));
    log.extend(df_format(
        132,
        "XKF1",
        "QBccCfffffffccce",
        "TimeUS,C,Roll,Pitch,Yaw,VN,VE,VD,dPD,PN,PE,PD,GX,GY,GZ,OH",
    ));
    log.extend(df_format(133, "EV", "QB", "TimeUS,Id"));
    log.extend(df_format(134, "MODE", "QMBB", "TimeUS,Mode,ModeNum,Rsn"));
    log.extend(df_format(135, "PARM", "QNf", "TimeUS,Name,Value"));
    log.extend(df_format(136, "RCOU", "QHHHHH", "TimeUS,C1,C2,C3,C4,C5"));
    // Motors on outputs 2..5 (output 1 a camera trigger at full PWM, which is no motor).
    for (name, value) in [
        ("SERVO1_FUNCTION", 10.0),
        ("SERVO2_FUNCTION", 33.0),
        ("SERVO3_FUNCTION", 34.0),
        ("SERVO4_FUNCTION", 35.0),
        ("SERVO5_FUNCTION", 36.0),
        ("MOT_PWM_MIN", 1100.0),
        ("MOT_PWM_MAX", 1900.0),
        ("MOT_SPIN_MAX", 0.95),
    ] {
        log.extend(df(135, &Payload::default().q(0).n(name).f(value).0));
    }
    let start = flown[0].time_s;
    let us = |t: f64| ((t - start + 2.0) * 1e6).round() as u64;
    let rcou = |t: f64, thrust: f64, full: bool| {
        let pwm = (1100.0 + 800.0 * thrust * 0.9) as u16;
        let third = if full { 1900 } else { pwm };
        let payload = Payload::default().q(us(t)).h(1900).h(pwm).h(pwm);
        df(136, &payload.h(third).h(pwm).0)
    };
    let event = |t: f64, id: u8| df(133, &Payload::default().q(us(t)).b(id).0);
    log.extend(df(
        134,
        &Payload::default().q(us(start - 2.0)).b(5).b(5).b(1).0,
    ));
    // ATT, RATE, CTUN and two EKF cores' XKF1 at `t` for Euler state `s` under `a`.
    let sample = |t: f64, s: [f64; 12], a: [f64; 4], log: &mut Vec<u8>| {
        let deg = |rad: f64| rad.to_degrees();
        let yaw = deg(s[8]).rem_euclid(360.0);
        let att = Payload::default()
            .q(us(t))
            .c(0.0)
            .c(deg(s[6]))
            .c(0.0)
            .c(deg(s[7]));
        log.extend(df(129, &att.cu(0.0).cu(yaw).cu(0.0).cu(0.0).b(3).0));
        let mut rate = Payload::default().q(us(t));
        for value in [a[0], s[9], 0.0, a[1], s[10], 0.0, a[2], s[11], 0.0] {
            rate = rate.f(deg(value));
        }
        log.extend(df(130, &rate.f(0.0).f(0.0).f(0.0).f(0.0).0));
        let ctun = Payload::default().q(us(t)).f(0.0).f(0.0).f(a[3]).f(0.3);
        let mut ctun = ctun.f(0.0).f(0.0).e(0.0).f(0.0).f(0.0).f(0.0);
        ctun.0.extend([0u8; 4]);
        log.extend(df(131, &ctun.0));
        let attitude = nalgebra::UnitQuaternion::from_euler_angles(s[6], s[7], s[8]);
        let v = attitude * nalgebra::Vector3::new(s[3], s[4], s[5]);
        // The first core's estimate, and another core's, far off: only the first is read.
        for (core, values) in [(0, [v.x, v.y, v.z, 0.0, s[0], s[1], s[2]]), (1, [99.0; 7])] {
            let mut xkf = Payload::default().q(us(t)).b(core).c(0.0).c(0.0).cu(0.0);
            for value in values {
                xkf = xkf.f(value);
            }
            log.extend(df(132, &xkf.c(0.0).c(0.0).c(0.0).e(0.0).0));
        }
    };
    // On the ground: level, still, at zero throttle.
    let ground = |t: f64, log: &mut Vec<u8>| sample(t, [0.0; 12], [0.0; 4], log);
    for k in 0..40 {
        let t = start - 2.0 + k as f64 * 0.05;
        if k == 20 {
            log.extend(event(t, 10)); // ARMED
        }
        ground(t, &mut log);
    }
    log.extend(event(start - 0.01, 28)); // NOT_LANDED
    for (k, flown) in flown.iter().enumerate() {
        sample(flown.time_s, flown.state.to_array(), flown.action, &mut log);
        log.extend(rcou(
            flown.time_s + 0.01,
            flown.action[3],
            MOTOR_AT_FULL.contains(&k),
        ));
    }
    let end = flown.last().unwrap().time_s;
    log.extend(event(end + 0.01, 18)); // LAND_COMPLETE
    log.extend(df(
        134,
        &Payload::default().q(us(end + 0.02)).b(9).b(9).b(1).0,
    ));
    for k in 1..=20 {
        ground(end + k as f64 * 0.05, &mut log);
    }
    log.extend(event(end + 1.1, 11)); // DISARMED
    for k in 23..=40 {
        ground(end + k as f64 * 0.05, &mut log);
    }
    log
}

#[test]
fn an_arducopter_dataflash_flight_imports_from_rate_and_ctun_with_its_ground_time_named() {
    use falcon_companion::sim::transition::{Manoeuvre, fly};
    let flown = fly(Manoeuvre::HoverToForward, 20, 100, 0.05, 4).unwrap();
    let dir = common::fresh_dir("import", "dataflash");
    let path = dir.join("00000042.BIN");
    std::fs::write(&path, copter_log(&flown)).unwrap();
    let (transitions, report) = import(&path, 0).unwrap();
    // Every grid period of the flight but its ends.
    assert!(
        (110..=120).contains(&transitions.len()),
        "{} transitions: {report:?}",
        transitions.len()
    );
    for why in ["disarmed", "on the ground"] {
        assert!(
            report.skipped.get(why).copied().unwrap_or(0) >= 15,
            "{why}: {report:?}"
        );
    }
    assert!(
        report
            .notes
            .iter()
            .any(|n| n.contains("LOITER") && n.contains("LAND")),
        "{report:?}"
    );
    // The state is the flight's: degrees and centidegrees to radians, the first EKF
    // core's NED velocity into the body.
    // The log's clock starts 2 s before the flight.
    let flown_time = |t: f64| t + flown[0].time_s - 2.0;
    for t in &transitions {
        let truth = flown
            .iter()
            .min_by(|a, b| {
                (a.time_s - flown_time(t.time_s))
                    .abs()
                    .total_cmp(&(b.time_s - flown_time(t.time_s)).abs())
            })
            .unwrap();
        assert!((truth.time_s - flown_time(t.time_s)).abs() < 1e-3);
        let s = truth.state.to_array();
        for c in 0..12 {
            let tolerance = [
                1e-3, 1e-3, 1e-3, 2e-2, 2e-2, 2e-2, 1e-3, 1e-3, 1e-3, 1e-4, 1e-4, 1e-4,
            ][c];
            let error = t.state[c] - s[c];
            let error = if c == 8 {
                falcon_companion::dynamics::wrap_pi(error)
            } else {
                error
            };
            assert!(
                error.abs() < tolerance,
                "component {c} at {} s: {} imported, {} flown",
                t.time_s,
                t.state[c],
                s[c]
            );
        }
        assert!(
            (t.action[3] - truth.action[3]).abs() < 0.05,
            "thrust at {} s: {} imported, {} flown ({:?})",
            t.time_s,
            t.action[3],
            truth.action[3],
            flown
                .iter()
                .map(|f| f.action[3])
                .take(30)
                .collect::<Vec<_>>()
        );
        // A step is saturated when a motor was at full output at any time over it: RCOU
        // is logged 10 ms after each sample, so the step from sample k is when k or k - 1
        // was, and the camera trigger at full PWM on output 1 is no motor.
        let k = ((flown_time(t.time_s) - flown[0].time_s) / 0.05).round() as usize;
        let at_full = MOTOR_AT_FULL.contains(&k)
            || k.checked_sub(1).is_some_and(|k| MOTOR_AT_FULL.contains(&k));
        assert_eq!(t.saturated, at_full, "saturated at step {k}");
    }
    let saturated = transitions.iter().filter(|t| t.saturated).count();
    assert_eq!(report.marks.saturated, saturated);
    assert_eq!(saturated, MOTOR_AT_FULL.len() + 1);
}
