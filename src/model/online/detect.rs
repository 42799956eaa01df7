//! Change detection: a two-sided CUSUM on each watched parameter's departure from its
//! reference, taken once the estimates have warmed up and again once they have settled
//! after each change told.

use super::OnlineIdentifier;

/// Rows before the detector takes its first reference: the estimates' start is the
/// checkpoint's, and they need a few memories to leave it.
const WARM_UP_S: f64 = 10.0;
/// Relative departures below this are noise (the CUSUM's drift).
const DRIFT: f64 = 0.05;
/// The CUSUM's alarm threshold (sum of relative departures beyond the drift).
const THRESHOLD: f64 = 0.4;
/// After an alarm, the time the estimates are given to settle before the reference is
/// taken again \[s]; no second alarm comes meanwhile.
pub const SETTLE_S: f64 = 3.0;

/// The parameters change detection watches.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Watched {
    Thrust,
    /// The rate a loop settles at beside its setpoint: a motor that lost thrust turns
    /// the body, and the loop holds the rate only that far off its setpoint.
    RateOffset(usize),
    /// A motor's output over the four's mean: a motor that lost thrust is driven
    /// harder once the rate loops' integrators have made up for it, which hides a slow
    /// loss from the offsets.
    MotorShare(usize),
}

impl Watched {
    /// How far `value` has left `reference`, as the CUSUM weighs it (one unit is a
    /// departure the detector must see): relative for the thrust, in
    /// [`RATE_OFFSET_UNIT_RAD_S`] for an offset (which is near zero on a vehicle that
    /// tracks).
    fn departure(self, value: f64, reference: f64) -> f64 {
        let departure = match self {
            Watched::Thrust => value / reference - 1.0,
            Watched::RateOffset(_) => (value - reference) / RATE_OFFSET_UNIT_RAD_S,
            Watched::MotorShare(_) => (value - reference) / MOTOR_SHARE_UNIT,
        };
        // A vehicle that sends no motor outputs has no shares to depart.
        if departure.is_finite() {
            departure
        } else {
            0.0
        }
    }

    /// The departure [`Change::relative`] reports: relative for the thrust, the
    /// difference for the others.
    fn told(self, value: f64, reference: f64) -> f64 {
        match self {
            Watched::Thrust => value / reference - 1.0,
            Watched::RateOffset(_) | Watched::MotorShare(_) => value - reference,
        }
    }
}

impl std::fmt::Display for Watched {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let axis = |axis: usize| ["roll", "pitch", "yaw"][axis];
        match self {
            Watched::Thrust => f.write_str("thrust per command"),
            Watched::RateOffset(i) => write!(f, "{} rate offset", axis(*i)),
            Watched::MotorShare(i) => write!(f, "motor {}'s share of the output", i + 1),
        }
    }
}

/// Thrust, roll's and pitch's offsets, and each motor's share. Yaw's response is seen
/// only where the heading is asked to change, which most flight does not do, and its
/// estimate wanders where it is not. The rate gains are estimated but not watched: a
/// first-order loop fitted to one that is not reads a gain that moves with the spectrum
/// of the commands, so flight that excites the rates otherwise than before (the policy's
/// steps after chirps) reads as a change (roll rate gain -11 %); a weak motor shows in
/// the offsets at once, and in the shares once the loops have made up for it.
const WATCHED: [Watched; 7] = [
    Watched::Thrust,
    Watched::RateOffset(0),
    Watched::RateOffset(1),
    Watched::MotorShare(0),
    Watched::MotorShare(1),
    Watched::MotorShare(2),
    Watched::MotorShare(3),
];

/// A rate offset's departure that counts as much as a relative departure of 1 does
/// \[rad/s]: turbulence moves the offsets by about 0.01 rad/s, one motor down to 70 %
/// by 0.4.
const RATE_OFFSET_UNIT_RAD_S: f64 = 0.5;
/// A motor share's departure that counts as much as a relative departure of 1 does.
const MOTOR_SHARE_UNIT: f64 = 0.3;

