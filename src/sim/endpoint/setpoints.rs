//! Setpoints streamed by a companion computer: PX4 OFFBOARD and ArduCopter GUIDED, each
//! with its own rules for what a message means and what happens when the stream stops.

use crate::protocol::dialect::{
    AttitudeTargetTypemask as AttMask, MavFrame, MavSeverity, PositionTargetTypemask as PosMask,
    SET_ATTITUDE_TARGET_DATA, SET_POSITION_TARGET_LOCAL_NED_DATA,
};
use nalgebra::{Quaternion, UnitQuaternion, Vector3};

use super::{Flavour, Mode, Sitl, Task};
use crate::dynamics::STANDARD_GRAVITY_M_S2;
use crate::protocol::GUID_OPTIONS_THRUST_IS_THRUST;
use crate::sim::control::{Setpoint, TrajectorySetpoint};

/// A stream counts as alive while setpoints arrive faster than 2 Hz.
const STREAM_GAP_S: f64 = 0.5;
/// GUID_OPTIONS bit 3: SET_ATTITUDE_TARGET thrust is thrust, not a climb rate.
/// Vertical-speed gain of ArduCopter's climb-rate interpretation [1/s].
const CLIMB_RATE_GAIN: f64 = 3.0;

/// Setpoint stream book-keeping.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub(super) struct ExternalStream {
    last_s: Option<f64>,
    /// The latest setpoint as received: its thrust is the message's field (clamped to
    /// 0..1), which ArduCopter may read as a climb rate when it is flown.
    latest: Option<Setpoint>,
}

impl ExternalStream {
    fn note(&mut self, now: f64, setpoint: Setpoint) {
        self.last_s = Some(now);
        self.latest = Some(setpoint);
    }

    /// A setpoint arrived within the last half second.
    pub(super) fn fresh(&self, now: f64) -> bool {
        self.age(now) <= STREAM_GAP_S
    }

    fn age(&self, now: f64) -> f64 {
        self.last_s.map_or(f64::INFINITY, |last| now - last)
    }

    /// PX4's condition for entering OFFBOARD (offboardCheck): the last setpoint is younger
    /// than COM_OF_LOSS_T. Recency only: one setpoint just before the switch suffices, as
    /// MAVSDK's offboard examples rely on.
    pub(super) fn offboard_ready(&self, now: f64, loss_timeout_s: f64) -> bool {
        self.age(now) <= loss_timeout_s
    }
}

impl Sitl {
    /// The rate controller's limits [rad/s] about x, y, z: PX4's MC_*RATE_MAX, ArduCopter's
    /// ATC_RATE_*_MAX (0 = no limit).
    fn rate_limits_rad_s(&self) -> [f64; 3] {
        let names = match self.config.personality {
            Flavour::Px4 => ["MC_ROLLRATE_MAX", "MC_PITCHRATE_MAX", "MC_YAWRATE_MAX"],
            Flavour::Ardupilot => ["ATC_RATE_R_MAX", "ATC_RATE_P_MAX", "ATC_RATE_Y_MAX"],
        };
        names.map(|name| match self.params.get(name) {
            0.0 => f64::INFINITY,
            limit => limit.to_radians(),
        })
    }

    fn accepts_setpoints(&self, position: bool) -> bool {
        match self.config.personality {
            // PX4 takes them in any mode: they are also the proof of life OFFBOARD needs.
            Flavour::Px4 => true,
            Flavour::Ardupilot => {
                matches!(self.mode, Mode::Guided) || (!position && self.mode == Mode::GuidedNoGps)
            }
        }
    }

    fn take(&mut self, setpoint: Setpoint) {
        let now = self.sim.time_s();
        self.external.note(now, setpoint);
        if self.mode.follows_external_setpoints()
            && self.armed
            && !matches!(self.task, Task::Climb { .. })
        {
            self.task = Task::External;
        }
    }

    fn refuse_setpoint(&mut self, why: &str) {
        self.status(MavSeverity::MAV_SEVERITY_WARNING, why);
    }

