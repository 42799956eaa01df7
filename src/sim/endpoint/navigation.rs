//! The SITL's GPS, home and health, as ground stations and MAVSDK read them: GPS_RAW_INT,
//! GLOBAL_POSITION_INT and HOME_POSITION from the local frame placed at a configurable home,
//! and SYS_STATUS's sensor and pre-arm bits, which say "not armable yet" while the GPS
//! looks for a fix and the estimator converges, as PX4 and ArduCopter do after boot.

use crate::protocol::dialect::*;
use nalgebra::Vector3;

use super::{ESTIMATOR_INIT_S, Flavour, Mode, Sitl};

/// Where the local frame's origin sits on the Earth.
#[derive(Debug, Clone, Copy, PartialEq, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Home {
    pub latitude_deg: f64,
    pub longitude_deg: f64,
    /// Above mean sea level \[m].
    pub altitude_m: f64,
}

/// PX4 SITL's default home (PX4_HOME_LAT/LON/ALT, Zurich), so that positions read the same
/// as in a Gazebo run.
impl Default for Home {
    fn default() -> Self {
        Self {
            latitude_deg: 47.397_742,
            longitude_deg: 8.545_594,
            altitude_m: 488.0,
        }
    }
}

/// WGS84's equatorial radius \[m].
const EARTH_RADIUS_M: f64 = 6_378_137.0;

impl Home {
    /// Latitude, longitude \[deg] and altitude above mean sea level \[m] of a point given in
    /// the local NED frame. An equirectangular projection about home: within 1 cm of the
    /// ellipsoid over the few hundred metres a test flight covers.
    pub fn global(&self, ned_m: &Vector3<f64>) -> (f64, f64, f64) {
        let latitude = self.latitude_deg + (ned_m.x / EARTH_RADIUS_M).to_degrees();
        let longitude = self.longitude_deg
            + (ned_m.y / (EARTH_RADIUS_M * self.latitude_deg.to_radians().cos())).to_degrees();
        (latitude, longitude, self.altitude_m - ned_m.z)
    }

    /// # Errors
    /// A message naming the field that is out of range.
    pub fn validate(&self) -> Result<(), String> {
        if !(self.latitude_deg.is_finite() && self.latitude_deg.abs() < 89.0) {
            return Err(format!(
                "home latitude {} deg: must be within +-89 deg",
                self.latitude_deg
            ));
        }
        if !(self.longitude_deg.is_finite() && self.longitude_deg.abs() <= 180.0) {
            return Err(format!(
                "home longitude {} deg: must be within +-180 deg",
                self.longitude_deg
            ));
        }
        if !(self.altitude_m.is_finite() && self.altitude_m.abs() < 10_000.0) {
            return Err(format!(
                "home altitude {} m: must be within +-10 km of sea level",
                self.altitude_m
            ));
        }
        Ok(())
    }
}

/// When the simulated receiver gets its 3D fix after boot \[s]; the estimator converges later,
/// at [`ESTIMATOR_INIT_S`].
const GPS_FIX_S: f64 = 1.0;

/// Degrees as MAVLink's 1e7-scaled integers.
fn degrees_e7(degrees: f64) -> i32 {
    (degrees * 1e7).round() as i32
}

/// Metres as MAVLink's millimetres.
fn millimetres(metres: f64) -> i32 {
    (metres * 1000.0).round() as i32
}

/// Heading or course \[rad] as centidegrees in 0..36000.
fn centidegrees(radians: f64) -> u16 {
    (radians.to_degrees().rem_euclid(360.0) * 100.0).round() as u16 % 36_000
}

impl Sitl {
    fn has_fix(&self) -> bool {
        self.sim.time_s() >= GPS_FIX_S
    }