/// A change of the vehicle the detector found.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct Change {
    /// Vehicle time of the row that raised the alarm \[s].
    pub at_s: f64,
    pub parameter: Watched,
    /// Its departure from the reference when the alarm was raised: relative for the
    /// thrust (-0.23 is 23 % less), in rad/s for a rate offset, in shares of the mean
    /// output for a motor (0.05 is 5 % of it more).
    pub relative: f64,
}

impl std::fmt::Display for Change {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self.parameter {
            Watched::RateOffset(_) => write!(
                f,
                "vehicle changed: {} {:+.2} rad/s",
                self.parameter, self.relative
            ),
            // Short enough for one STATUSTEXT: more output is a weaker motor, or the
            // centre of gravity moved towards it.
            Watched::MotorShare(i) => write!(
                f,
                "vehicle changed: motor {} output {:+.0} %",
                i + 1,
                100.0 * self.relative
            ),
            Watched::Thrust => write!(
                f,
                "vehicle changed: {} {:+.0} %",
                self.parameter,
                100.0 * self.relative
            ),
        }
    }
}

/// A two-sided CUSUM.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub(super) struct Cusum {
    up: f64,
    down: f64,
}

impl Cusum {
    fn step(&mut self, departure: f64) -> bool {
        self.up = (self.up + departure - DRIFT).max(0.0);
        self.down = (self.down - departure - DRIFT).max(0.0);
        self.up > THRESHOLD || self.down > THRESHOLD
    }
}

/// The detector's state: warming up, watching against a reference, or letting the
/// estimates settle after a change.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(super) enum Phase {
    WarmingUp {
        until_s: f64,
    },
    Watching {
        reference: [f64; WATCHED.len()],
        sums: [Cusum; WATCHED.len()],
    },
    Settling {
        until_s: f64,
    },
}

impl OnlineIdentifier {
    fn watched(&self) -> [f64; WATCHED.len()] {
        let estimate = self.estimate();
        WATCHED.map(|watched| match watched {
            Watched::Thrust => estimate.thrust_n,
            Watched::RateOffset(axis) => estimate.rate_offset_rad_s[axis],
            Watched::MotorShare(motor) => estimate.motor_share[motor],
        })
    }

    pub(super) fn detect(&mut self, now_s: f64) -> Option<Change> {
        let values = self.watched();
        let phase = self.phase.get_or_insert(Phase::WarmingUp {
            until_s: now_s + WARM_UP_S,
        });
        match phase {
            Phase::WarmingUp { until_s } | Phase::Settling { until_s } => {
                if now_s >= *until_s {
                    *phase = Phase::Watching {
                        reference: values,
                        sums: [Cusum::default(); WATCHED.len()],
                    };
                }
                None
            }
            Phase::Watching { reference, sums } => {
                let mut alarm = None;
                for i in 0..WATCHED.len() {
                    // A share unknown when the reference was taken (the vehicle was
                    // excited then) takes its first value as its reference.
                    if reference[i].is_nan() {
                        reference[i] = values[i];
                    }
                    let departure = WATCHED[i].departure(values[i], reference[i]);
                    if sums[i].step(departure) && alarm.is_none() {
                        // The loops drive every motor a little otherwise when one
                        // weakens; the weak one is the one driven most harder.
                        let told = match WATCHED[i] {
                            Watched::MotorShare(_) => (0..WATCHED.len())
                                .filter(|&j| matches!(WATCHED[j], Watched::MotorShare(_)))
                                .max_by(|&a, &b| {
                                    let rise = |j: usize| values[j] - reference[j];
                                    rise(a).total_cmp(&rise(b))
                                })
                                .unwrap_or(i),
                            _ => i,
                        };
                        alarm = Some(Change {
                            at_s: now_s,
                            parameter: WATCHED[told],
                            relative: WATCHED[told].told(values[told], reference[told]),
                        });
                    }
                }
                if alarm.is_some() {
                    *phase = Phase::Settling {
                        until_s: now_s + SETTLE_S,
                    };
                }
                alarm
            }
        }
    }
}