    pub(super) fn attitude_target(&mut self, sp: &SET_ATTITUDE_TARGET_DATA) {
        if !self.accepts_setpoints(false) {
            return;
        }
        let mask = sp.type_mask;
        let rates = [sp.body_roll_rate, sp.body_pitch_rate, sp.body_yaw_rate];
        if !(rates.iter().chain(sp.q.iter()).all(|v| v.is_finite()) && sp.thrust.is_finite()) {
            return self.refuse_setpoint("SET_ATTITUDE_TARGET ignored: non-finite field");
        }
        let rate_ignored = [
            AttMask::ATTITUDE_TARGET_TYPEMASK_BODY_ROLL_RATE_IGNORE,
            AttMask::ATTITUDE_TARGET_TYPEMASK_BODY_PITCH_RATE_IGNORE,
            AttMask::ATTITUDE_TARGET_TYPEMASK_BODY_YAW_RATE_IGNORE,
        ]
        .map(|bit| mask.contains(bit));
        let thrust = f64::from(sp.thrust).clamp(0.0, 1.0);
        let setpoint = if mask.contains(AttMask::ATTITUDE_TARGET_TYPEMASK_ATTITUDE_IGNORE) {
            if self.config.personality == Flavour::Ardupilot && rate_ignored.iter().any(|&i| i) {
                // ArduCopter needs all three rates; anything less makes it stop and hold.
                let here = self.sim.estimate().position_ned_m;
                let yaw = self.sim.estimate().attitude.euler_angles().2;
                self.task = Task::HoldAt {
                    position_ned_m: here,
                    yaw_rad: yaw,
                };
                self.external.latest = None;
                return self.refuse_setpoint("Guided: rate target needs all 3 rates; stopping");
            }
            let limits = self.rate_limits_rad_s();
            let rates_rad_s = Vector3::from_fn(|i, _| {
                if rate_ignored[i] {
                    0.0
                } else {
                    f64::from(rates[i]).clamp(-limits[i], limits[i])
                }
            });
            Setpoint::Rates {
                rates_rad_s,
                thrust,
            }
        } else {
            let [w, x, y, z] = sp.q.map(f64::from);
            let q = Quaternion::new(w, x, y, z);
            if q.norm() < 0.5 {
                return self.refuse_setpoint("Attitude target ignored: bad quaternion");
            }
            Setpoint::Attitude {
                attitude: UnitQuaternion::from_quaternion(q),
                thrust,
            }
        };
        self.take(setpoint);
    }

    pub(super) fn position_target(&mut self, sp: &SET_POSITION_TARGET_LOCAL_NED_DATA) {
        if !self.accepts_setpoints(true) {
            return;
        }
        if sp.coordinate_frame != MavFrame::MAV_FRAME_LOCAL_NED {
            return self.refuse_setpoint("Position target ignored: frame must be LOCAL_NED");
        }
        let m = sp.type_mask;
        let pick = |value: f32, bit: PosMask| (!m.contains(bit)).then_some(f64::from(value));
        let position = [
            pick(sp.x, PosMask::POSITION_TARGET_TYPEMASK_X_IGNORE),
            pick(sp.y, PosMask::POSITION_TARGET_TYPEMASK_Y_IGNORE),
            pick(sp.z, PosMask::POSITION_TARGET_TYPEMASK_Z_IGNORE),
        ];
        let velocity = [
            pick(sp.vx, PosMask::POSITION_TARGET_TYPEMASK_VX_IGNORE),
            pick(sp.vy, PosMask::POSITION_TARGET_TYPEMASK_VY_IGNORE),
            pick(sp.vz, PosMask::POSITION_TARGET_TYPEMASK_VZ_IGNORE),
        ];
        let accel = [
            pick(sp.afx, PosMask::POSITION_TARGET_TYPEMASK_AX_IGNORE).unwrap_or(0.0),
            pick(sp.afy, PosMask::POSITION_TARGET_TYPEMASK_AY_IGNORE).unwrap_or(0.0),
            pick(sp.afz, PosMask::POSITION_TARGET_TYPEMASK_AZ_IGNORE).unwrap_or(0.0),
        ];
        let yaw_rad = pick(sp.yaw, PosMask::POSITION_TARGET_TYPEMASK_YAW_IGNORE)
            .unwrap_or_else(|| self.sim.estimate().attitude.euler_angles().2);
        let trajectory = TrajectorySetpoint {
            position_ned_m: position,
            velocity_ned_m_s: velocity,
            acceleration_ned_m_s2: accel,
            yaw_rad,
        };
        if let Err(error) = Setpoint::Trajectory(trajectory).validate() {
            return self.refuse_setpoint(&format!("Position target ignored: {error}"));
        }
        self.take(Setpoint::Trajectory(trajectory));
    }