    /// The first check that stops arming now, with its result code and the text the
    /// autopilot would print; `None` when the vehicle may arm. SYS_STATUS's pre-arm bit is
    /// this being `None`, so a ground station sees what an arm command would get.
    pub(super) fn prearm_failure(&self) -> Option<(MavResult, &'static str)> {
        let now = self.sim.time_s();
        let px4 = self.config.personality == Flavour::Px4;
        if now < ESTIMATOR_INIT_S {
            let text = if px4 {
                "Preflight Fail: ekf2 not ready, wait"
            } else {
                "PreArm: EKF3 still initialising"
            };
            return Some((MavResult::MAV_RESULT_TEMPORARILY_REJECTED, text));
        }
        if !self.config.faults.motors_healthy(now) {
            let text = if px4 {
                "Preflight Fail: ESC failure"
            } else {
                "PreArm: Motors: check failed"
            };
            return Some((MavResult::MAV_RESULT_DENIED, text));
        }
        if matches!(self.mode, Mode::Land | Mode::ReturnToLaunch | Mode::Brake) {
            return Some(if px4 {
                (
                    MavResult::MAV_RESULT_DENIED,
                    "Arming denied: not in an armable mode",
                )
            } else {
                (MavResult::MAV_RESULT_FAILED, "Arm: Mode not armable")
            });
        }
        None
    }

    /// SYS_STATUS's present, enabled and healthy sensor sets.
    pub(super) fn sensors(&self) -> [MavSysStatusSensor; 3] {
        use MavSysStatusSensor as S;
        let always = S::MAV_SYS_STATUS_SENSOR_3D_GYRO
            | S::MAV_SYS_STATUS_SENSOR_3D_ACCEL
            | S::MAV_SYS_STATUS_SENSOR_3D_MAG
            | S::MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE
            | S::MAV_SYS_STATUS_SENSOR_ANGULAR_RATE_CONTROL
            | S::MAV_SYS_STATUS_SENSOR_ATTITUDE_STABILIZATION
            | S::MAV_SYS_STATUS_SENSOR_Z_ALTITUDE_CONTROL
            | S::MAV_SYS_STATUS_SENSOR_XY_POSITION_CONTROL
            | S::MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS
            | S::MAV_SYS_STATUS_AHRS;
        let present = always | S::MAV_SYS_STATUS_SENSOR_GPS | S::MAV_SYS_STATUS_PREARM_CHECK;
        let mut health = always;
        // The GPS counts as healthy once the estimator uses it, as PX4's estimator flags do.
        if self.sim.time_s() >= ESTIMATOR_INIT_S {
            health |= S::MAV_SYS_STATUS_SENSOR_GPS;
        }
        if self.prearm_failure().is_none() {
            health |= S::MAV_SYS_STATUS_PREARM_CHECK;
        }
        [present, present, health]
    }

    /// Home is where the vehicle stands when the estimator first converges, and again where
    /// it arms (both autopilots reset home on arming).
    pub(super) fn set_home_here(&mut self) {
        self.home_ned_m = Some(self.sim.estimate().position_ned_m);
        self.outbox.extend(self.home_position());
    }

    pub(super) fn home_position(&self) -> Option<MavMessage> {
        let home = self.home_ned_m?;
        let (latitude, longitude, altitude) = self.config.home.global(&home);
        Some(MavMessage::HOME_POSITION(HOME_POSITION_DATA {
            latitude: degrees_e7(latitude),
            longitude: degrees_e7(longitude),
            altitude: millimetres(altitude),
            x: home.x as f32,
            y: home.y as f32,
            z: home.z as f32,
            q: [1.0, 0.0, 0.0, 0.0],
            ..Default::default()
        }))
    }

    /// Home's altitude above mean sea level \[m], for PX4's NAV_TAKEOFF param7.
    pub(super) fn home_altitude_m(&self) -> f64 {
        let home_down = self.home_ned_m.map_or(0.0, |h| h.z);
        self.config.home.altitude_m - home_down
    }

