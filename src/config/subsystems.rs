//! The settings as each subsystem takes them: the controller's chirp and schedule, the
//! supervisor's limits, in their units (radians where the file has degrees).

use super::Config;
use crate::controller::excitation::Chirp;
use crate::controller::schedule::Schedule;
use crate::safety::Limits;

impl Config {
    /// The chirp as the controller takes it.
    pub fn chirp(&self) -> Chirp {
        Chirp {
            amplitude_rad_s: self.chirp.amplitude_deg_s.map(f64::to_radians),
            frequency_min_hz: self.chirp.frequency_min_hz,
            frequency_max_hz: self.chirp.frequency_max_hz,
            duration_s: self.chirp.duration_s,
            ..Chirp::default()
        }
    }

    /// The collection schedule, seeded with `seed`.
    pub fn schedule(&self, seed: u64) -> Schedule {
        let d = Schedule::default();
        let [north, east, down] = self.schedule.trim_m_s;
        Schedule {
            chirp: self.chirp(),
            trims: crate::controller::trim::TrimBox {
                north_m_s: north,
                east_m_s: east,
                down_m_s: down,
            },
            settle_s: self.schedule.settle_s,
            max_return_s: self.schedule.max_return_s,
            legs: self.schedule.legs,
            max_tilt_rad: self.envelope.max_tilt_deg.to_radians(),
            max_distance_m: self.envelope.max_distance_m,
            min_height_m: self.envelope.min_height_m,
            max_height_m: self.envelope.max_height_m,
            seed,
            ..d
        }
    }

    /// The supervisor's limits.
    pub fn limits(&self) -> Limits {
        let e = &self.envelope;
        let d = Limits::default();
        Limits {
            envelope: crate::safety::Envelope {
                max_rate_rad_s: e.max_rate_command_deg_s.to_radians(),
                ..d.envelope
            },
            max_tilt_rad: e.max_tilt_deg.to_radians(),
            max_measured_rate_rad_s: e.max_rate_deg_s.to_radians(),
            min_height_m: e.min_height_m,
            max_height_m: e.max_height_m,
            max_distance_m: e.max_distance_m,
            max_speed_m_s: e.max_speed_m_s,
            max_telemetry_age_s: e.max_telemetry_age_s,
            recover_after_s: e.recover_after_s,
            hysteresis: e.hysteresis,
            max_model_disagreement: e.max_model_disagreement,
        }
    }
}