    /// What the latest external setpoint asks of the cascade now.
    pub(super) fn external_setpoint(&self, now: f64) -> Option<Setpoint> {
        let latest = self.external.latest?;
        let ardupilot = self.config.personality == Flavour::Ardupilot;
        let climb_rate_thrust = ardupilot
            && self.params.get("GUID_OPTIONS") as u32 & GUID_OPTIONS_THRUST_IS_THRUST == 0;
        let timed_out = ardupilot && self.external.age(now) > self.params.get("GUID_TIMEOUT");
        let thrust_for = |field: f64, this: &Self| {
            if climb_rate_thrust {
                this.climb_rate_to_thrust(field)
            } else {
                field.clamp(0.0, 1.0)
            }
        };
        Some(match latest {
            Setpoint::Trajectory(sp) => Setpoint::Trajectory(sp),
            // GUID_TIMEOUT: ArduCopter levels the vehicle and holds its height.
            Setpoint::Rates { .. } | Setpoint::Attitude { .. } if timed_out => {
                let yaw = self.sim.estimate().attitude.euler_angles().2;
                Setpoint::Attitude {
                    attitude: UnitQuaternion::from_euler_angles(0.0, 0.0, yaw),
                    thrust: self.vertical_speed_thrust(0.0),
                }
            }
            Setpoint::Rates {
                rates_rad_s,
                thrust,
            } => Setpoint::Rates {
                rates_rad_s,
                thrust: thrust_for(thrust, self),
            },
            Setpoint::Attitude { attitude, thrust } => Setpoint::Attitude {
                attitude,
                thrust: thrust_for(thrust, self),
            },
        })
    }

    /// ArduCopter's default reading of `thrust`: 0.5 holds height, 1 climbs at
    /// WPNAV_SPEED_UP, 0 descends at WPNAV_SPEED_DN.
    fn climb_rate_to_thrust(&self, field: f64) -> f64 {
        let demand = (field.clamp(0.0, 1.0) - 0.5) * 2.0;
        let speed_cm_s = if demand >= 0.0 {
            self.params.get("WPNAV_SPEED_UP")
        } else {
            self.params.get("WPNAV_SPEED_DN")
        };
        self.vertical_speed_thrust(demand * speed_cm_s / 100.0)
    }

    /// Collective thrust that drives the climb rate towards `climb_m_s` (up positive).
    fn vertical_speed_thrust(&self, climb_m_s: f64) -> f64 {
        let estimate = self.sim.estimate();
        let down_speed_error = -climb_m_s - estimate.velocity_ned_m_s.z;
        let accel_down = CLIMB_RATE_GAIN * down_speed_error;
        let tilt_cos = (estimate.attitude * Vector3::z()).z.max(0.5);
        let hover = self.sim.vehicle().hover_thrust();
        (hover * (STANDARD_GRAVITY_M_S2 - accel_down) / STANDARD_GRAVITY_M_S2 / tilt_cos)
            .clamp(0.0, 1.0)
    }

    /// PX4: OFFBOARD without a setpoint for COM_OF_LOSS_T does COM_OBL_RC_ACT.
    pub(super) fn check_setpoint_timeouts(&mut self, now: f64) {
        if self.config.personality != Flavour::Px4 || self.mode != Mode::Offboard {
            return;
        }
        if self.external.age(now) <= self.params.get("COM_OF_LOSS_T") {
            return;
        }
        let (mode, name) = match self.params.get("COM_OBL_RC_ACT") as i32 {
            0..=2 => (Mode::Position, "Position"),
            3 => (Mode::ReturnToLaunch, "Return"),
            4 => (Mode::Land, "Land"),
            _ => (Mode::Hold, "Hold"),
        };
        self.status(
            MavSeverity::MAV_SEVERITY_CRITICAL,
            &format!("Failsafe: offboard lost, switching to {name}"),
        );
        self.enter(mode);
    }

    pub(super) fn apply_faults(&mut self) {
        let faults = self.config.faults;
        faults.apply(&mut self.sim);
        self.fly_pilot();
        if faults.reboot_at_s.is_some_and(|t| self.sim.time_s() >= t) && !self.reboot_fault_fired {
            self.reboot_fault_fired = true;
            self.reboot_pending = true;
        }
    }
}