    pub(super) fn gps_raw_int(&self) -> MavMessage {
        if !self.has_fix() {
            return MavMessage::GPS_RAW_INT(GPS_RAW_INT_DATA {
                time_usec: self.sim.time_us(),
                eph: u16::MAX,
                epv: u16::MAX,
                vel: u16::MAX,
                cog: u16::MAX,
                fix_type: GpsFixType::GPS_FIX_TYPE_NO_FIX,
                satellites_visible: 0,
                ..Default::default()
            });
        }
        let estimate = self.sim.estimate();
        let (latitude, longitude, altitude) = self.config.home.global(&estimate.position_ned_m);
        let velocity = estimate.velocity_ned_m_s;
        let ground_speed = velocity.xy().norm();
        MavMessage::GPS_RAW_INT(GPS_RAW_INT_DATA {
            time_usec: self.sim.time_us(),
            lat: degrees_e7(latitude),
            lon: degrees_e7(longitude),
            alt: millimetres(altitude),
            eph: 80,
            epv: 120,
            vel: (ground_speed * 100.0).round().min(f64::from(u16::MAX - 1)) as u16,
            cog: centidegrees(velocity.y.atan2(velocity.x)),
            fix_type: GpsFixType::GPS_FIX_TYPE_3D_FIX,
            satellites_visible: 16,
        })
    }

    /// The fused global position; neither autopilot publishes one before its estimator
    /// has converged.
    pub(super) fn global_position_int(&self) -> Option<MavMessage> {
        if self.sim.time_s() < ESTIMATOR_INIT_S {
            return None;
        }
        let estimate = self.sim.estimate();
        let here = estimate.position_ned_m;
        let (latitude, longitude, altitude) = self.config.home.global(&here);
        let home_down = self.home_ned_m.map_or(0.0, |h| h.z);
        let cm_s = |v: f64| (v * 100.0).round().clamp(-32_767.0, 32_767.0) as i16;
        let v = estimate.velocity_ned_m_s;
        Some(MavMessage::GLOBAL_POSITION_INT(GLOBAL_POSITION_INT_DATA {
            time_boot_ms: self.time_boot_ms(),
            lat: degrees_e7(latitude),
            lon: degrees_e7(longitude),
            alt: millimetres(altitude),
            relative_alt: millimetres(home_down - here.z),
            vx: cm_s(v.x),
            vy: cm_s(v.y),
            vz: cm_s(v.z),
            hdg: centidegrees(estimate.attitude.euler_angles().2),
        }))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn global_position_moves_with_the_local_frame() {
        let home = Home::default();
        let (lat, lon, alt) = home.global(&Vector3::zeros());
        assert_eq!((lat, lon, alt), (47.397_742, 8.545_594, 488.0));
        // 111.32 km per degree of latitude; a degree of longitude is cos(lat) of that.
        let (lat, lon, alt) = home.global(&Vector3::new(111.32, 0.0, -10.0));
        assert!((lat - 47.398_742).abs() < 1e-6, "{lat}");
        assert_eq!(lon, 8.545_594);
        assert_eq!(alt, 498.0);
        let (_, lon, _) = home.global(&Vector3::new(0.0, 100.0, 0.0));
        let metres =
            (lon - 8.545_594).to_radians() * EARTH_RADIUS_M * 47.397_742f64.to_radians().cos();
        assert!((metres - 100.0).abs() < 1e-6, "{metres}");
    }

    #[test]
    fn a_home_off_the_globe_is_refused_by_name() {
        let bad = Home {
            latitude_deg: 95.0,
            ..Home::default()
        };
        assert!(bad.validate().unwrap_err().contains("latitude"));
        let bad = Home {
            longitude_deg: f64::NAN,
            ..Home::default()
        };
        assert!(bad.validate().unwrap_err().contains("longitude"));
        assert!(Home::default().validate().is_ok());
    }

    #[test]
    fn headings_wrap_into_centidegrees() {
        assert_eq!(centidegrees(0.0), 0);
        assert_eq!(centidegrees(-std::f64::consts::FRAC_PI_2), 27_000);
        assert_eq!(centidegrees(std::f64::consts::PI), 18_000);
        assert_eq!(centidegrees(-1e-9), 0);
    }
}
