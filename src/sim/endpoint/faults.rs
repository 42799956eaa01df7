//! Fault injection for the daemon's tests: what goes wrong on real vehicles, on demand.

use nalgebra::Vector3;

use crate::dynamics::Wrench;
use crate::sim::{Sim, changes};

/// One rotor losing thrust.
#[derive(Debug, Clone, Copy, PartialEq, serde::Deserialize)]
pub struct MotorFailure {
    /// Vehicle time at which it fails \[s].
    pub at_s: f64,
    /// Which motor, 1..=4 in PX4's quad-X numbering.
    pub motor: usize,
    /// Thrust it keeps, 0..=1 of normal.
    pub thrust_fraction: f64,
}

/// Faults to inject. The default injects none.
#[derive(Debug, Clone, Copy, PartialEq, Default, serde::Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct Faults {
    /// Fraction of frames dropped each way, 0..1 (seeded).
    pub packet_loss: f64,
    /// Delay added to every frame each way \[ms].
    pub latency_ms: f64,
    /// Refuse every mode change (DO_SET_MODE and SET_MODE get MAV_RESULT_DENIED).
    pub refuse_mode_changes: bool,
    /// Vehicle time of a gust that rolls the vehicle past 45 degrees \[s].
    pub tip_at_s: Option<f64>,
    pub motor_failure: Option<MotorFailure>,
    /// Vehicle time at which the autopilot reboots, once \[s].
    pub reboot_at_s: Option<f64>,
    /// A pilot on the transmitter (`[pilot]` in a faults file).
    pub pilot: super::pilot::PilotScript,
    /// What changes about the vehicle as it flies (`[payload]`, `[motor_wear]`,
    /// `[efficiency_loss]`, `[battery_sag]`, `[wind_change]` in a faults file).
    pub payload: Option<changes::Payload>,
    pub motor_wear: Option<changes::MotorWear>,
    pub efficiency_loss: Option<changes::EfficiencyLoss>,
    pub battery_sag: Option<changes::BatterySag>,
    pub wind_change: Option<changes::WindChange>,
}

/// The tipping gust: a roll moment beyond the motors' authority, briefly.
const TIP_MOMENT_NM: f64 = 6.0;
const TIP_DURATION_S: f64 = 0.3;

/// Why a fault description was refused.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum FaultError {
    #[error("packet_loss must be within 0..1, got {0}")]
    PacketLoss(f64),
    #[error("latency_ms must be a finite number at or above zero, got {0}")]
    Latency(f64),
    #[error(
        "motor_failure.motor must be 1..=4 and thrust_fraction within 0..=1, got motor {motor} fraction {fraction}"
    )]
    Motor { motor: usize, fraction: f64 },
    #[error("fault times must be finite, got {0}")]
    Time(f64),
    #[error(transparent)]
    Change(#[from] changes::ChangeError),
}

impl Faults {
    /// # Errors
    /// [`FaultError`] naming the setting out of range.
    pub fn validate(&self) -> Result<(), FaultError> {
        if !(0.0..1.0).contains(&self.packet_loss) {
            return Err(FaultError::PacketLoss(self.packet_loss));
        }
        if !(self.latency_ms.is_finite() && self.latency_ms >= 0.0) {
            return Err(FaultError::Latency(self.latency_ms));
        }
        if let Some(t) = [self.tip_at_s, self.reboot_at_s]
            .into_iter()
            .chain(self.pilot.times())
            .flatten()
            .find(|t| !t.is_finite())
        {
            return Err(FaultError::Time(t));
        }
        self.changes().validate()?;
        if let Some(m) = self.motor_failure {
            if !(1..=4).contains(&m.motor) || !(0.0..=1.0).contains(&m.thrust_fraction) {
                return Err(FaultError::Motor {
                    motor: m.motor,
                    fraction: m.thrust_fraction,
                });
            }
            if !m.at_s.is_finite() {
                return Err(FaultError::Time(m.at_s));
            }
        }
        Ok(())
    }

    /// The vehicle changes the file scripts, for [`crate::sim::SimConfig::changes`].
    pub fn changes(&self) -> changes::Changes {
        changes::Changes {
            payload: self.payload,
            motor_wear: self.motor_wear,
            efficiency_loss: self.efficiency_loss,
            battery_sag: self.battery_sag,
            wind_change: self.wind_change,
        }
    }

    /// Applies the vehicle faults due at the simulator's present time.
    pub fn apply(&self, sim: &mut Sim) {
        let now = sim.time_s();
        let tipping = self
            .tip_at_s
            .is_some_and(|t| (t..t + TIP_DURATION_S).contains(&now));
        let moment = if tipping {
            Vector3::new(TIP_MOMENT_NM, 0.0, 0.0)
        } else {
            Vector3::zeros()
        };
        sim.set_disturbance(Wrench {
            force_body_n: Vector3::zeros(),
            moment_body_nm: moment,
        });
        if let Some(failure) = self.motor_failure.filter(|f| now >= f.at_s) {
            sim.set_motor_efficiency(failure.motor - 1, failure.thrust_fraction);
        }
    }

    /// True when the vehicle is ready to arm as far as the faults go.
    pub fn motors_healthy(&self, now_s: f64) -> bool {
        self.motor_failure.is_none_or(|f| now_s < f.at_s)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_faults_file_reads_as_the_help_text_says() {
        let text = "packet_loss = 0.2\nlatency_ms = 200\n[motor_failure]\nat_s = 30\nmotor = 2\nthrust_fraction = 0.5\n";
        let faults: Faults = toml::from_str(text).unwrap();
        assert_eq!(faults.packet_loss, 0.2);
        assert_eq!(faults.motor_failure.unwrap().motor, 2);
        faults.validate().unwrap();
        assert!(
            toml::from_str::<Faults>("packet_los = 0.2").is_err(),
            "a misspelt key is an error"
        );
        let bad = Faults {
            motor_failure: Some(MotorFailure {
                at_s: 0.0,
                motor: 5,
                thrust_fraction: 0.5,
            }),
            ..Default::default()
        };
        assert!(matches!(bad.validate(), Err(FaultError::Motor { .. })));
    }
}
